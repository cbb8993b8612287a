"""A number in an act pattern (`Say(5)`, `Pick(3)`): the acts whose argument there is that value of a range.

A counting game (issue 14) confuses one number with another, answers one number, allows one number,
with no twin enumeration of the numbers."""

from __future__ import annotations

from pathlib import Path

import pytest

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import Settings
from rdsl.runtime.env import DialogueEnv, Recognition
from rdsl.runtime.native import kernel_for
from rdsl.runtime.train import train, write_outputs

ROOT = Path(__file__).resolve().parent.parent

TALLY = """\
game tally "Say a number; the robot picks one"

domain Count = 0 .. 9
domain Choice = 3 .. 5
predicate Stage = {start, asked, done}
predicate Heard = {nothing, zero, other}

c01 := Stage(start)
c02 := Stage(asked) ∧ Heard(nothing)
c03 := Stage(asked) ∧ Heard(zero)
c04 := Stage(asked) ∧ Heard(other)
c05 := Stage(done)
goal c05

const Five = 5

system Ask()           "Say a number."
system Pick(n: Choice) "I pick {{ n }}."
user Say(n: Count)     "{{ n }}!"
user Silence()         "[silent]"

allow c01, c02: Ask()
allow c03: Pick(3), Pick(4.0)
allow c04: Pick(3), Pick(Five)

on system Ask() { Stage := asked }
on system Pick(_) { Stage := done }
on user Say(n) when n > 0 { Heard := other }
on user Say(0) { Heard := zero }  // after the other: were it every Say, every number would end as zero

user model {
    silence Silence()
    respond Ask() { say Say(draw(Count)) }
    otherwise { say Silence() }
}

channel speech {
    error 0.1
    confuse Say(5) as Say(9) 0.3, Say(-0) 0.1
    false alarm 0.05 Say(0)
    carries Say(_)
}

reward {
    turn -1
    on system Pick(3) 2
    goal 10
}

learning { max_turns 6 }
"""


@pytest.fixture(scope="module")
def tally(tmp_path_factory):
    path = tmp_path_factory.mktemp("tally") / "tally.rdl"
    path.write_text(TALLY, encoding="utf-8")
    game, diags, _ = compile_file(path)
    assert not [d for d in diags if d.is_error]
    return game


def _label(game, side: str, i: int) -> str:
    return (game.program.system_acts if side == "system" else game.program.user_acts)[i].label


def test_the_confusion_row_is_only_that_of_the_number_named(tally):
    (speech,) = tally.program.channels
    rows = {_label(tally, "user", a): [(_label(tally, "user", t), p) for t, p in row]
            for a, row in enumerate(speech.rows) if row}
    assert list(rows) == ["Say(5)"]
    assert dict(rows["Say(5)"])["Say(9)"] == pytest.approx(0.3)
    assert dict(rows["Say(5)"])["Say(0)"] == pytest.approx(0.1)  # -0 is 0
    assert [_label(tally, "user", a) for a in speech.false_alarms] == ["Say(0)"]


def test_the_rule_answers_only_the_number_named(tally):
    second, first = tally.program.rules.on_user
    assert [_label(tally, "user", a) for a in first.acts] == ["Say(0)"]
    assert [_label(tally, "user", a) for a in second.acts] == [f"Say({n})" for n in range(10)]


@pytest.mark.parametrize(("said", "stage"), [("Say(0)", "zero"), ("Say(3)", "other"), ("Say(9)", "other")])
def test_the_rule_of_say_0_runs_for_a_zero_only(tally, said, stage):
    env = DialogueEnv(tally, "joint", live=True)
    env.reset(0)
    users = [a.label for a in tally.program.user_acts]
    env.step([a.label for a in tally.program.system_acts].index("Ask()"),
             heard=[Recognition(0, -1, users.index(said), 0.9, 0)])
    assert env.describe_fields() == f"Stage(asked) ∧ Heard({stage})"


def test_allow_and_reward_take_the_numbers_named_and_a_const_names_its_number(tally):
    allowed = {tally.model.forms[f].name: sorted(_label(tally, "system", a) for a in acts)
               for f, acts in enumerate(tally.model.allowed) if acts}
    assert allowed["c03"] == ["Pick(3)", "Pick(4)"]  # 4.0 is 4
    assert allowed["c04"] == ["Pick(3)", "Pick(5)"]  # Five is 5
    ((side, acts, _),) = tally.model.reward.acts
    assert side == "system" and [_label(tally, "system", a) for a in acts] == ["Pick(3)"]


def test_the_counting_game_confuses_five_only_and_both_backends_agree(tmp_path):
    """tests/games/counting.rdl's `confuse Say(5) as Say(4) 0.2`, run on both backends (test_backends
    compiles the same kernel, so this costs its dialogues only)."""
    game = compile_file(ROOT / "tests" / "games" / "counting.rdl")[0]
    speech = next(c for c in game.program.channels if c.name == "speech")
    rows = {_label(game, "user", a): row for a, row in enumerate(speech.rows) if row}
    assert list(rows) == ["Say(5)"]
    assert [(_label(game, "user", t), p) for t, p in rows["Say(5)"]] == [("Say(4)", pytest.approx(0.2))]
    kernel, why = kernel_for(game)
    assert kernel is not None, why
    settings = Settings.from_game(game, dialogues=150)
    for backend in ("interp", "compiled"):
        write_outputs(tmp_path / backend, game, train(game, settings, seed=1, backend=backend), window=50)
    for name in ("policy.npz", "curve.csv", "summary.json"):
        assert (tmp_path / "interp" / name).read_bytes() == (tmp_path / "compiled" / name).read_bytes(), name


def test_an_observation_may_fix_one_argument_by_its_number(tmp_path):
    """`observe Fingers from gesture Hand(1, n)`: only the acts of hand 1 are evidence; n is the value observed."""
    text = (ROOT / "tests" / "games" / "counting.rdl").read_text(encoding="utf-8")
    for old, new in (('user Yes()', 'user Hand(h: Count, n: Count) "{{ n }} on hand {{ h }}"\nuser Yes()'),
                     ("carries Show(_)", "carries Show(_), Hand(_, _)"),
                     ("observe Fingers from gesture Show(n)", "observe Fingers from gesture Hand(1, n)")):
        assert old in text
        text = text.replace(old, new, 1)
    path = tmp_path / "hands.rdl"
    path.write_text(text, encoding="utf-8")
    game, diags, _ = compile_file(path)
    assert not [d for d in diags if d.is_error]
    (fingers,) = [o for o in game.model.beliefs[0].observes if o.node == "Fingers"]
    assert [game.model.user_acts[a].label for a in fingers.acts] == [f"Hand(1, {n})" for n in range(6)]
