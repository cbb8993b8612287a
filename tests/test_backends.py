"""The compiled backend writes the interpreter's bytes: every game, every channel condition, resumed runs too."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rdsl.compiler.compile import compile_file
from rdsl.runtime import experiment
from rdsl.runtime.agent import Settings
from rdsl.runtime.evaluate import GameRuntimeError
from rdsl.runtime.experiment import default_conditions
from rdsl.runtime.native import kernel_for
from rdsl.runtime.train import train, write_outputs

ROOT = Path(__file__).resolve().parent.parent
GAMES = sorted(ROOT.glob("games/*.rdl")) + [ROOT / "docs" / "tutorial" / "colours.rdl"] + \
    sorted(ROOT.glob("tests/games/*.rdl"))
# a root of a hierarchy (it declares a `subgame`) trains through rdsl.runtime.hsmq: test_hierarchies_... below
ROOTS = [p for p in GAMES if any(line.startswith("subgame ") for line in p.read_text().splitlines())]
GAMES = [p for p in GAMES if p not in ROOTS]
# games the compiled backend hands to the interpreter, and why
INTERPRETED = {"chained.rdl": "is not star-shaped"}
# long_evidence runs every dialogue to its 3,000-turn limit: 30 dialogues are 90,000 turns a condition
DIALOGUES = {"arm_imitation.rdl": 300, "long_evidence.rdl": 30}
OUTPUTS = ("policy.npz", "curve.csv", "summary.json", "policy_usage.npz")


def _game(path: Path):
    return compile_file(path)[0]


def _conditions(game) -> list[str]:
    return list(dict.fromkeys(default_conditions(game)))


def _run(game, backend: str, condition: str, out: Path, dialogues: int, seed: int = 3) -> dict:
    settings = Settings.from_game(game, dialogues=dialogues)
    result = train(game, settings, seed=seed, channels=condition, backend=backend)
    write_outputs(out, game, result, window=50)
    env_draws, agent_draws = result.streams
    return {"env": env_draws.state(), "agent": agent_draws.state()}


@pytest.mark.parametrize("path", GAMES, ids=[p.name for p in GAMES])
def test_both_backends_write_the_same_files(path, tmp_path):
    game = _game(path)
    kernel, why = kernel_for(game)
    if path.name in INTERPRETED:
        assert kernel is None and INTERPRETED[path.name] in why
        return
    assert kernel is not None, why
    n = DIALOGUES.get(path.name, 400)
    for condition in _conditions(game):
        a, b = tmp_path / f"interp-{condition}", tmp_path / f"compiled-{condition}"
        try:
            streams_a = _run(game, "interp", condition, a, n)
        except GameRuntimeError:  # the game does something impossible: so must the kernel
            with pytest.raises(GameRuntimeError):
                _run(game, "compiled", condition, b, n)
            continue
        streams_b = _run(game, "compiled", condition, b, n)
        for name in OUTPUTS:
            assert (a / name).read_bytes() == (b / name).read_bytes(), f"{path.name} {condition}: {name} differs"
        assert streams_a == streams_b, f"{path.name} {condition}: the random streams end elsewhere"


def test_the_compiled_backend_takes_only_allowed_acts():
    game = _game(ROOT / "games" / "arm_imitation.rdl")
    result = train(game, Settings.from_game(game, dialogues=1500), seed=0, backend="compiled")
    n_acts = game.mask.shape[1]
    forms, acts = np.divmod(result.trace.codes, n_acts)
    assert len(acts) == int(result.turns.sum()) > 10_000
    assert game.mask[forms, acts].all()


def test_run_time_errors_say_what_the_interpreter_says():
    from rdsl.runtime.evaluate import GameRuntimeError

    path = ROOT / "tests" / "games" / "one_eye.rdl"
    game = _game(path)
    places = {}
    for backend in ("interp", "compiled"):
        with pytest.raises(GameRuntimeError) as e:
            train(game, Settings.from_game(game, dialogues=50), seed=0, channels="voice", backend=backend)
        places[backend] = (*e.value.where(), e.value.seed)
    assert places["compiled"] == places["interp"]  # the message, the place, the rule, the turn, the dialogue
    message, span, rule, turn, dialogue, seed = places["compiled"]
    assert "index 0 outside a sequence of length 0" in message
    lines = path.read_text().splitlines()
    assert span is not None and "[0]" in lines[span.line - 1][span.column - 1:]  # the statement that indexed
    assert rule is not None and rule.line <= span.line and lines[rule.line - 1].lstrip().startswith(("on ", "respond"))
    assert turn >= 1 and dialogue >= 1 and seed == 0


def test_the_equality_is_not_vacuous(tmp_path):
    """Another seed gives other files: the comparison above would see a backend that ignored its input."""
    game = _game(ROOT / "games" / "arm_imitation.rdl")
    _run(game, "compiled", "joint", tmp_path / "a", 200, seed=3)
    _run(game, "compiled", "joint", tmp_path / "b", 200, seed=4)
    assert (tmp_path / "a" / "curve.csv").read_bytes() != (tmp_path / "b" / "curve.csv").read_bytes()


@pytest.mark.parametrize("stop_after", [1, 3])
def test_a_stopped_compiled_run_resumes_to_the_same_bytes(tmp_path, stop_after):
    from rdsl.runtime.train import load_checkpoint, save_checkpoint

    game = _game(ROOT / "games" / "arm_imitation.rdl")
    settings = Settings.from_game(game, dialogues=2000)
    whole = train(game, settings, seed=5, channels="speech", backend="interp")
    write_outputs(tmp_path / "whole", game, whole, window=100)
    asked = []

    def should_stop() -> bool:
        asked.append(1)
        return len(asked) > stop_after

    part = train(game, settings, seed=5, channels="speech", backend="compiled", should_stop=should_stop)
    assert 0 < len(part.rewards) < settings.dialogues
    save_checkpoint(tmp_path / "checkpoint.npz", game, part, window=100)
    checkpoint = load_checkpoint(tmp_path / "checkpoint.npz", game)
    rest = train(game, settings, seed=5, channels="speech", backend="compiled", resume=checkpoint)
    write_outputs(tmp_path / "resumed", game, rest, window=100)
    for name in OUTPUTS:
        assert (tmp_path / "whole" / name).read_bytes() == (tmp_path / "resumed" / name).read_bytes(), name


def test_an_interpreted_checkpoint_resumes_on_the_compiled_backend(tmp_path):
    from rdsl.runtime.train import load_checkpoint, save_checkpoint

    game = _game(ROOT / "games" / "quiz.rdl")
    settings = Settings.from_game(game, dialogues=600)
    whole = train(game, settings, seed=2, backend="compiled")
    asked = []
    part = train(game, settings, seed=2, backend="interp", should_stop=lambda: asked.append(1) or len(asked) > 250)
    save_checkpoint(tmp_path / "checkpoint.npz", game, part)
    rest = train(game, settings, seed=2, backend="compiled", resume=load_checkpoint(tmp_path / "checkpoint.npz", game))
    assert np.array_equal(whole.rewards, rest.rewards) and np.array_equal(whole.turns, rest.turns)
    assert whole.agent.q == rest.agent.q


def test_the_experiment_gives_the_same_results_on_both_backends(tmp_path):
    game = _game(ROOT / "games" / "arm_imitation.rdl")
    settings = Settings.from_game(game, dialogues=150)
    out = {}
    for backend in ("interp", "compiled"):
        raw, failures = experiment.run(game, settings, [0, 1], ("joint", "gesture"), jobs=1, backend=backend)
        assert not failures
        results = experiment.analyse(raw, 50, 150, [0, 1], ("joint", "gesture"), failures)
        out[backend] = json.dumps(results, sort_keys=True)
    assert out["interp"] == out["compiled"]




def _messages(game, **kw) -> dict[str, str]:
    """Each backend's message, after checking that both name the same place, rule, turn and dialogue."""
    out, places = {}, {}
    for backend in ("interp", "compiled"):
        with pytest.raises(GameRuntimeError) as e:
            train(game, Settings.from_game(game, dialogues=20), seed=0, backend=backend, **kw)
        out[backend] = str(e.value)
        places[backend] = e.value.where()
    assert places["interp"] == places["compiled"]
    assert places["interp"][3] is not None and places["interp"][4] >= 1
    return out


