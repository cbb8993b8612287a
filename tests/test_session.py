"""`rdsl.Session`: a live dialogue driven by real recognitions, a policy or a wizard."""

from __future__ import annotations

import math
import random
import re

import numpy as np
import pytest

import rdsl
from rdsl import Recognition, Session, SessionError
from rdsl.runtime.agent import Settings
from rdsl.runtime.env import DialogueEnv
from rdsl.runtime.train import train

from runtime_helpers import ARM, GAMES, game, sys_act, user_act
from serve_helpers import Child, wizard


def test_a_wizard_plays_the_arm_game_to_its_goal_with_a_child_it_hears():
    session, child, rng = Session(ARM), Child(random.Random(0)), random.Random(1)
    step = session.start()
    assert step.turn == 0 and step.act is not None and step.form == "l01" and step.q is None
    while not step.done:
        act = wizard(session.allowed(), rng)
        step = session.turn(child.answer(act), act=act)
    assert step.goal and not step.truncated and step.act is None
    assert step.turn == 23 and len(child.seq) == 7
    assert step.fields["GameOver"] == "yes" and step.fields["Gestures.sequence"] == child.seq
    assert session.env.variables()["points"] == 100  # four rounds the robot knows it got right
    assert step.reward is None  # the arm game's reward reads the child's `seq`: unknown live


def test_recognitions_enter_the_beliefs_as_the_simulated_channels_do():
    """Live recognitions with confidence 1 give the same posteriors as the simulator hearing the same acts."""
    g = game("arm")
    script = [("Provide(GameInstructions)", []), ("Apology(ContinuePlaying)", ["Confirm(ContinuePlaying)"]),
              ("Acknowledgement(Play)", []),
              ("Request(Movement)", ["Move(LeftArmUp)", "Move(RightArmDown)", "Provide(YourTurn)"])]
    sim = DialogueEnv(g, noise=False)
    sim.reset(0)
    for act, said in script:
        sim.step(sys_act(g, act), [user_act(g, s) for s in said])
    session = Session(g)
    session.start()
    for act, said in script:
        heard = []
        for k, s in enumerate(said):
            heard += [Recognition(ch, s, 1.0, position=k) for ch in ("speech", "gesture")
                      if user_act(g, s) in g.model.channels[session.channel_index[ch]].carries]
        step = session.turn(heard, act=act)
    posts = [p for p in sim.trackers["heard"].posteriors() if p is not None]
    live = [s for s in step.beliefs["heard"]["slots"] if s is not None]
    assert len(live) == len(posts) == 2
    for slot, post in zip(live, posts):
        assert list(slot["posterior"].values()) == pytest.approx(post.tolist(), abs=1e-12)
    assert step.beliefs["heard"]["estimate"] == ["LeftArmUp", "RightArmDown"]
    assert step.form == g.form_names[sim.form] and step.state == sim.state


def test_uncertain_recognitions_move_the_belief_by_their_confidence():
    session = Session(ARM)
    session.start()
    for act in ("Provide(GameInstructions)", "Apology(ContinuePlaying)"):
        session.turn([{"channel": "speech", "act": "Confirm(ContinuePlaying)", "confidence": 0.9}]
                     if act.startswith("Apology") else [], act=act)
    session.turn([], act="Acknowledgement(Play)")
    step = session.turn([Recognition("speech", "Move", 0.6, args=("LeftArmUp",)),
                         Recognition("gesture", "Move(RightArmUp)", 0.9)], act="Request(Movement)")
    (slot, *rest) = [s for s in step.beliefs["heard"]["slots"] if s is not None]
    assert not rest and slot["estimate"] == "RightArmUp"  # gesture was surer
    assert sum(slot["posterior"].values()) == pytest.approx(1.0)
    assert step.perceived == ("Move(RightArmUp)",)  # the surer recognition at position 0


@pytest.fixture(scope="module")
def trained():
    g = game("arm")
    return g, train(g, Settings.from_game(g, dialogues=300), seed=0).agent


def test_a_policy_proposes_its_greedy_act_and_shows_its_values(trained):
    g, agent = trained
    session = Session(g, policy=agent)
    step = session.start()
    for _ in range(6):
        env = session.env
        assert step.act.index == agent.choose(env.state, env.form, None, explore=False)
        assert set(step.q) == {g.system_acts[a] for a in np.flatnonzero(g.mask[env.form])}
        values = agent.q.get(env.state)
        if values is not None:
            assert list(step.q.values()) == values
        step = session.turn([])


