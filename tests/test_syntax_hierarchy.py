"""The syntax of sub-games (docs/design/hierarchy.md §2.1): `subgame`, `param`, `outcome`, `invokes … within`,
`observe … after` and `baseline`, parsed into the AST with their spans; the words stay names elsewhere."""

from __future__ import annotations

import pytest

from rdsl.diagnostics import RdslError
from rdsl.syntax import ast as A
from rdsl.syntax.expand import expand
from rdsl.syntax.parser import parse_text

ROOT_GAME = """\
game companion
subgame arm = "arm_imitation.rdl"
param rounds: 1 .. 3 = 2
param mode: {calm, lively}
outcome won: {no, yes} = if points >= 50 then yes else no
system Play(Arm, l: Length) "Let's play the imitation game!"
    invokes arm(max_length = movements[l], engagement = energy) within 60
system Quiz() invokes quiz
system Short() invokes quiz() within 3
user model {
    param engagement: 0 .. 10 = 10
    var energy: 0 .. 10 = 5
}
belief engaged: Moods {
    observe Eyes from gaze Gaze(d)
    observe Result after arm: if arm.ended != goal then quit else poorly
}
baseline fixed {
    Greet()
    Play(Arm, medium) when Played.arm == no
    Goodbye()
}
"""


@pytest.fixture(scope="module")
def items() -> tuple:
    return parse_text(ROOT_GAME, "companion.rdl").items


def one(items, kind):
    found = [i for i in items if isinstance(i, kind)]
    assert len(found) >= 1, kind
    return found


def at(node) -> tuple[int, int, int, int]:
    s = node.span
    return (s.line, s.column, s.end_line, s.end_column)


def test_subgame(items):
    (decl,) = one(items, A.SubgameDecl)
    assert decl == A.SubgameDecl("arm", "arm_imitation.rdl")
    assert at(decl) == (2, 1, 2, 34)


def test_params_at_top_level(items):
    rounds, mode = one(items, A.ParamDecl)
    assert rounds == A.ParamDecl("rounds", A.RangeDomain(1, 3), A.Num(2))
    assert mode == A.ParamDecl("mode", A.EnumDomain(("calm", "lively")), None)
    assert at(rounds) == (3, 1, 3, 25)
    assert at(mode)[:2] == (4, 1)


def test_outcome(items):
    (won,) = one(items, A.OutcomeDecl)
    assert won.name == "won" and won.domain == A.EnumDomain(("no", "yes"))
    assert isinstance(won.value, A.IfExpr) and won.value.then == A.Name("yes")
    assert at(won)[:2] == (5, 1) and at(won.value)[:2] == (5, 26)


def test_invocation_with_arguments_and_within(items):
    play = next(a for a in one(items, A.ActDecl) if a.name == "Play")
    inv = play.invokes
    assert inv is not None and inv.subgame == "arm"
    assert [a.name for a in inv.args] == ["max_length", "engagement"]
    assert inv.args[0].value == A.Index(A.Name("movements"), A.Name("l"))
    assert inv.within == A.Num(60)
    assert play.template == "Let's play the imitation game!"
    assert at(inv) == (7, 5, 7, 74)
    assert at(inv.args[1]) == (7, 44, 7, 63)
    assert at(play)[:2] == (6, 1) and at(play)[2:] == (7, 74)


def test_invocation_alone_and_with_empty_arguments(items):
    acts = {a.name: a for a in one(items, A.ActDecl)}
    assert acts["Quiz"].invokes == A.Invocation("quiz", (), None)
    assert acts["Short"].invokes == A.Invocation("quiz", (), A.Num(3))


def test_an_act_without_invocation_is_the_tree_of_before():
    (act,) = parse_text('system Hello() "Hi"\n').items
    assert act == A.ActDecl("system", "Hello", (), "Hi") and act.invokes is None


def test_user_model_params(items):
    (user,) = one(items, A.UserModel)
    assert user.params == (A.ParamDecl("engagement", A.RangeDomain(0, 10), A.Num(10)),)
    assert [v.name for v in user.variables] == ["energy"]
    assert at(user.params[0]) == (11, 5, 11, 35)


def test_observe_after(items):
    (belief,) = one(items, A.BeliefDecl)
    assert [o.node for o in belief.observes] == ["Eyes"]
    (after,) = belief.afters
    assert (after.node, after.subgame) == ("Result", "arm")
    assert isinstance(after.value, A.IfExpr)
    assert at(after)[:2] == (16, 5)


