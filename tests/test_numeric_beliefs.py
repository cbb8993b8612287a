"""Beliefs over numbers (issue 14, item 2): nodes over a range, CPT rows keyed by numbers, `near(p)`,
observations that bind a number, `against` a number, and beliefs over sequences of integers, with the
posteriors worked out by hand. The counting game (tests/games/counting.rdl) has no twin enumeration and
no table between names and numbers; it learns, and both backends give its bytes (tests/test_backends.py)."""

from __future__ import annotations

import numpy as np
import pytest

from rdsl.runtime.agent import Settings
from rdsl.runtime.env import DialogueEnv, Recognition
from rdsl.runtime.train import evaluate, train
from rdsl.syntax.format import format_text

from runtime_helpers import GAMES, game, game_from_text, sys_act, user_act

SPEECH, GESTURE = 0, 1


@pytest.fixture(scope="module")
def g():
    return game("counting")


def heard(g, *said: tuple[int, str, float]) -> list[Recognition]:
    return [Recognition(ch, -1, user_act(g, label), c, k) for k, (ch, label, c) in enumerate(said)]


def posterior(env: DialogueEnv, slot: int = 0) -> np.ndarray:
    return env.trackers["heard"].posteriors()[slot]


def node(g, name: str):
    return next(n for n in g.model.beliefs[0].nodes if n.name == name)


def test_a_node_over_a_range_has_numbers_for_states(g):
    assert node(g, "Blocks").states == (0, 1, 2, 3, 4, 5)
    assert g.model.beliefs[0].element.kind == "range"
    assert g.model.beliefs[0].to_element == (0, 1, 2, 3, 4, 5)


def test_near_keeps_the_value_and_spreads_the_rest_over_its_neighbours(g):
    cpt = np.array(node(g, "Said").cpt)  # rows: Said; columns: Blocks
    hand = np.zeros((6, 6))
    for b in range(6):
        hand[b, b] = 0.7
        near = [x for x in (b - 1, b + 1) if 0 <= x <= 5]
        for x in near:
            hand[x, b] = 0.3 / len(near)  # at 0 and 5, all 0.3 on the one neighbour
    np.testing.assert_allclose(cpt, hand)
    assert cpt[1, 0] == pytest.approx(0.3) and cpt[0, 1] == pytest.approx(0.15)


def test_rows_keyed_by_numbers_are_the_parents_values(g):
    cpt = np.array(node(g, "Fingers").cpt)
    np.testing.assert_allclose(cpt[:, 0], [0.8, 0.2, 0, 0, 0, 0])  # the row '0:'
    np.testing.assert_allclose(cpt[:, 3], [0, 0, 0.1, 0.8, 0.1, 0])  # the row '3:'


def test_posteriors_over_a_number_by_hand(g):
    env = DialogueEnv(g, "joint", live=True)
    env.reset(0)
    env.step(sys_act(g, "Ask()"), heard=heard(g, (SPEECH, "Say(3)", 0.9)))
    # a uniform prior; Said is a leaf of Blocks, so the recognition is the message
    # Σ_s p(s | b) · l(s) = 0.02 + (0.9 − 0.02) · p(Said = 3 | b), with l = 0.9 on 3 and 0.1 / 5 elsewhere
    said3 = np.array([0, 0, 0.15, 0.7, 0.15, 0])
    m1 = 0.02 + 0.88 * said3
    np.testing.assert_allclose(posterior(env), m1 / m1.sum())
    np.testing.assert_allclose(posterior(env), [0.02, 0.02, 0.152, 0.636, 0.152, 0.02])
    assert env.trackers["heard"].estimate() == (3,)
    assert env.variables()["guess"] == 3  # `guess := heard[0]`: a number, where numbers are
    env.step(sys_act(g, "Recount()"), heard=heard(g, (GESTURE, "Show(4)", 0.8)))
    fingers4 = np.array([0, 0, 0, 0.1, 0.8, 0.2])  # p(Fingers = 4 | b): the column 4 of the rows 3:, 4: and 5:
    m2 = 0.04 + 0.76 * fingers4
    np.testing.assert_allclose(posterior(env), m1 * m2 / (m1 * m2).sum())


def test_a_no_counts_against_the_number_asked_about(g):
    env = DialogueEnv(g, "joint", live=True)
    env.reset(0)
    env.step(sys_act(g, "Ask()"), heard=heard(g, (SPEECH, "Say(3)", 0.9)))
    env.step(sys_act(g, "Check()"), heard=heard(g, (SPEECH, "No()", 0.9)))
    # against guess = 3 on Said: 1 − 0.9 on Said = 3 and 0.9 on every other value, lifted to Blocks
    said3 = np.array([0, 0, 0.15, 0.7, 0.15, 0])
    m1, m2 = 0.02 + 0.88 * said3, 0.9 + (0.1 - 0.9) * said3
    p = posterior(env)
    np.testing.assert_allclose(p, m1 * m2 / (m1 * m2).sum())
    assert p[3] < posterior_before(g)[3]


