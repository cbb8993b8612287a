"""The three sub-games keep their standalone bytes (issue 13, docs/design/hierarchy.md §6.2 and §8, G1).

games/arm_imitation.rdl, games/quiz.rdl and games/simon_says.rdl gain parameters (`param max_length`,
`param rounds`, the user model's `param engagement`) and outcomes (`outcome won`, `outcome left`) so that a
companion game can invoke them. Alone, each parameter takes its default, and the effects it guards draw
nothing new there. So each game must still be the game it was: tests/fixtures/*_v1.rdl keep their texts
as they were before, and here the shipped game and its v1 text compile to the same state space and mask,
and train (a fixed seed, every channel condition) to the same curve.csv, the same policy (its states and Q
values) and the same end of both random streams. docs/results.md is computed from these games, so its numbers
stand while this test passes. The interpreter is enough here: tests/test_backends.py checks that each shipped
game writes the interpreter's bytes on the compiled backend too, so the shipped game's compiled bytes are its
v1 text's (the v1 texts' own kernels would cost about a minute of numba compilation on a cold cache).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from rdsl.compiler.compile import compile_file, compile_with
from rdsl.runtime.agent import Settings
from rdsl.runtime.experiment import default_conditions
from rdsl.runtime.train import train, write_outputs

ROOT = Path(__file__).resolve().parent.parent
GAMES = ("arm_imitation", "quiz", "simon_says")
DIALOGUES = {"arm_imitation": 600, "quiz": 800, "simon_says": 800}
SEED = 7


def _shipped(name: str) -> Path:
    return ROOT / "games" / f"{name}.rdl"


def _v1(name: str) -> Path:
    return ROOT / "tests" / "fixtures" / f"{name}_v1.rdl"


@functools.cache
def _pair(name: str):
    """The shipped game and its v1 text, compiled."""
    return compile_file(_shipped(name))[0], compile_file(_v1(name))[0]


def _trained(game, backend: str, condition: str, out: Path, dialogues: int) -> dict:
    """Train, write the run's files to `out`, and say where both random streams ended."""
    settings = Settings.from_game(game, dialogues=dialogues)
    result = train(game, settings, seed=SEED, channels=condition, backend=backend)
    write_outputs(out, game, result, window=50)
    env_draws, agent_draws = result.streams
    return {"env": env_draws.state(), "agent": agent_draws.state()}


def _policy(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with np.load(path, allow_pickle=False) as p:
        return p["states"], p["q"]


@pytest.mark.parametrize("name", GAMES)
def test_the_shipped_game_has_the_state_space_of_v1(name):
    new, old = _pair(name)
    assert (new.relational_states, new.propositional_states) == (old.relational_states, old.propositional_states)
    assert new.form_names == old.form_names
    assert list(new.space.sizes) == list(old.space.sizes)
    assert (new.system_acts, new.user_acts) == (old.system_acts, old.user_acts)
    np.testing.assert_array_equal(new.mask, old.mask)
    assert [b.slots for b in new.program.beliefs] == [b.slots for b in old.program.beliefs]


@pytest.mark.parametrize("name", GAMES)
def test_the_shipped_game_trains_to_the_bytes_of_v1(name, tmp_path):
    new, old = _pair(name)
    backend = "interp"
    for condition in dict.fromkeys(default_conditions(old)):
        a, b = tmp_path / f"new-{condition}", tmp_path / f"v1-{condition}"
        ends_a = _trained(new, backend, condition, a, DIALOGUES[name])
        ends_b = _trained(old, backend, condition, b, DIALOGUES[name])
        where = f"{name} {backend} {condition}"
        assert (a / "curve.csv").read_bytes() == (b / "curve.csv").read_bytes(), f"{where}: curve.csv differs"
        (states_a, q_a), (states_b, q_b) = _policy(a / "policy.npz"), _policy(b / "policy.npz")
        np.testing.assert_array_equal(states_a, states_b, err_msg=f"{where}: the policy's states differ")
        np.testing.assert_array_equal(q_a, q_b, err_msg=f"{where}: the policy's Q values differ")
        assert ends_a == ends_b, f"{where}: the random streams end elsewhere (a draw was added or removed)"


def test_the_comparison_sees_one_changed_rate(tmp_path):
    """Not vacuous: the quiz's v1 text with its child's coherence 0.9 → 0.89 trains to other bytes."""
    old = _pair("quiz")[1]
    changed = compile_with(_v1("quiz"), [("user.coherence", "0.89")])[0]
    _trained(old, "interp", "joint", tmp_path / "v1", DIALOGUES["quiz"])
    _trained(changed, "interp", "joint", tmp_path / "changed", DIALOGUES["quiz"])
    assert (tmp_path / "v1" / "curve.csv").read_bytes() != (tmp_path / "changed" / "curve.csv").read_bytes()
