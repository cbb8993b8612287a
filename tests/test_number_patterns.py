"""A number in an act pattern (`Say(5)`, `Pick(3)`): the acts whose argument there is that value of a range.

A counting game (issue 14) confuses one number with another, answers one number, allows one number,
with no twin enumeration of the numbers."""

from __future__ import annotations

import pytest

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import Settings
from rdsl.runtime.native import kernel_for
from rdsl.runtime.train import train, write_outputs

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
on user Say(0) { Heard := zero }
on user Say(n) when n > 0 { Heard := other }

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
    first, second = tally.program.rules.on_user
    assert [_label(tally, "user", a) for a in first.acts] == ["Say(0)"]
    assert [_label(tally, "user", a) for a in second.acts] == [f"Say({n})" for n in range(10)]


def test_allow_and_reward_take_the_numbers_named_and_a_const_names_its_number(tally):
    allowed = {tally.model.forms[f].name: sorted(_label(tally, "system", a) for a in acts)
               for f, acts in enumerate(tally.model.allowed) if acts}
    assert allowed["c03"] == ["Pick(3)", "Pick(4)"]  # 4.0 is 4
    assert allowed["c04"] == ["Pick(3)", "Pick(5)"]  # Five is 5
    ((side, acts, _),) = tally.model.reward.acts
    assert side == "system" and [_label(tally, "system", a) for a in acts] == ["Pick(3)"]


def test_both_backends_write_the_same_bytes(tally, tmp_path):
    kernel, why = kernel_for(tally)
    assert kernel is not None, why
    settings = Settings.from_game(tally, dialogues=150)
    for backend in ("interp", "compiled"):
        write_outputs(tmp_path / backend, tally, train(tally, settings, seed=1, backend=backend), window=50)
    for name in ("policy.npz", "curve.csv", "summary.json"):
        assert (tmp_path / "interp" / name).read_bytes() == (tmp_path / "compiled" / name).read_bytes(), name