def posterior_before(g) -> np.ndarray:
    env = DialogueEnv(g, "joint", live=True)
    env.reset(0)
    env.step(sys_act(g, "Ask()"), heard=heard(g, (SPEECH, "Say(3)", 0.9)))
    return posterior(env)


DIGITS = """
game digits "A code of three digits, said one after another"
domain Digit = 0 .. 9
domain Code = Digit[..3]
domain Heard = -1 .. 9  // -1: nothing was said
predicate Stage = {ask, done}
l01 := Stage(ask)
l02 := Stage(done)
goal l02
system Ask() "What is the code?"
user Say(d: Digit) "{{ d }}"
user Silence() "[silent]"
allow l01: Ask()
on system Ask() { Stage := done }
user model {
    silence Silence()
    respond Ask() { say Say(4)  say Say(7)  say Say(1) }
}
channel speech {
    error 0.1
    carries Say(_)
}
belief code: Code {
    node Digit: Heard = [0.1, 0.09, 0.09, 0.09, 0.09, 0.09, 0.09, 0.09, 0.09, 0.09, 0.09]
    node Said: Heard given Digit = confusion(0.8)
    observe Said from speech Say(d)
    estimate Digit
}
reward { goal if code == [4, 7, 1] then 1 else 0 }
"""


@pytest.fixture(scope="module")
def digits():
    return game_from_text("digits", DIGITS)


def test_a_belief_over_a_sequence_of_integers_fills_a_slot_per_number(digits):
    env = DialogueEnv(digits, "joint", live=True)
    env.reset(0)
    says = [(SPEECH, "Say(4)", 0.9), (SPEECH, "Say(7)", 0.6), (SPEECH, "Say(1)", 0.95)]
    env.step(sys_act(digits, "Ask()"), heard=heard(digits, *says))
    tracker = env.trackers["code"]
    assert tracker.estimate() == (4, 7, 1)
    prior = np.array([0.1] + [0.09] * 10)
    for slot, (_, label, c) in enumerate(says):
        said = int(label[4:-1]) + 1  # the state index of the number: -1 is state 0
        row = np.full(11, 0.02)  # confusion(0.8): 0.8 on the value, 0.2 / 10 on the others
        row[said] = 0.8
        m = (1 - c) / 10 + (c - (1 - c) / 10) * row
        np.testing.assert_allclose(tracker.posteriors()[slot], prior * m / (prior * m).sum())
    score = np.prod([p.max() for p in tracker.posteriors()])
    assert tracker.score() == pytest.approx(score)


def test_a_state_outside_the_element_is_dropped_from_the_estimate(digits):
    """-1 is a state of the node but no digit: a slot whose most probable state it is adds nothing."""
    assert digits.model.beliefs[0].to_element == (-1, *range(10))
    env = DialogueEnv(digits, "joint", live=True)
    env.reset(0)
    # a recognition with no information (confidence 1/11) leaves the prior, whose first maximum is -1
    env.step(sys_act(digits, "Ask()"), heard=heard(digits, (SPEECH, "Say(4)", 1 / 11), (SPEECH, "Say(7)", 0.9)))
    assert env.trackers["code"].estimate() == (7,)


def test_the_counting_game_learns(g):
    """Trained against a policy that answers as soon as it has heard a number (a child's first count
    trusted) and against chance: 3,000 dialogues, greedy evaluation on 1,000 others."""
    result = train(g, Settings.from_game(g, dialogues=3000), seed=0)
    trained = float(np.mean(evaluate(g, result.agent, 1000, 1)))
    chance = float(np.mean(evaluate(g, None, 1000, 1)))
    eager = float(np.mean(answer_at_once(g, 1000, 1)))
    assert trained > eager + 1.0, (trained, eager)
    assert trained > chance + 2.0, (trained, chance)


def answer_at_once(g, dialogues: int, seed: int) -> list[float]:
    from rdsl.runtime.train import streams

    env = DialogueEnv(g, "joint", trace=False)
    env_rng, _ = streams(seed)
    answer = sys_act(g, "Answer()")
    out = []
    for _ in range(dialogues):
        env.reset(env_rng)
        done, total = False, 0.0
        while not done:
            acts = [int(a) for a in env.allowed()]
            _, r, done = env.step(answer if answer in acts else acts[0])
            total += r
        out.append(total)
    return out


def test_the_formatter_keeps_numeric_rows_and_near():
    text = (GAMES / "counting.rdl").read_text(encoding="utf-8")
    assert format_text(text, "counting.rdl") == text
    assert format_text(text.replace("0: 0.8 0.2", "0 :0.8  0.2"), "x.rdl") == text
    assert format_text(DIGITS, "digits.rdl").count("confusion(0.8)") == 1
