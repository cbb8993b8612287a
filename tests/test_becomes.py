"""`becomes COND: VALUE` in the reward: paid at the end of each turn in which COND turns true."""

from __future__ import annotations

from rdsl.runtime.env import DialogueEnv
from rdsl.syntax import ast as A
from rdsl.syntax.parser import parse_text

from runtime_helpers import GAMES, game, sys_act


def test_becomes_items_parse_in_order():
    mod = parse_text((GAMES / "becomes.rdl").read_text(encoding="utf-8"))
    (reward,) = [i for i in mod.items if isinstance(i, A.RewardDecl)]
    assert [b.value.value for b in reward.becomes] == [10, 100, 5]
    assert reward.becomes[0].condition == A.Binary("==", A.Name("P"), A.Name("b"))


def test_paid_on_each_rising_edge_and_not_for_what_held_at_the_start():
    g = game("becomes")
    env = DialogueEnv(g, noise=False)
    env.reset(0)
    rewards = []
    for act in ("Up()", "Down()", "Up()", "Finish()"):
        _, r, done = env.step(sys_act(g, act))
        rewards.append(r)
    # P: a -> b (+10) -> a (+100: P == a held at the start, so only its return pays) -> b (+10) -> c (+5)
    assert rewards == [-1 + 10, -1 + 100, -1 + 10, -1 + 5]
    assert done


def test_a_condition_that_stays_true_pays_once():
    text = (GAMES / "becomes.rdl").read_text(encoding="utf-8").replace(
        "on system Down() { P := a }", "on system Down() { visits := visits + 1 }")
    from runtime_helpers import game_from_text

    g = game_from_text("becomes", text)
    env = DialogueEnv(g, noise=False)
    env.reset(0)
    rewards = [env.step(sys_act(g, act))[1] for act in ("Up()", "Down()", "Down()")]
    assert rewards == [-1 + 10, -1, -1]  # P stays b
    _, r, _ = env.step(sys_act(g, "Finish()"))
    assert r == -1  # P == c, but visits is 2: the second condition is false