def test_no_form_holds_says_the_state_on_both_backends(tmp_path):
    from test_cli_runtime_errors import STUCK

    path = tmp_path / "stuck.rdl"
    path.write_text(STUCK)
    messages = _messages(_game(path))
    assert messages["compiled"] == messages["interp"] == "no logical form holds in the state Phase(middle)"


def test_contradictory_evidence_names_the_slot_on_both_backends(tmp_path):
    text = (ROOT / "tests" / "games" / "wide.rdl").read_text().replace("error 0.3", "error 0").replace(
        "Beta(5, 2) right, Beta(2, 5) wrong", "Fixed(1) right, Fixed(1) wrong").replace(
        "confusion(0.8)", "confusion(1.0)")
    path = tmp_path / "contradiction.rdl"
    path.write_text(text)
    messages = _messages(_game(path))
    assert messages["compiled"] == messages["interp"]
    assert "slot 1 of belief 'heard' has probability 0.0" in messages["compiled"]


def test_without_numba_the_interpreter_runs_and_says_so_once(tmp_path):
    import subprocess
    import sys

    game = ROOT / "games" / "quiz.rdl"
    args = ["train", str(game), "--dialogues", "200", "--window", "50", "--seed", "1"]
    blocked = ("import sys; sys.modules['numba'] = None\n"  # as on a platform without numba's wheels
               "from rdsl.cli import main; sys.exit(main(sys.argv[1:]))")
    without = subprocess.run([sys.executable, "-c", blocked, *args, "--out", str(tmp_path / "without")],
                             capture_output=True, text=True, cwd=ROOT)
    assert without.returncode == 0, without.stderr
    assert without.stderr.count("numba cannot be imported") == 1, without.stderr
    assert "running the interpreter" in without.stderr
    with_numba = subprocess.run([sys.executable, "-m", "rdsl.cli", *args, "--out", str(tmp_path / "with")],
                                capture_output=True, text=True, cwd=ROOT)
    assert with_numba.returncode == 0, with_numba.stderr
    assert "numba cannot be imported" not in with_numba.stderr
    for name in OUTPUTS:
        assert (tmp_path / "without" / name).read_bytes() == (tmp_path / "with" / name).read_bytes(), name


