"""A fuzz of the type checker and of run-time arithmetic (issue 15, items 3 and 4): random expressions
over every kind of value, put into a rule of a small game. Each must be refused with diagnostics that
name a place, or compile and run; running it must give results or a GameRuntimeError at a statement,
never a raw Python exception. Derandomised (hypothesis, a fixed number of examples)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rdsl.compiler.compile import compile_file
from rdsl.diagnostics import RdslError
from rdsl.runtime.agent import Settings
from rdsl.runtime.evaluate import GameRuntimeError
from rdsl.runtime.train import train

GAME = """game typed "expressions of every kind"
domain Colour = {red, green, blue}
domain Colours = Colour[..3]
domain Count = 0 .. 9
domain Slot = {none, red, green, blue}
predicate Phase = {asking, done}
predicate Seen = Colour
asking := Phase(asking) ∧ Seen(_)
done := Phase(done)
goal done
system Ask()
system Stop()
user Say(c: Colour)
allow asking: Ask(), Stop()
const big = 9007199254740991
const many = [red, green, blue, red]
var n: Count = 3
var x: 0.0 .. 1.0 step 0.1 = 0.5
var fav: Colour = green
var seq: Colours = [red, blue]
on system Stop() { Phase := done }
on system Ask() { STATEMENT }
user model {
    respond Ask() { choose { 0.5: say Say(red)  0.5: say Say(blue) } }
}
channel voice {
    error 0.2
    confidence Beta(5, 2) right, Beta(2, 5) wrong
    carries Say(_)
}
belief heard: Colours {
    slots 1
    node True: Slot = [0.1, 0.3, 0.3, 0.3]
    node Voice: Slot given True = confusion(0.8)
    observe Voice from voice Say(c)
    estimate True
}
reward { turn -1 }
learning {
    dialogues 3
    max_turns 6
}
"""
LEAVES = ["n", "x", "fav", "seq", "many", "big", "heard", "belief(heard)", "confidence()", "0", "1", "-1", "0.5",
          "7", "1000000", "red", "[]", "[red]", "[1, 2]", "draw(Count)", "draw(Colour)", "Phase", "Seen", "len(seq)"]
UNARY = ["-{}", "abs({})", "len({})", "not {}", "({})", "{}[0]", "{}[1:]", "{}[:n]", "min({})", "max({})"]
BINARY = ["{} + {}", "{} - {}", "{} * {}", "{} / {}", "{} % {}", "{} < {}", "{} == {}", "{} in {}", "{} and {}",
          "min({}, {})", "max({}, {})", "if {} then {} else 0"]
STATEMENTS = ["n := {}", "x := {}", "fav := {}", "seq := {}", "for c in {} {{ n := n }}",
              "choose {{ {}: {{ n := 1 }} 0.0: {{ n := 2 }} }}", "if {} {{ n := 1 }}", "Seen := {}",
              "let v = {}  n := n", "maybe {} {{ n := 1 }}"]

expressions = st.recursive(
    st.sampled_from(LEAVES),
    lambda inner: st.one_of(st.tuples(st.sampled_from(UNARY), inner).map(lambda t: t[0].format(t[1])),
                            st.tuples(st.sampled_from(BINARY), inner, inner).map(lambda t: t[0].format(t[1], t[2]))),
    max_leaves=4)

COUNT = {"refused": 0, "ran": 0, "runtime errors": 0}


@settings(max_examples=800, derandomize=True, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.sampled_from(STATEMENTS), expressions)
def test_every_expression_is_refused_with_a_place_or_runs_cleanly(tmp_path_factory, statement, expression):
    path = tmp_path_factory.getbasetemp() / "typed.rdl"
    text = GAME.replace("STATEMENT", statement.format(expression))
    path.write_text(text)
    try:
        game, _, _ = compile_file(path)
    except RdslError as e:
        assert e.diagnostics and all(d.span.line > 0 for d in e.diagnostics if d.is_error), text
        COUNT["refused"] += 1
        return
    try:
        train(game, Settings.from_game(game), seed=0, backend="interp")
        COUNT["ran"] += 1
    except GameRuntimeError as e:
        assert e.span is not None and e.span.line > 0, (text, str(e))
        COUNT["runtime errors"] += 1


def test_the_fuzz_reached_every_outcome():
    if not any(COUNT.values()):
        pytest.skip("the fuzz above did not run in this session")
    print(COUNT)
    assert all(COUNT.values()), COUNT  # some refused, some ran, some stopped at run time
