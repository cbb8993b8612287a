"""Whether a goal can ever hold (rdsl.semantics.reach, issue 13's design section 2.4): which values each
predicate field may take, over every statement that may assign it, guards ignored; and every game of the
repository has a goal it may reach."""

from __future__ import annotations

from pathlib import Path

import pytest

from rdsl.semantics.check import check_program
from rdsl.semantics.reach import goal_problem, reachable_values
from rdsl.syntax.parser import load_program

ROOT = Path(__file__).resolve().parent.parent
GAMES = sorted((ROOT / "games").glob("*.rdl")) + sorted((ROOT / "tests" / "games").glob("*.rdl"))

# A robot asks, the user answers; the goal, GameOver(yes), is what each test sets (or does not) in BODY.
GAME = """
game reach
predicate Phase = {start, asked, answered}
predicate GameOver = {no, yes}
predicate Count = 0 .. 3
domain Letter = {a, b, c}
predicate Pair(x: Letter, y: Letter)
l01 := Phase(start) ∧ GameOver(no)
l02 := Phase(asked) ∧ GameOver(no)
l03 := Phase(answered) ∧ GameOver(no)
GOAL
goal done
system Ask()
system Check()
user Answer(l: Letter)
allow l01: Ask()
allow l02, l03: Ask(), Check()
on system Ask() { Phase := asked }
BODY
user model {
    respond Ask() { say Answer(a) }
    USER
}
"""


def model(body: str, goal: str = "done := GameOver(yes)", user: str = ""):
    text = GAME.replace("GOAL", goal).replace("BODY", body).replace("USER", user)
    return check_program(load_program(ROOT / "tests" / "games" / "reach.rdl", text=text))[0]


def label_values(m, label: str):
    """The values field `label` may take, by name (None: any)."""
    i = [f.label for f in m.fields].index(label)
    values = reachable_values(m)[i]
    return None if values is None else {m.fields[i].domain.value(k) for k in sorted(values)}


def test_a_goal_a_rule_sets_is_reachable():
    m = model("on system Check() { GameOver := yes }")
    assert goal_problem(m) is None
    assert label_values(m, "GameOver") == {"no", "yes"}
    assert label_values(m, "Phase") == {"start", "asked"}  # nothing sets answered: the first value and Ask's


def test_a_goal_no_rule_sets_names_the_field_and_its_value():
    m = model("on system Check() { Phase := answered }")
    assert label_values(m, "GameOver") == {"no"}  # only its first value, where every dialogue starts
    assert goal_problem(m) == "no rule sets GameOver to yes"


def test_a_game_without_a_goal():
    text = GAME.replace("GOAL", "").replace("goal done\n", "").replace("BODY", "").replace("USER", "")
    m = check_program(load_program(ROOT / "tests" / "games" / "reach.rdl", text=text))[0]
    assert m.goal is None
    assert goal_problem(m) == "it has no goal"


def test_guards_are_ignored_and_a_branch_of_a_conditional_counts():
    # set only in the then-branch of an expression, under a rule's `when` and an `if` statement that never hold
    m = model("on system Check() when Count == 3 { if Count > 5 { GameOver := if Count == 2 then yes else no } }")
    assert goal_problem(m) is None
    # both branches give `no`: yes is never assigned
    m = model("on system Check() { GameOver := if Count == 2 then no else no }")
    assert goal_problem(m) == "no rule sets GameOver to yes"
    # nested conditionals: the union of every branch
    m = model("on system Check() { Phase := if Count == 1 then asked else if Count == 2 then answered else start }")
    assert label_values(m, "Phase") == {"start", "asked", "answered"}


@pytest.mark.parametrize(("assign", "goal", "problem"), [
    ("Pair := (b, c)", "Pair(b, c)", None),
    ("Pair := (b, c)", "Pair(c, b)", "no rule sets Pair.x to c"),  # each field from its own component, in order
    ("Pair := (b, c)", "Pair(b, b)", "no rule sets Pair.y to b"),
    ("Pair := (if Count == 1 then c else b, a)", "Pair(c, a)", None),
    ("Pair := (b)", "Pair(b, c)", "no rule sets Pair.y to c"),  # a shorter tuple leaves the other fields alone
    ("Pair.y := c", "Pair(a, c)", None),  # x keeps its first value, a
])
def test_a_tuple_assignment_is_taken_per_component(assign, goal, problem):
    m = model(f"on system Check() {{ {assign} }}", goal=f"done := {goal}")
    assert goal_problem(m) == problem


def test_the_user_model_sets_predicates():
    responds = "respond Check() { GameOver := yes say Answer(b) }"
    assert goal_problem(model("", user=responds)) is None
    assert goal_problem(model("", user="otherwise { GameOver := yes }")) is None
    assert goal_problem(model("", user="on start { GameOver := yes }")) is None
    assert goal_problem(model("", user="on system Check() { GameOver := yes }")) is None  # a notice
    assert goal_problem(model("on start { GameOver := yes }")) is None  # the game's own start rule
    assert goal_problem(model("on user Answer(l: Letter) { Pair.x := l }", goal="done := Pair(b, a)")) is None  # ⊤
    # a user model that sets only something else
    assert goal_problem(model("", user="otherwise { Phase := answered }")) == "no rule sets GameOver to yes"


def test_an_expression_that_is_not_a_constant_may_give_any_value():
    m = model("on system Check() { Count := min(Count + 1, 3) }", goal="done := Count(3)")
    assert label_values(m, "Count") is None
    assert goal_problem(m) is None
    # a constant gives exactly its index: Count 2 is reachable, 3 is not
    m = model("on system Check() { Count := 2 }", goal="done := Count(3)")
    assert label_values(m, "Count") == {0, 2}
    assert goal_problem(m) == "no rule sets Count to 3"


def test_a_goal_of_several_terms_holds_if_one_may():
    body = "on system Check() { Count := 2 }"
    assert goal_problem(model(body, goal="done := Count(3) ∨ Count(2)")) is None
    assert goal_problem(model(body, goal="done := GameOver(yes) ∨ Count(3)")) == "no rule sets GameOver to yes"
    # a literal that allows several values misses only when the field can take none of them
    two = "done := Phase(answered) ∧ Pair(b, _) ∨ Phase(answered) ∧ Pair(c, _)"
    assert goal_problem(model(body, goal=two)) == "no rule sets Phase to answered"


@pytest.mark.parametrize("path", GAMES, ids=lambda p: p.name)
def test_every_game_may_reach_its_goal(path):
    if any(line.startswith("subgame ") for line in path.read_text().splitlines()):  # a root: with its sub-games
        from rdsl.compiler.compile import compile_file

        m = compile_file(path)[0].model
    else:
        m = check_program(load_program(path))[0]
    assert m.goal is not None
    assert goal_problem(m) is None
