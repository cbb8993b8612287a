"""DialogueEnv's turn in two halves for hierarchies (docs/design/hierarchy.md §2.6, §3.2): `begin(act)` then
`finish(act)` is `step(act)` exactly; an invoking act is refused by `step`; an ended invocation's outcomes are
written before the act's rules and its `observe … after` evidence enters after the false alarms, confidence 1."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from rdsl.compiler.compile import compile_file
from rdsl.runtime.draws import Draws
from rdsl.runtime.env import DialogueEnv, parse_channels

from runtime_helpers import ARM, GAMES, likelihood, star_posterior, sys_act

CHILD = """game child
predicate Step = {start, done}
c_start := Step(start)
c_done := Step(done)
goal c_done
system Go()
allow c_start: Go()
on system Go() { Step := done }
reward { turn -1 }
learning { max_turns 3 }
"""

ROOT = """game root
subgame c = "child.rdl"
domain Mood = {low, high}
domain Moods = Mood[..1]
domain Went = {none, well, poorly}
predicate Phase = {open, closed}
r_open := Phase(open)
r_closed := Phase(closed)
goal r_closed
var went: Went = none
system Play() "Let's play" invokes c
system Close()
allow r_open: Play(), Close()
on system Play() { went := if c.ended == goal then well else poorly }
on system Close() { Phase := closed }
belief engaged: Moods {
    slots 1
    node Engaged: {none, low, high} = [0.02, 0.49, 0.49]
    node Result: Went given Engaged = { none: 0.98 0.01 0.01  low: 0.02 0.3 0.68  high: 0.02 0.7 0.28 }
    observe Result after c: if c.ended == goal then well else poorly
    estimate Engaged
}
reward { turn -1  on system Play() 2 }
learning { max_turns 4 }
"""


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    folder: Path = tmp_path_factory.mktemp("hierarchy")
    (folder / "child.rdl").write_text(CHILD)
    (folder / "root.rdl").write_text(ROOT)
    return compile_file(folder / "root.rdl")[0]


def _histories(game, split: bool, dialogues: int, seed: int) -> tuple[list, list, dict]:
    """Dialogues with random allowed acts, turn by turn through step() or through begin() and finish()."""
    env = DialogueEnv(game, trace=True)
    env_rng, pick = Draws(np.random.default_rng(seed)), np.random.default_rng(seed + 1)
    records, results = [], []
    for _ in range(dialogues):
        env.reset(env_rng)
        done = False
        while not done:
            act = int(pick.choice(env.allowed()))
            if split:
                env.begin(act)
                state, reward, done = env.finish(act)
            else:
                state, reward, done = env.step(act)
            results.append((state, reward, done, env.form, env.turns, env.truncated))
        records.extend(dataclasses.asdict(r) for r in env.history)
        results.append({name: t.posteriors() for name, t in env.trackers.items()}.__repr__())
    return records, results, env_rng.state()


@pytest.mark.parametrize("name", ["det", "slots", "noisy_room", "long_evidence", "counting", "arm"])
def test_begin_then_finish_is_step(name):
    game = compile_file(ARM if name == "arm" else GAMES / f"{name}.rdl")[0]
    n = 3 if name == "long_evidence" else 40
    assert _histories(game, True, n, 7) == _histories(game, False, n, 7)


def test_finish_needs_begin_of_the_same_act():
    game = compile_file(GAMES / "det.rdl")[0]
    env = DialogueEnv(game)
    env.reset(0)
    with pytest.raises(RuntimeError, match="without begin"):
        env.finish(0)


def test_step_refuses_an_invoking_act(root):
    env = DialogueEnv(root)
    env.reset(0)
    with pytest.raises(ValueError, match=r"^Play\(\) invokes the sub-game 'c': run the game through "
                                         r"rdsl\.runtime\.hierarchy$"):
        env.step(sys_act(root, "Play()"))
    assert env.turns == 0
    assert env.invocation(sys_act(root, "Play()")) == (0, 3)  # the child, and its limit (its max_turns)
    assert env.invocation(sys_act(root, "Close()")) is None


def test_outcomes_come_before_the_rules_and_the_after_evidence_after_the_alarms(root):
    env = DialogueEnv(root, trace=True)
    env.reset(0)
    play = sys_act(root, "Play()")
    env.begin(play)
    state, reward, done = env.finish(play, {"c.turns": 1, "c.ended": "goal"})
    assert (reward, done) == (-1 + 2, False)
    assert env.variables()["went"] == "well"  # the rule read c.ended, written before it ran
    assert env.variables()["c.turns"] == 1 and env.variables()["c.ended"] == "goal"
    assert env.history[-1].afters == [(0, 0, "well")]
    spec = root.program.beliefs[0]
    expected = star_posterior(spec, [("Result", likelihood(3, 1, 1.0))])  # 'well' with confidence 1, slot 0
    np.testing.assert_allclose(env.trackers["engaged"].posteriors()[0], expected, rtol=0, atol=1e-12)
    # a limit: the same rule and evidence read 'poorly'
    env.reset(1)
    env.begin(play)
    env.finish(play, {"c.turns": 3, "c.ended": "limit"})
    assert env.variables()["went"] == "poorly"
    expected = star_posterior(spec, [("Result", likelihood(3, 2, 1.0))])
    np.testing.assert_allclose(env.trackers["engaged"].posteriors()[0], expected, rtol=0, atol=1e-12)


def test_a_sub_game_is_a_source_the_channels_may_leave_out(root):
    assert parse_channels(root, "joint") == frozenset({0}) and parse_channels(root, "c") == frozenset({0})
    with pytest.raises(ValueError, match="channels are none and its sub-games c"):
        parse_channels(root, "gaze")
    env = DialogueEnv(root, channels=frozenset(), trace=True)
    env.reset(0)
    play = sys_act(root, "Play()")
    env.begin(play)
    env.finish(play, {"c.turns": 1, "c.ended": "goal"})
    assert env.history[-1].afters == [] and env.trackers["engaged"].posteriors()[0] is None


def test_an_outcome_outside_its_domain_is_a_run_time_error(root):
    from rdsl.runtime.evaluate import GameRuntimeError

    env = DialogueEnv(root)
    env.reset(0)
    play = sys_act(root, "Play()")
    env.begin(play)
    with pytest.raises(GameRuntimeError, match="c.ended: 'won' is not a value of") as e:
        env.finish(play, {"c.turns": 1, "c.ended": "won"})
    assert e.value.turn == 1
    with pytest.raises(ValueError, match="'c.bogus' is not a variable of the game 'root'"):
        env.begin(play)
        env.finish(play, {"c.bogus": 1})