BAD_TURNS = [
    ([{"channel": "radio", "act": "Silence()", "confidence": 0.5}], None, "unknown channel 'radio'"),
    ([{"channel": "speech", "act": "Move(Jump)", "confidence": 0.5}], None, "unknown user act 'Move(Jump)'"),
    ([{"channel": "gesture", "act": "Provide(YourTurn)", "confidence": 0.5}], None,
     "channel gesture does not carry Provide(YourTurn)"),
    ([{"channel": "speech", "act": "Confirm(ContinuePlaying)", "confidence": 1.5}], None,
     "the confidence 1.5 is not a number in [0, 1]"),
    ([{"channel": "speech", "act": "Confirm(ContinuePlaying)", "confidence": math.nan}], None,
     "the confidence nan is not a number"),
    ([{"channel": "speech", "act": "Confirm(ContinuePlaying)", "confidence": "high"}], None,
     "the confidence 'high' is not a number"),
    ([{"channel": "speech", "act": "Confirm(ContinuePlaying)", "confidence": True}], None,
     "the confidence True is not a number"),
    ([{"channel": "speech", "act": "Confirm(ContinuePlaying)", "confidence": 0.5, "position": -1}], None,
     "the position -1"),
    ([{"channel": "speech", "act": "Confirm(ContinuePlaying)", "confidence": 0.5, "loud": 1}], None, "no field 'loud'"),
    ([{"channel": "speech", "act": "Silence()"}], None, "a recognition needs 'confidence'"),
    ("Silence()", None, "a list of recognitions"),
    ([], "Move(NodYes)", "Move(NodYes) is not allowed in form l01; allowed: Provide(GameInstructions)"),
    ([], "Dance()", "unknown system act 'Dance()'"),
    ([], 99, "unknown system act 99"),
]


@pytest.mark.parametrize("heard, act, message", BAD_TURNS, ids=[m for *_, m in BAD_TURNS])
def test_a_bad_turn_is_refused_and_changes_nothing(heard, act, message):
    session = Session(ARM)
    before = session.start()
    with pytest.raises(SessionError, match=re.escape(message)):
        session.turn(heard, act=act)
    after = session.turn([], act=before.act.label)  # the session goes on from where it was
    assert after.turn == 1 and before.turn == 0


def test_turns_before_the_start_and_after_the_end_are_refused():
    session = Session(ARM, max_turns=2)
    with pytest.raises(SessionError, match="has not started"):
        session.turn([])
    session.start()
    session.turn([])
    step = session.turn([])
    assert step.done and step.truncated and step.act is None
    with pytest.raises(SessionError, match="the dialogue is over"):
        session.turn([])
    assert session.start().turn == 0  # a new dialogue


def test_live_there_is_no_simulated_user():
    """The user model's notes and answers do not run; a reward that reads no user variable is known."""
    text = (GAMES / "notes.rdl").read_text().replace("on system Stop() asked", "on system Stop() 5")
    from rdsl.compiler.compile import compile_file

    g = compile_file(GAMES / "notes.rdl", text=text)[0]
    session = Session(g)
    session.start()
    step = session.turn([], act="Ask()")
    assert session.env.variables()["asked"] == 0 and step.perceived == ()
    assert step.reward == -1
    assert session.turn([Recognition("speech", "Yes()", 0.7)], act="Ask()").fields["Heard"] == "yes"
    assert session.turn([], act="Stop()").reward == 5 - 1


def test_sessions_are_independent_and_seeded():
    """Two sessions with one seed propose the same acts, whatever the other does in between."""
    def proposals(session, other=None):
        out = [session.start().act.label]
        while not session.done and len(out) < 8:
            if other is not None and not other.done:
                other.turn([])
            step = session.turn([])
            out.append(step.act.label if step.act else None)
        return out

    alone = proposals(Session(ARM, seed=3))
    other = Session(ARM, seed=4)
    other.start()
    assert proposals(Session(ARM, seed=3), other) == alone
    assert proposals(Session(ARM, seed=5)) != alone or proposals(Session(ARM, seed=6)) != alone


def test_the_package_exports_the_session_lazily():
    assert rdsl.Session is Session and rdsl.SessionError is SessionError
    with pytest.raises(AttributeError):
        rdsl.Nope  # noqa: B018
