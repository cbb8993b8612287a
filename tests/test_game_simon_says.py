"""Simon says (games/simon_says.rdl): it compiles without warnings, and it learns.

The figures are those of docs/simon_says.md. With the game's own learning settings
(5,000 dialogues) and seed 0, the first 500 dialogues average 2.39 and the last 500
5.11. On the same 2,000 evaluation dialogues (seed 0), the greedy policy scores 5.91,
the fixed policy that judges at once by the belief 5.13 and the random one -11.75.
The thresholds leave a margin of about half the measured gap on each.
"""

from __future__ import annotations

import numpy as np
import pytest

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import QAgent, Settings
from rdsl.runtime.train import evaluate, train

from runtime_helpers import ROOT

SIMON = ROOT / "games" / "simon_says.rdl"
SEED = 0
WINDOW = 500
EVAL = 2000


@pytest.fixture(scope="module")
def simon():
    game, warnings, _ = compile_file(SIMON)
    return game, warnings


@pytest.fixture(scope="module")
def trained(simon):
    game, _ = simon
    return train(game, Settings.from_game(game), seed=SEED)


def _bound(game, state: int) -> tuple[str, dict[str, str]]:
    """A state's form and its bound fields' values, by label."""
    form, values = game.space.decode(state)
    fields = [game.model.fields[f] for f in game.model.forms[form].bound]
    return game.form_names[form], {f.label: str(f.domain.value(v)) for f, v in zip(fields, values)}


def judge_at_once(game, state: int) -> str:
    """The fixed policy: judge at once, by what the robot believes (by the kind of command alone
    while nothing is seen: a child mostly obeys "Simon says" and mostly resists a trick)."""
    form, v = _bound(game, state)
    simon = v["Kind"] == "simon"
    if form.startswith("blind"):
        moved = simon
    elif form == "judge":
        moved = float(v["Evidence.moved"]) >= 0.5
    else:
        moved = v["Believed"] == "moved"
    return "Correct()" if moved == simon else "Wrong()"


def fixed_agent(game, rule) -> QAgent:
    """A policy written by hand: in every decision state, the act `rule` names."""
    agent = QAgent(game, Settings.from_game(game))
    for form in range(len(game.form_names)):
        acts = [game.system_acts[a] for a in agent.allowed[form]]
        if len(acts) < 2:
            continue
        first = game.space.offsets[form]
        for state in range(first, first + game.space.sizes[form]):
            agent.q[state] = [1.0 if a == rule(game, state) else 0.0 for a in acts]
    return agent


def test_simon_says_compiles_without_warnings(simon):
    game, warnings = simon
    assert warnings == []
    assert game.name == "simon_says"
    # intro, simon, plain, finish, bye: 1 each; blind 2 (kinds); judge 2 × 11 tenths; blind_2 2; judge_2 2 × 2
    assert game.relational_states == 35
    # Stage 4 · Kind 2 · Evidence (2 · 11 · 3) · Believed 2 · Done 2
    assert game.propositional_states == 2_112


def test_simon_says_learns(simon, trained):
    game, _ = simon
    assert len(trained.rewards) == 5000  # the game's learning block
    first, last = trained.window_means(WINDOW)
    assert last > first + 1.5, (first, last)  # measured: 2.39 -> 5.11


def test_learned_beats_random_and_judging_at_once(simon, trained):
    """On the same evaluation dialogues (one seed), the greedy policy beats chance and the fixed
    policy that never asks to see the pose again."""
    game, _ = simon
    learned = float(np.mean(evaluate(game, trained.agent, EVAL, SEED)))
    at_once = float(np.mean(evaluate(game, fixed_agent(game, judge_at_once), EVAL, SEED)))
    chance = float(np.mean(evaluate(game, None, EVAL, SEED)))
    assert learned > chance + 8.0, (learned, chance)  # measured: 5.91 against -11.75
    assert learned > at_once + 0.4, (learned, at_once)  # measured: 5.91 against 5.13


def test_learned_policy_judges_by_belief_and_kind(simon, trained):
    """Greedy: a sure belief is judged (praise for a move on a Simon command, "Oops!" for a move on a
    trick), and an even one makes the robot look again."""
    game, _ = simon
    agent = trained.agent
    form = game.form_names.index("judge")  # Kind (simon, plain) × Evidence.moved (0.0 .. 1.0)
    acts = [game.system_acts[a] for a in agent.allowed[form]]
    first = game.space.offsets[form]

    def best(kind: int, tenth: int) -> str:
        state = first + kind * 11 + tenth
        assert _bound(game, state)[1]["Evidence.moved"] == str(tenth / 10)
        return acts[int(np.argmax(agent.q[state]))]

    simon_kind, plain_kind = 0, 1
    assert best(simon_kind, 9) == "Correct()" and best(plain_kind, 9) == "Wrong()"
    assert best(simon_kind, 1) == "Wrong()" and best(plain_kind, 1) == "Correct()"
    assert best(simon_kind, 5) == "Look()" and best(plain_kind, 5) == "Look()"
