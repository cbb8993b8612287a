"""`observe … when COND` (a guard against stray evidence) and `observe … against X` (negative
evidence: a "no" to "did you say X?"), issue 14 item 2, with posteriors worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from rdsl.runtime.env import DialogueEnv, Recognition

from runtime_helpers import game, sys_act, user_act

SPEECH = 0


@pytest.fixture(scope="module")
def g():
    return game("colour_check")


def heard(g, label: str, confidence: float) -> list[Recognition]:
    return [Recognition(SPEECH, -1, user_act(g, label), confidence, 0)]


def posterior(env: DialogueEnv) -> np.ndarray:
    return env.trackers["heard"].posteriors()[0]


def test_a_no_is_evidence_against_the_value_asked_about(g):
    env = DialogueEnv(g, "joint", live=True)
    env.reset(0)
    env.step(sys_act(g, "Ask()"), heard=heard(g, "Say(red)", 0.9))
    # uniform prior × (0.9 on red, 0.1 / 2 on the others)
    np.testing.assert_allclose(posterior(env), [0.9, 0.05, 0.05])
    assert env.variables()["guess"] == "red"
    env.step(sys_act(g, "Check()"), heard=heard(g, "No()", 0.8))
    # against red: 1 − 0.8 on red, 0.8 on each other value
    expected = np.array([0.9 * 0.2, 0.05 * 0.8, 0.05 * 0.8])
    np.testing.assert_allclose(posterior(env), expected / expected.sum())


def test_a_no_lowers_its_value_however_many_values_there_are(g):
    """With (1 − c)/(k − 1) on the others, as for a positive recognition, a 'no' would favour X."""
    env = DialogueEnv(g, "joint", live=True)
    env.reset(0)
    env.step(sys_act(g, "Ask()"), heard=heard(g, "Say(red)", 1 / 3))  # no information: uniform
    np.testing.assert_allclose(posterior(env), [1 / 3] * 3)
    env.step(sys_act(g, "Check()"), heard=heard(g, "No()", 0.6))
    p = posterior(env)
    np.testing.assert_allclose(p, np.array([0.4, 0.6, 0.6]) / 1.6)
    assert p[0] < p[1] == p[2]


@pytest.mark.parametrize("c, expected", [
    (0.8, [0.9 * 0.2, 0.05 * 0.8, 0.05 * 0.8]),  # above 0.5: lowers red
    (0.5, [0.9, 0.05, 0.05]),  # 0.5 on every state: no change
    (0.3, [0.9 * 0.7, 0.05 * 0.3, 0.05 * 0.3]),  # below 0.5: raises red
])
def test_a_no_lowers_its_value_only_above_one_half(g, c, expected):
    """Evidence 1 − c on X and c on each other state multiplies X's odds by (1 − c)/c (docs/language.md §13)."""
    env = DialogueEnv(g, "joint", live=True)
    env.reset(0)
    env.step(sys_act(g, "Ask()"), heard=heard(g, "Say(red)", 0.9))
    before = posterior(env)[0]
    env.step(sys_act(g, "Check()"), heard=heard(g, "No()", c))
    p = posterior(env)
    np.testing.assert_allclose(p, np.array(expected) / sum(expected))
    if c == 0.5:
        assert np.isclose(p[0], before)
    else:
        assert (p[0] < before) == (c > 0.5)


def test_a_guard_stops_stray_evidence(g):
    env = DialogueEnv(g, "joint", live=True)
    env.reset(0)
    env.step(sys_act(g, "Ask()"), heard=heard(g, "Say(blue)", 0.7))
    before = posterior(env).copy()
    env.step(sys_act(g, "Accept()"), heard=heard(g, "Say(green)", 0.99))  # Stage is settled when it is heard
    np.testing.assert_array_equal(posterior(env), before)
    assert env.variables()["guess"] == "blue"  # the game's own rule has the same guard


def test_a_guard_is_read_after_the_robots_act(g):
    env = DialogueEnv(g, "joint", live=True)
    env.reset(0)
    # `on system Ask() { Stage := check }` runs before the user's turn is heard, so the guard holds
    env.step(sys_act(g, "Ask()"), heard=heard(g, "No()", 0.9))
    np.testing.assert_allclose(posterior(env), np.array([0.1, 0.9, 0.9]) / 1.9)


def test_both_backends_give_the_same_bytes_with_the_clauses(g):
    from rdsl.runtime.agent import Settings
    from rdsl.runtime.native import kernel_for
    from rdsl.runtime.train import train

    kernel, why = kernel_for(g)
    assert kernel is not None, why
    settings = Settings(dialogues=400, max_turns=10)
    for channels in ("joint", "speech"):
        a = train(g, settings, seed=4, channels=channels, backend="interp")
        b = train(g, settings, seed=4, channels=channels, backend="compiled")
        assert a.rewards.tobytes() == b.rewards.tobytes() and a.turns.tobytes() == b.turns.tobytes()
        assert {s: list(v) for s, v in a.agent.q.items()} == {s: list(v) for s, v in b.agent.q.items()}