def test_an_unusable_kernel_cache_runs_the_interpreter_and_says_why(tmp_path):
    import os
    import subprocess
    import sys

    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    args = ["train", str(ROOT / "games" / "quiz.rdl"), "--dialogues", "100", "--window", "20"]
    r = subprocess.run([sys.executable, "-m", "rdsl.cli", *args, "--out", str(tmp_path / "a")], capture_output=True,
                       text=True, cwd=ROOT, env={**os.environ, "RDSL_CACHE": str(blocker / "cache")})
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("cannot be used") == 1 and "running the interpreter" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    ok = subprocess.run([sys.executable, "-m", "rdsl.cli", *args, "--out", str(tmp_path / "b")], capture_output=True,
                        text=True, cwd=ROOT)
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "a" / "curve.csv").read_bytes() == (tmp_path / "b" / "curve.csv").read_bytes()


def test_a_damaged_kernel_folder_is_built_again(tmp_path, monkeypatch):
    from rdsl.runtime.native import kernel

    monkeypatch.setenv("RDSL_CACHE", str(tmp_path))
    monkeypatch.setattr(kernel, "_LOADED", {})  # not the kernel this process loaded from the usual cache
    game = _game(ROOT / "tests" / "games" / "semi.rdl")
    first = kernel.load(game)
    assert first.folder.parent == tmp_path / "kernels"
    tables = first.folder / "tables.npz"
    good = tables.read_bytes()
    tables.write_bytes(good[: len(good) // 2])  # a build cut short
    monkeypatch.setattr(kernel, "_LOADED", {})
    again = kernel.load(game)
    assert again.folder == first.folder and tables.read_bytes() == good
    settings = Settings.from_game(game, dialogues=30)
    assert np.array_equal(again.train(settings, 1).rewards, train(game, settings, seed=1, backend="interp").rewards)


def test_without_the_form_cache_the_kernel_finds_the_same_forms(monkeypatch):
    """A game whose constrained fields have too many values for the cache classifies every state anew."""
    game = _game(ROOT / "games" / "arm_imitation.rdl")
    kernel, _ = kernel_for(game)
    monkeypatch.setattr(kernel.layout, "form_cache_size", 0)
    settings = Settings.from_game(game, dialogues=300)
    uncached = kernel.train(settings, 2, "speech")
    reference = train(game, settings, seed=2, channels="speech", backend="interp")
    assert np.array_equal(uncached.rewards, reference.rewards) and uncached.agent.q == reference.agent.q


def test_games_that_differ_in_simulator_numbers_share_one_kernel_and_keep_their_own_numbers():
    """The channels' errors and confidences and the user model's coherence and weights reach the kernel in
    its frame: a --set cell or a fitted game compiles nothing new, and still runs its own numbers."""
    from rdsl.compiler.compile import compile_with
    from rdsl.runtime.native import kernel_for

    arm = ROOT / "games" / "arm_imitation.rdl"
    base = compile_file(arm)[0]
    variant = compile_with(arm, [("channel.speech.error", "0.4"), ("user.coherence", "0.7"),
                                 ("channel.gesture.confidence.right", "Uniform(0.5, 1)"),
                                 ("user.choose.1.1", "0.5"), ("user.choose.1.2", "0.5")])[0]
    assert kernel_for(base)[0].folder == kernel_for(variant)[0].folder
    settings = Settings.from_game(variant, dialogues=300)
    a, b = (train(variant, settings, seed=1, backend=x) for x in ("interp", "compiled"))
    assert a.rewards.tolist() == b.rewards.tolist() and a.agent.q == b.agent.q
    assert train(base, settings, seed=1, backend="compiled").rewards.tolist() != b.rewards.tolist()


@pytest.mark.parametrize("path", ROOTS, ids=[p.name for p in ROOTS])
def test_hierarchies_write_the_same_files_on_both_backends(path, tmp_path):
    """Every agent learning (HSMQ), in each condition of the root's sources (its channels, its sub-games)."""
    from rdsl.runtime.hsmq import train_hierarchy
    from rdsl.runtime.native import hierarchy_kernel_for

    game = _game(path)
    kernel, why = hierarchy_kernel_for(game)
    assert kernel is not None, why
    settings = Settings.from_game(game, dialogues=300)
    sources = [c.name for c in game.model.channels] + [g.name for g in game.model.subgames]
    for condition in ["joint", *sources]:
        a, b = tmp_path / f"interp-{condition}", tmp_path / f"compiled-{condition}"
        ra = train_hierarchy(game, settings, seed=3, channels=condition)
        rb = kernel.train(settings, seed=3, channels=condition)
        write_outputs(a, game, ra, window=50)
        write_outputs(b, game, rb, window=50)
        for name in OUTPUTS:
            assert (a / name).read_bytes() == (b / name).read_bytes(), f"{path.name} {condition}: {name} differs"
        assert [d.state() for d in ra.streams] == [d.state() for d in rb.streams], f"{path.name} {condition}"
        assert {k: v.q for k, v in ra.agents.items()} == {k: v.q for k, v in rb.agents.items()}
