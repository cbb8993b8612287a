"""The wayfinding game (games/wayfinding.rdl): it compiles to the documented state space,
learns with its own learning block, beats a uniformly random policy, learns to confirm
explicitly at low confidence and not at high confidence, and trains from the command line.
(tests/test_template_expansion.py checks that its templates make the game it was written out as.)"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import Settings
from rdsl.runtime.train import evaluate, train

ROOT = Path(__file__).resolve().parent.parent
GAME = ROOT / "games" / "wayfinding.rdl"
SEED = 0
WINDOW = 1000
SLOTS = ("Destination", "Time", "Mode")  # the list Slots, in the order the slots are filled


@pytest.fixture(scope="module")
def compiled():
    game, warnings, _ = compile_file(GAME)
    return game, warnings


@pytest.fixture(scope="module")
def run(compiled):
    game, _ = compiled
    settings = Settings.from_game(game)  # the game's learning block: 10,000 dialogues
    return train(game, settings, seed=SEED)


def form_index(game, name: str) -> int:
    return next(i for i, f in enumerate(game.model.forms) if f.name == name)


def test_compiles_without_warnings(compiled):
    game, warnings = compiled
    assert warnings == []
    assert game.space.n_states == 39
    per_slot = [f"{kind}_{slot}" for slot in SLOTS for kind in ("asking", "deciding", "confirming")]
    assert [f.name for f in game.model.forms] == ["greeting", *per_slot, "routing", "done"]
    labels = [a.label for a in game.model.system_acts]
    for slot in ("Destination", "Time", "Mode"):
        assert f"ExplicitConfirm({slot})" in labels
    assert "ImplicitConfirm(Destination)" in labels and "ImplicitConfirm(Time)" in labels


def test_learns_and_beats_random(compiled, run):
    game, _ = compiled
    assert run.settings.dialogues == 10_000
    first, last = run.window_means(WINDOW)
    random_mean = float(np.mean(evaluate(game, None, 4000, SEED)))
    # measured for seed 0: first -5.3, last -0.8, random about -10
    assert last > first + 2.5, (first, last)
    assert last > random_mean + 5.0, (last, random_mean)
    greedy = float(np.mean(evaluate(game, run.agent, 4000, SEED)))
    assert greedy > random_mean + 5.0, (greedy, random_mean)


def test_confirms_explicitly_when_unsure_and_not_when_sure(compiled, run):
    """At confidence 0.2-0.4 the learned act for every slot is the explicit confirmation;
    at 0.9 it never is (the robot moves on, or confirms implicitly)."""
    game, _ = compiled
    labels = [a.label for a in game.model.system_acts]

    def best(form: str, conf: float) -> str:
        i = form_index(game, form)
        state = game.space.encode(i, [round(conf * 10) - 1])
        values = run.agent.values(state, i)
        return labels[run.agent.allowed[i][int(np.argmax(values))]]

    for form in (f"deciding_{slot}" for slot in SLOTS):
        for conf in (0.2, 0.3, 0.4):
            assert best(form, conf).startswith("ExplicitConfirm"), (form, conf, best(form, conf))
        assert not best(form, 0.9).startswith("ExplicitConfirm"), (form, best(form, 0.9))


def test_cli_train_json(tmp_path):
    r = subprocess.run([sys.executable, "-m", "rdsl.cli", "train", str(GAME), "--dialogues", "1500",
                        "--window", "300", "--json", "--out", str(tmp_path)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["game"] == "wayfinding" and summary["dialogues"] == 1500
    assert (tmp_path / "policy.npz").exists()


# The reward as it was first written: an item per grounding rule, each evaluated before its act's rules.
PER_ACT_ITEMS = """\
    on system Request(Time) if Destination.status == filled and heard_place != goal_place then wrong else 0
    on system Request(Mode) if Time.status == filled and heard_hour != goal_hour then wrong else 0
    on system Provide(Route) if Mode.status == filled and heard_access != goal_access then wrong else 0
    on user Confirm(Yes) if (Destination.status == confirming or Destination.status == implied)
        and heard_place != goal_place then wrong else 0
    on user Confirm(Yes) if (Time.status == confirming or Time.status == implied) and heard_hour != goal_hour
        then wrong else 0
    on user Confirm(Yes) if Mode.status == confirming and heard_access != goal_access then wrong else 0
    on user InformTime(_) | InformMode(_) | Silence() if Destination.status == implied and heard_place != goal_place
        then wrong else 0
    on user InformDestination(_) | InformMode(_) | Silence() if Time.status == implied and heard_hour != goal_hour
        then wrong else 0
"""


def test_becomes_items_pay_what_the_per_act_items_paid(compiled):
    """docs/wayfinding.md: the three `becomes` items replaced eight per-act items with equal results."""
    compiled, _ = compiled
    text = GAME.read_text(encoding="utf-8")
    start = text.index("    // a slot settled on a wrong value")
    end = text.index("\n}\n", start) + 1  # the reward block's closing brace
    old, _, _ = compile_file(GAME, text=text[:start] + PER_ACT_ITEMS + text[end:])
    assert len(old.model.reward.acts) == 8 and not old.model.reward.becomes
    assert len(compiled.model.reward.becomes) == 3 and not compiled.model.reward.acts
    settings = Settings.from_game(compiled, dialogues=1500)
    for seed in (0, 1):
        new_run, old_run = train(compiled, settings, seed=seed), train(old, settings, seed=seed)
        np.testing.assert_array_equal(new_run.rewards, old_run.rewards)
        assert new_run.agent.q == old_run.agent.q
