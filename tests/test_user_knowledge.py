"""What only the simulated user knows: variables declared in the user model, and its notes of system acts."""

from __future__ import annotations

import pytest

from rdsl.compiler.compile import compile_file
from rdsl.diagnostics import RdslError
from rdsl.runtime.env import DialogueEnv

from runtime_helpers import ARM, GAMES, game, sys_act


def test_a_users_variable_is_marked_as_the_users():
    g = game("notes")
    owners = {v.name: v.owner for v in g.model.variables}
    assert owners == {"asked": "user"}
    arm = game("arm")
    assert {v.name: v.owner for v in arm.model.variables}["seq"] == "user"
    assert {v.name: v.owner for v in arm.model.variables}["engagement"] == "user"  # a parameter of the user model
    assert {v.name for v in arm.model.variables if v.owner == "game"} == {"max_length", "memory", "points",
                                                                         "user_gave_turn"}


@pytest.mark.parametrize("coherence", ["0", "0.5", "1"])
def test_notes_run_whatever_coherence_draws_and_the_reward_may_read_them(coherence):
    """`on system Ask()` in the user model counts every Ask, answered or not; Stop pays the count."""
    text = (GAMES / "notes.rdl").read_text().replace("coherence 0.5", f"coherence {coherence}")
    g = compile_file(GAMES / "notes.rdl", text=text)[0]
    ask, stop = sys_act(g, "Ask()"), sys_act(g, "Stop()")
    for seed in range(5):
        env = DialogueEnv(g, noise=False)
        env.reset(seed)
        for _ in range(4):
            env.step(ask)
        assert env.variables()["asked"] == 4
        _, reward, done = env.step(stop)
        assert done and reward == 4 - 1  # the count, less the turn's cost


def test_the_user_answers_after_noting():
    """The note runs before the response: with `when asked > 2`, the third Ask is the first answered Yes."""
    text = (GAMES / "notes.rdl").read_text().replace("coherence 0.5", "coherence 1")
    g = compile_file(GAMES / "notes.rdl", text=text)[0]
    env = DialogueEnv(g, noise=False)
    env.reset(0)
    heard = []
    for _ in range(3):
        env.step(sys_act(g, "Ask()"))
        heard.append([g.user_acts[u] for u in env.history[-1].said])
    assert heard == [["No()"], ["No()"], ["Yes()"]]


def test_the_arm_games_robot_never_reads_the_childs_sequence():
    text = ARM.read_text().replace("memory := heard\n", "memory := heard\n    seq := heard\n", 1)
    with pytest.raises(RdslError) as e:
        compile_file(ARM, text=text)
    (d,) = [d for d in e.value.diagnostics if d.is_error]
    assert d.code == "user-only" and "changes 'seq'" in d.message and d.span.line > 0


def test_a_live_player_scores_what_the_robot_can_know():
    """Playing the child by hand (no simulated user), accepting a correct round scores 25 points:
    the robot's points no longer depend on the simulated child's `seq`."""
    g = game("arm")
    env = DialogueEnv(g, noise=False)
    env.reset(0)
    u = {a: i for i, a in enumerate(g.user_acts)}
    script = [("Provide(GameInstructions)", []), ("Apology(ContinuePlaying)", ["Confirm(ContinuePlaying)"]),
              ("Acknowledgement(Play)", []), ("Request(Movement)", ["Move(LeftArmUp)", "Provide(YourTurn)"]),
              ("Move(NodYes)", [])]
    for act, said in script:
        env.step(sys_act(g, act), [u[s] for s in said])
    assert env.variables()["points"] == 25
    assert env.variables()["memory"] == ("LeftArmUp",)
