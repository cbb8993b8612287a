"""`x in s` and `x not in s`: parsing, formatting, checking and running."""

from __future__ import annotations

import pytest

from rdsl.runtime.env import DialogueEnv
from rdsl.semantics import ir as I
from rdsl.syntax import ast as A
from rdsl.syntax.format import format_module
from rdsl.syntax.parser import parse_text

from runtime_helpers import field, game_from_text, sys_act

GAME = """\
game member
domain Colour = {red, green, blue}
domain Colours = Colour[..3]
predicate Phase = {start, done}
predicate Pick = Colour
predicate Warm = {unknown, no, yes}
predicate Cool = {unknown, no, yes}
predicate Seen = {unknown, no, yes}
l01 := Phase(start)
l02 := Phase(done)
goal l02
var said: Colours = []
system Choose(c: Colour)
user Ok()
allow l01: Choose(_: Colour)
on system Choose(c: Colour) {
    Pick := c
    Warm := if Pick in [red] then yes else no              // a field in a list of its values
    Cool := if Pick not in [red, blue] then yes else no
    Seen := if c not in said then no else yes              // a pattern variable in a sequence variable
    said := said + [c]
    if len(said) >= 3 { Phase := done }
}
user model {
    coherence 1
    otherwise { say Ok() }
}
"""


def test_membership_parses_to_binary_nodes_and_formats_back():
    mod = parse_text(GAME, "member.rdl")
    rule = next(i for i in mod.items if isinstance(i, A.RuleDecl))
    warm, cool, seen = (s.value.cond for s in rule.body[1:4])
    assert (warm.op, warm.left, [x.id for x in warm.right.items]) == ("in", A.Name("Pick", warm.left.span), ["red"])
    assert cool.op == "not in" and seen.op == "not in" and seen.right.id == "said"
    text = format_module(mod)
    assert "if Pick in [red] then" in text and "if c not in said then" in text
    assert parse_text(text, "member.rdl").items == mod.items
    assert format_module(parse_text(text, "member.rdl")) == text


@pytest.mark.parametrize("name", ["android", "order", "notes", "index", "incorrect", "not-yet", "or-else"])
def test_names_that_begin_with_a_word_operator_are_names(name):
    """After an expression, where `and`, `or`, `not` and `in` may follow, `android := b` is
    still an assignment to `android` (the word operators once took the name's first letters)."""
    text = GAME.replace("var said", f"var {name}: {{a, b}} = a\nvar said").replace(
        "    said := said + [c]", f"    said := said + [c]\n    {name} := b")
    g = game_from_text("member", text)
    rule = next(r for r in g.model.rules if r.trigger == "system")
    assert I.AssignVar(name, I.Sym("b")) in rule.body


def test_membership_at_run_time():
    g = game_from_text("member", GAME)
    env = DialogueEnv(g, noise=False)
    env.reset(0)
    expected = {  # colour: (Warm, Cool, Seen) after choosing it, in the order chosen
        "red": ("yes", "no", "no"), "green": ("no", "yes", "no"),
    }
    plays = [("red", expected["red"]), ("green", expected["green"]), ("red", ("yes", "no", "yes"))]
    for colour, (warm, cool, seen) in plays:
        env.step(sys_act(g, f"Choose({colour})"))
        read = {name: g.model.fields[field(g, name)].domain.values[env.ctx.fields[field(g, name)]]
                for name in ("Warm", "Cool", "Seen", "Pick")}
        assert read == {"Warm": warm, "Cool": cool, "Seen": seen, "Pick": colour}
    assert env.done


def test_membership_of_every_value_matches_its_meaning():
    """The indexed fast path (a field in a list of values) against every value of the field."""
    g = game_from_text("member", GAME)
    for colour in ("red", "green", "blue"):
        env = DialogueEnv(g, noise=False)
        env.reset(0)
        env.step(sys_act(g, f"Choose({colour})"))
        cool = g.model.fields[field(g, "Cool")].domain.values[env.ctx.fields[field(g, "Cool")]]
        assert cool == ("yes" if colour not in ("red", "blue") else "no")