def test_baseline(items):
    (base,) = one(items, A.BaselineDecl)
    assert base.name == "fixed"
    assert [line.pattern.name for line in base.lines] == ["Greet", "Play", "Goodbye"]
    assert base.lines[0].when is None and base.lines[2].when is None
    assert base.lines[1].pattern.args == (A.PatName("Arm"), A.PatName("medium"))
    assert base.lines[1].when == A.Binary("==", A.Attr(A.Name("Played"), "arm"), A.Name("no"))
    assert at(base.lines[1]) == (20, 5, 20, 44)
    assert at(base)[:2] == (18, 1)


def test_the_new_words_remain_names_elsewhere():
    text = """\
const limit = 3
const after: Quiz -> Quiz = {Capital: Planets}
var subgame: 0 .. 3
var param: 0 .. 3 = subgame
var outcome: {baseline, within, invokes}
on turn { outcome := within }
on turn { param := after[Capital] }
"""
    items = parse_text(text).items
    assert [type(i).__name__ for i in items] == ["ConstDecl", "TableDecl", "VarDecl", "VarDecl", "VarDecl", "RuleDecl",
                                                     "RuleDecl"]
    assert items[4].domain == A.EnumDomain(("baseline", "within", "invokes"))


def test_expand_passes_the_new_items_through_a_template():
    text = """\
list Games = [arm, quiz]
for G in Games {
    param level_{G}: 0 .. 3 = 1
    outcome done_{G}: {no, yes} = yes
    baseline only_{G} { Play{G}() when level_{G} > 0 }
}
system PlayArm() invokes arm(level = 1) within 5
"""
    out = expand(parse_text(text).items)
    assert [(type(i).__name__, i.name) for i in out] == [
        ("ParamDecl", "level_arm"), ("OutcomeDecl", "done_arm"), ("BaselineDecl", "only_arm"),
        ("ParamDecl", "level_quiz"), ("OutcomeDecl", "done_quiz"), ("BaselineDecl", "only_quiz"),
        ("ActDecl", "PlayArm")]
    assert out[5].lines[0].pattern.name == "Playquiz"
    assert out[6].invokes == A.Invocation("arm", (A.InvokeArg("level", A.Num(1)),), A.Num(5))


def test_a_subgame_path_is_kept_verbatim_by_expand():
    text = 'list L = [x]\nfor V in L { param p_{V}: 0 .. 1 }\nsubgame arm = "games/{V}.rdl"\n'
    out = expand(parse_text(text).items)
    assert out[-1] == A.SubgameDecl("arm", "games/{V}.rdl")


@pytest.mark.parametrize("text, where, words", [
    ("outcome won: {no, yes}\n", (1, 1), "the outcome 'won' has no value"),
    ("system A() within 3\n", (1, 12), "'within' bounds an invocation"),
    ('system A() "Hi" within 3\n', (1, 17), "'within' bounds an invocation"),
    ("subgame arm = arm\n", (1, 15), "unexpected name 'arm'"),
    ("system A() invokes arm(x 1)\n", (1, 26), "unexpected number '1'"),
    ("belief b: D { observe R after arm }\n", (1, 35), "unexpected '}'"),
    ("baseline b { Greet() when }\n", (1, 27), "unexpected '}'"),
])
def test_syntax_errors(text, where, words):
    with pytest.raises(RdslError) as e:
        parse_text(text, "bad.rdl")
    (d,) = e.value.diagnostics
    assert (d.span.line, d.span.column) == where and words in d.message and d.code == "syntax"


def test_syntax_error_hints():
    with pytest.raises(RdslError) as e:
        parse_text('subgame arm = arm\n', "bad.rdl")
    assert "a string" in (e.value.diagnostics[0].hint or "")
    with pytest.raises(RdslError) as e:
        parse_text("system A() within 3\n", "bad.rdl")
    assert "invokes quiz within 30" in (e.value.diagnostics[0].hint or "")


def test_the_language_server_completes_the_new_words():
    from rdsl.faces.lsp.analysis import analyse, completions

    a = analyse("g.rdl", "predicate Done = {no, yes}\n")
    words = {c.label for c in completions(a.index, "") if c.kind == "keyword"}
    assert {"subgame", "param", "outcome", "baseline", "invokes", "within", "after"} <= words
