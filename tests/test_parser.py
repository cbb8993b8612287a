"""The parser and checker on small good games (tests/fixtures/*.rdl), construct by construct."""

from __future__ import annotations

import functools
from itertools import product
from pathlib import Path

import pytest

from rdsl.compiler.compile import compile_file
from rdsl.semantics import domains as D
from rdsl.semantics import ir as I
from rdsl.syntax import ast as A
from rdsl.syntax.parser import load_program, parse_text

FIXTURES = Path(__file__).parent / "fixtures"
FIXTURE_FILES = sorted(FIXTURES.glob("*.rdl"))

# The warnings each fixture is expected to give (by code); every other fixture gives none.
EXPECTED_WARNINGS = {
    "acts.rdl": ["act-unused", "act-unused"],  # Place(green, small), Place(blue, small)
    "arm_imitation_v1.rdl": ["shadowed"],  # l10, as in games/arm_imitation.rdl (docs/arm_imitation.md)
    "formulas.rdl": ["shadowed", "shadowed", "shadowed"],  # prec, ascii, words
}


def module(name: str) -> A.Module:
    path = FIXTURES / name
    return parse_text(path.read_text(encoding="utf-8"), str(path))


def items(mod, kind) -> list:
    return [i for i in mod.items if isinstance(i, kind)]


def named(mod, kind, name):
    found = [i for i in items(mod, kind) if i.name == name]
    assert len(found) == 1, f"{kind.__name__} {name}: {found}"
    return found[0]


def form(mod, name) -> A.Formula:
    return named(mod, A.FormDecl, name).formula


@functools.cache
def compiled(name: str):
    game, diags, program = compile_file(FIXTURES / name)
    return game, diags, program


def flat(rows) -> list[float]:
    return [v for row in rows for v in row]


def fold(ir):
    """The value of a constant IR expression (the checker may or may not fold it itself)."""
    if isinstance(ir, I.Const):
        return ir.value
    if isinstance(ir, I.Neg):
        return -fold(ir.operand)
    raise AssertionError(f"not a constant: {ir}")


def lit(pred: str, *values: str) -> A.Literal:
    return A.Literal(pred, tuple(A.ArgName(v) for v in values))


def test_there_are_enough_fixtures():
    assert 6 <= len(FIXTURE_FILES) <= 16  # one per construct family
    assert (FIXTURES / "lib" / "common.rdl").is_file()


# ------------------------------------------------------------------ every fixture
@pytest.mark.parametrize("path", FIXTURE_FILES, ids=lambda p: p.name)
def test_fixture_compiles_without_errors(path):
    game, diags, _ = compile_file(path)
    assert not [d for d in diags if d.is_error]
    assert sorted(d.code for d in diags) == sorted(EXPECTED_WARNINGS.get(path.name, []))
    assert game.model.forms and game.model.system_acts
    assert game.mask.shape == (len(game.model.forms), len(game.model.system_acts))
    assert game.relational_states == sum(game.space.sizes) >= len(game.model.forms)


@pytest.mark.parametrize("path", FIXTURE_FILES, ids=lambda p: p.name)
def test_fixture_spans_point_into_their_own_file(path):
    program = load_program(path)
    text = path.read_text(encoding="utf-8").splitlines()
    own = [i for i in program.items if i.span.file == str(path)]
    assert own
    for item in own:
        assert 1 <= item.span.line <= len(text)
        assert item.span.column >= 1
        # every top-level item starts with a keyword or a name, never with blank or comment text
        first = text[item.span.line - 1][item.span.column - 1:]
        assert first[:1].isalpha(), (item, first)


# ------------------------------------------------------------------ minimal
def test_minimal_game():
    mod = module("minimal.rdl")
    assert items(mod, A.GameDecl) == [A.GameDecl("minimal", None)]
    assert [f.name for f in items(mod, A.FormDecl)] == ["start", "finished"]
    assert items(mod, A.GoalDecl) == [A.GoalDecl("finished")]
    assert items(mod, A.ActDecl) == [A.ActDecl("system", "Finish", (), None)]
    game, _, _ = compiled("minimal.rdl")
    assert game.name == "minimal" and game.model.title == "minimal"
    assert game.form_names == ("start", "finished")
    assert game.model.goal == 1
    assert game.system_acts == ("Finish()",)
    assert game.user_acts == ()
    assert game.mask.tolist() == [[True], [False]]
    assert (game.relational_states, game.propositional_states) == (2, 2)


# ------------------------------------------------------------------ domains
def test_domain_asts():
    mod = module("domains.rdl")
    dom = {d.name: d.domain for d in items(mod, A.DomainDecl)}
    assert dom["Colour"] == A.EnumDomain(("red", "green", "blue"))
    assert dom["Level"] == A.RangeDomain(0, 4, None)
    assert dom["Temp"] == A.RangeDomain(-2, 2, None)
    assert dom["Ratio"] == A.RangeDomain(0.0, 1.0, 0.25)
    assert isinstance(dom["Ratio"].low, float) and isinstance(dom["Level"].low, int)
    assert dom["Hue"] == A.DomainRef("Colour")
    for name, bounds in {"Exact": (3, 3), "UpTo": (0, 4), "Between": (1, 3)}.items():
        seq = dom[name]
        assert isinstance(seq, A.SeqDomain)
        assert seq.element == A.DomainRef("Colour")
        assert (seq.min_length, seq.max_length) == bounds, name
    flag = named(mod, A.VarDecl, "flag")
    assert flag.domain == A.EnumDomain(("lo", "hi")) and flag.init == A.Name("lo")
    assert named(mod, A.VarDecl, "exact").init == A.ListExpr((A.Name("red"), A.Name("green"), A.Name("blue")))


def test_domain_sizes_and_encodings():
    game, _, _ = compiled("domains.rdl")
    doms = {d.name: d for d in game.model.domains}
    assert doms["Exact"].size == 27
    assert doms["UpTo"].size == 1 + 3 + 9 + 27 + 81
    assert doms["Between"].size == 3 + 9 + 27
    assert doms["Temp"].size == 5 and doms["Temp"].value(0) == -2
    assert [doms["Ratio"].value(i) for i in range(doms["Ratio"].size)] == [0.0, 0.25, 0.5, 0.75, 1.0]
    between = doms["Between"]
    assert between.value(0) == ("red",)
    assert between.value(3) == ("red", "red")
    assert between.index(("blue", "blue", "blue")) == 38
    for i in range(between.size):
        assert between.index(between.value(i)) == i
    assert doms["UpTo"].value(0) == ()
    # `domain Hue = Colour` is the same domain under another name
    assert [a.label for a in game.model.system_acts if a.name == "Pick"] == ["Pick(red)", "Pick(green)", "Pick(blue)"]
    assert isinstance(doms["Colour"], D.EnumDomain) and doms["Colour"].values == ("red", "green", "blue")
    fields = {f.label: f.domain.size for f in game.model.fields}
    assert fields == {"Picked": 3, "Stage.level": 5, "Stage.temp": 5, "Mix.pattern": 39, "Mix.ratio": 5, "Inline": 2}
    assert game.propositional_states == 3 * 5 * 5 * 39 * 5 * 2
    assert game.relational_states == 1 + 39 * 5 + 1
    variables = {v.name: v for v in game.model.variables}
    assert variables["exact"].init == ("red", "green", "blue")
    assert variables["upto"].init == ()
    assert variables["flag"].domain.values == ("lo", "hi")


# ------------------------------------------------------------------ predicates
def test_multi_field_predicates():
    mod = module("predicates.rdl")
    order = named(mod, A.PredicateDecl, "Order")
    assert not order.single
    assert [f.name for f in order.fields] == ["item", "count", "paid"]
    assert order.fields[0].domain == A.DomainRef("Item")
    assert order.fields[2].domain == A.EnumDomain(("no", "yes"))
    phase = named(mod, A.PredicateDecl, "Phase")
    assert phase.single and [f.name for f in phase.fields] == ["value"]

    a2 = form(mod, "a2")
    assert isinstance(a2, A.And)
    order_lit = a2.parts[1]
    assert order_lit.predicate == "Order"
    assert [type(a) for a in order_lit.args] == [A.ArgName, A.ArgFree, A.ArgName]
    assert order_lit.args[0].name == "item" and order_lit.args[2].name == "no"
    a4 = form(mod, "a4")
    assert [type(a) for a in a4.parts[1].args] == [A.ArgFree, A.ArgFree, A.ArgName]

    stage = form(module("domains.rdl"), "s2").parts[2]
    assert stage.args == (A.ArgNumber(3), A.ArgNumber(-1))


def test_bound_and_free_fields_compile():
    game, _, _ = compiled("predicates.rdl")
    m = game.model
    idx = {f.label: i for i, f in enumerate(m.fields)}
    forms = {f.name: f for f in m.forms}
    assert forms["a1"].bound == ()
    assert forms["a2"].bound == (idx["Order.item"],)
    assert forms["a3"].bound == (idx["Order.item"], idx["Order.count"])
    assert forms["a4"].bound == (idx["Slot.count"],)
    # a2: Order.paid fixed to `no`, the free count left unconstrained, item bound but unconstrained
    (term,) = forms["a2"].terms
    assert dict(term) == {idx["Phase"]: (1,), idx["Order.paid"]: (0,)}
    (term,) = forms["a4"].terms
    assert dict(term) == {idx["Phase"]: (1,), idx["Order.paid"]: (1,), idx["Slot.item"]: (1,)}
    assert game.space.sizes == (1, 3, 12, 4, 1)
    assert game.relational_states == 21
    assert game.propositional_states == 3 * (3 * 4 * 2) * (3 * 4)


def test_numeric_literal_arguments_select_values():
    game, _, _ = compiled("domains.rdl")
    m = game.model
    idx = {f.label: i for i, f in enumerate(m.fields)}
    (term,) = next(f for f in m.forms if f.name == "s2").terms
    t = dict(term)
    assert t[idx["Stage.level"]] == (3,)  # 0 .. 4: the value 3 has index 3
    assert t[idx["Stage.temp"]] == (1,)  # -2 .. 2: the value -1 has index 1
    assert t[idx["Picked"]] == (0,)


# ------------------------------------------------------------------ formulas
def test_and_binds_tighter_than_or():
    mod = module("formulas.rdl")
    assert form(mod, "prec") == A.Or((A.And((lit("A", "yes"), lit("B", "yes"))), lit("C", "yes")))
    assert form(mod, "paren") == A.And((lit("A", "yes"), A.Or((lit("B", "yes"), lit("C", "yes")))))


def test_ascii_and_word_operators_give_the_same_ast():
    mod = module("formulas.rdl")
    assert form(mod, "ascii") == form(mod, "prec")
    assert form(mod, "words") == form(mod, "prec")
    a = parse_text("x := P(a) & (Q(b) | R(c)) & S(d)\n").items[0].formula
    u = parse_text("x := P(a) ∧ (Q(b) ∨ R(c)) ∧ S(d)\n").items[0].formula
    assert a == u
    assert isinstance(a, A.And) and len(a.parts) == 3 and isinstance(a.parts[1], A.Or)


def test_references_and_flat_nesting():
    mod = module("formulas.rdl")
    assert form(mod, "refs") == A.And((A.FormRef("prec"), lit("D", "yes")))
    deep = form(mod, "deep")
    assert deep == A.And((
        A.Or((lit("A", "yes"), lit("B", "no"))),
        A.Or((lit("C", "no"), lit("D", "no"))),
        A.Or((A.FormRef("refs"), A.FormRef("base"))),
    ))


def test_formula_semantics_match_boolean_logic():
    """Each form holds exactly where its Boolean reading is true (all 16 assignments)."""
    game, _, _ = compiled("formulas.rdl")
    names = {n: i for i, n in enumerate(game.form_names)}
    assert [f.label for f in game.model.fields] == ["A", "B", "C", "D"]  # each {no, yes}: 1 means yes

    def prec(a, b, c, d):
        return (a and b) or c

    truth = {
        "base": lambda a, b, c, d: not a,
        "prec": prec,
        "ascii": prec,
        "words": prec,
        "paren": lambda a, b, c, d: a and (b or c),
        "refs": lambda a, b, c, d: prec(a, b, c, d) and d,
        "deep": lambda a, b, c, d: (a or not b) and (not c or not d) and ((prec(a, b, c, d) and d) or not a),
    }
    for assignment in product((0, 1), repeat=4):
        for name, fn in truth.items():
            assert game.space.holds(names[name], assignment) == bool(fn(*assignment)), (name, assignment)
    assert game.space.coverage[names["prec"]] == 10
    assert game.space.coverage[names["paren"]] == 6


# ------------------------------------------------------------------ acts
def test_act_asts():
    mod = module("acts.rdl")
    acts = {(a.side, a.name, len(a.params), type(a.params[0]).__name__ if a.params else None): a
            for a in items(mod, A.ActDecl)}
    place = acts[("system", "Place", 2, "ParamTyped")]
    assert place.params == (A.ParamTyped("c", A.DomainRef("Colour")), A.ParamTyped("s", A.DomainRef("Size")))
    assert place.template == "A {{ s }} {{ c }} one."
    assert acts[("system", "Show", 1, "ParamConst")].params == (A.ParamConst("Nothing"),)
    assert acts[("system", "Wait", 1, "ParamConst")].template is None
    # a string keeps what would be a comment outside it
    assert acts[("system", "Greet", 0, None)].template == "Hello // not a comment # nor this."
    assert acts[("user", "Pass", 0, None)].params == ()

    allows = items(mod, A.AllowDecl)
    assert allows[0].forms == ("t1",)
    assert allows[0].acts == (
        A.ActPattern("Greet", ()),
        A.ActPattern("Show", (A.PatAny(A.DomainRef("Colour")),)),
        A.ActPattern("Place", (A.PatName("red"), A.PatAny(None))),
    )
    assert allows[1].acts[1] == A.ActPattern("Place", (A.PatAny(A.DomainRef("Colour")), A.PatName("large")))
    assert [a.forms for a in items(module("predicates.rdl"), A.AllowDecl)] == [("a1",), ("a2", "a3"), ("a4",)]


def test_typed_parameters_expand_to_several_acts():
    game, _, _ = compiled("acts.rdl")
    assert game.system_acts == (
        "Greet()", "Show(red)", "Show(green)", "Show(blue)",
        "Place(red, small)", "Place(red, large)", "Place(green, small)", "Place(green, large)",
        "Place(blue, small)", "Place(blue, large)", "Show(Nothing)", "Wait(forever)",
    )
    assert game.user_acts == ("Pick(red)", "Pick(green)", "Pick(blue)", "Pass()")
    place = next(a for a in game.model.system_acts if a.label == "Place(green, large)")
    assert place.args == ("green", "large") and place.params == ("c", "s")
    assert next(a for a in game.model.system_acts if a.label == "Show(Nothing)").params == (None,)


def test_allow_patterns_select_acts():
    game, _, _ = compiled("acts.rdl")
    rows = {name: {game.system_acts[j] for j in range(len(game.system_acts)) if game.mask[i, j]}
            for i, name in enumerate(game.form_names)}
    # `Show(_: Colour)` is the three colours, not Show(Nothing); `Place(red, _)` both sizes
    assert rows["t1"] == {"Greet()", "Show(red)", "Show(green)", "Show(blue)", "Place(red, small)", "Place(red, large)"}
    assert rows["t2"] == {"Show(Nothing)", "Place(red, large)", "Place(green, large)", "Place(blue, large)",
                          "Wait(forever)"}


def test_allow_for_several_forms():
    game, _, _ = compiled("predicates.rdl")
    names = list(game.form_names)
    confirm = [j for j, a in enumerate(game.system_acts) if a.startswith("Confirm(")]
    assert len(confirm) == 3
    for f in ("a2", "a3"):
        assert sorted(map(int, game.mask[names.index(f)].nonzero()[0])) == confirm
    assert not game.mask[names.index("a5")].any()


# ------------------------------------------------------------------ rules and the user model
def test_rule_asts():
    mod = module("rules.rdl")
    rules = items(mod, A.RuleDecl)
    assert isinstance(rules[0].trigger, A.TriggerStart) and rules[0].when is None
    ask = rules[1]
    assert ask.trigger == A.TriggerAct("system", (A.ActPattern("Ask", ()),))
    assert ask.when == A.Binary("<", A.Name("count"), A.Name("limit"))
    assert ask.body == (
        A.Assign("count", None, A.Binary("+", A.Name("count"), A.Num(1))),
        A.Assign("Phase", None, A.Name("asked")),
    )
    tell = rules[2]
    (outer,) = tell.body
    assert isinstance(outer, A.If)
    assert outer.cond == A.Binary("==", A.Name("c"), A.Name("red"))
    assert outer.then == (A.Assign("Answer", "sure", A.Name("yes")),)
    (inner,) = outer.orelse  # `else if` nests an If in the else branch
    assert isinstance(inner, A.If)
    assert inner.then == (A.Assign("Answer", None, A.TupleExpr((A.Name("green"), A.Name("no")))),)
    assert inner.orelse == (A.Assign("Phase", None, A.Name("done")),)
    assert [p.name for p in rules[3].trigger.patterns] == ["Stop", "Ask"]
    assert rules[4].trigger.side == "user"
    turn = rules[5]
    assert isinstance(turn.trigger, A.TriggerTurn)
    assert turn.body[0].target == "Answer" and turn.body[0].field == "colour"
    assert isinstance(turn.body[0].value, A.Index)


def test_user_model_ast():
    (um,) = items(module("rules.rdl"), A.UserModel)
    assert um.coherence == 0.8
    assert um.silence == A.ActPattern("Nothing", ())
    assert len(um.on_start) == 1 and um.on_start[0] == A.Assign("said", None, A.ListExpr(()))
    assert um.otherwise == (A.Say("Nothing", ()),)
    ask, tell = um.responses
    (choose,) = ask.body
    assert isinstance(choose, A.Choose)
    assert [c.probability for c in choose.choices] == [A.Num(0.5), A.Num(0.3), A.Num(0.2)]
    assert choose.choices[0].body == (A.Say("Say", (A.Name("red"),)),)
    assert choose.choices[1].body == (A.Say("Say", (A.Name("green"),)),)  # a braced block
    assert tell.patterns == (A.ActPattern("Tell", (A.PatTyped("c", A.DomainRef("Colour")),)),)
    assert tell.when == A.Binary("!=", A.Name("c"), A.Name("blue"))
    loop = tell.body[0]
    assert isinstance(loop, A.For) and loop.var == "x" and loop.iterable == A.Name("said")
    assert loop.body == (A.Say("Say", (A.Name("x"),)),)


def test_rules_and_user_model_compile():
    game, _, _ = compiled("rules.rdl")
    m = game.model
    sys_ = {a.label: i for i, a in enumerate(m.system_acts)}
    usr = {a.label: i for i, a in enumerate(m.user_acts)}
    idx = {f.label: i for i, f in enumerate(m.fields)}
    triggers = [r.trigger for r in m.rules]
    assert triggers == ["start", "system", "system", "system", "user", "turn"]
    tell = m.rules[2]
    assert tell.acts == (sys_["Tell(red)"], sys_["Tell(green)"], sys_["Tell(blue)"])
    assert tell.binds == ((("c", "red"),), (("c", "green"),), (("c", "blue"),))
    (first,) = tell.body
    assert isinstance(first, I.IfStmt) and first.cond == I.Binary("==", I.Local("c"), I.Sym("red"))
    assert first.then == (I.AssignFields((idx["Answer.sure"],), I.Sym("yes")),)
    (nested,) = first.orelse
    assert isinstance(nested, I.IfStmt) and nested.cond == I.Binary("==", I.Local("c"), I.Sym("green"))
    assert nested.then == (I.AssignFields((idx["Answer.colour"], idx["Answer.sure"]),
                                          I.TupleOf((I.Sym("green"), I.Sym("no")))),)
    assert nested.orelse == (I.AssignFields((idx["Phase"],), I.Sym("done")),)
    assert m.rules[3].acts == (sys_["Stop()"], sys_["Ask()"])
    assert m.rules[1].when == I.Binary("<", I.Var("count"), I.Const(3))  # the constant is folded
    assert m.user.coherence == 0.8
    assert m.user.silence == usr["Nothing()"]
    assert m.user.otherwise == (I.Say("Nothing", ()),)
    ask, tell_r = m.user.responses
    (choose,) = ask.body
    assert isinstance(choose, I.Choose)
    assert [c.probability for c in choose.choices] == [I.Const(0.5), I.Const(0.3), I.Const(0.2)]
    assert tell_r.when == I.Binary("!=", I.Local("c"), I.Sym("blue"))
    assert tell_r.body[0] == I.For("x", I.Var("said"), (I.Say("Say", (I.Local("x"),)),))


def test_every_node_carries_the_span_of_its_text():
    """The checker gives each IR node the place of the text it came from (the runtime's errors name it)."""
    game, _, program = compiled("rules.rdl")
    text = program.sources.texts[program.path].splitlines()
    tell = game.model.rules[2]
    first = tell.body[0]
    assert text[first.span.line - 1][first.span.column - 1:].startswith("if ")
    cond = first.cond
    assert text[cond.span.line - 1][cond.span.column - 1:].startswith("c == red")
    for node in I.walk(game.model.rules[1].body + game.model.rules[2].body):
        assert node.span.line > 0, node
    assert tell.span.line > 0 and text[tell.span.line - 1].startswith("on system")


# ------------------------------------------------------------------ channels and beliefs
def test_channel_asts_and_specs():
    mod = module("beliefs.rdl")
    voice, camera = items(mod, A.ChannelDecl)
    assert voice.error == 0.1
    assert voice.right == A.Distribution("Beta", (4.0, 2.0)) and voice.wrong == A.Distribution("Beta", (2.0, 4.0))
    assert voice.carries == (A.ActPattern("Show", (A.PatAny(None),)),)
    assert camera.carries == (A.ActPattern("Show", (A.PatAny(A.DomainRef("Shape")),)), A.ActPattern("Quiet", ()))
    game, _, _ = compiled("beliefs.rdl")
    v, c = game.model.channels
    assert (v.name, v.error, v.right, v.carries) == ("voice", 0.1, ("Beta", (4.0, 2.0)), (0, 1))
    assert (c.right, c.wrong, c.carries) == (("Uniform", (0.5, 1.0)), ("Fixed", (0.2,)), (0, 1, 2))


def test_belief_ast():
    (b,) = items(module("beliefs.rdl"), A.BeliefDecl)
    assert b.name == "guess" and b.domain == A.DomainRef("Shapes")
    assert b.slots == A.Num(2) and b.start == A.Num(0)
    nodes = {n.name: n for n in b.nodes}
    assert list(nodes) == ["True", "Prior", "Voice", "Camera"]
    assert nodes["True"].cpt == A.CptVector((0.1, 0.45, 0.45))
    assert nodes["Prior"].cpt == A.CptUniform()
    assert nodes["Voice"].parents == ("True",) and nodes["Voice"].cpt == A.CptCall("confusion", 0.9)
    cam = nodes["Camera"]
    assert cam.parents == ("True", "Prior")
    assert isinstance(cam.cpt, A.CptTable) and len(cam.cpt.rows) == 9
    assert cam.cpt.rows[1] == A.CptRow(("none", "circle"), (0.6, 0.3, 0.1))
    assert b.observes == (A.Observe("Voice", "voice", A.ActPattern("Show", (A.PatName("s"),))),
                          A.Observe("Camera", "camera", A.ActPattern("Show", (A.PatName("s"),))))
    assert b.estimate == "True"
    (chain,) = b.chains
    assert (chain.node, chain.parent) == ("True", "True")
    assert chain.cpt.rows[0] == A.CptRow(("none",), (0.5, 0.25, 0.25))


def test_belief_cpts_lower_correctly():
    game, _, _ = compiled("beliefs.rdl")
    (b,) = game.model.beliefs
    assert b.slots == 2 and b.start == I.Const(0) and b.estimate == "True"
    assert b.element.values == ("circle", "square")
    assert b.to_element == (-1, 0, 1)  # `none` is not a Shape
    nodes = {n.name: n for n in b.nodes}
    assert nodes["True"].cpt == ((0.1,), (0.45,), (0.45,))
    assert flat(nodes["Prior"].cpt) == pytest.approx([1 / 3] * 3)
    assert flat(nodes["Voice"].cpt) == pytest.approx([0.9, 0.05, 0.05, 0.05, 0.9, 0.05, 0.05, 0.05, 0.9])
    assert len(nodes["Voice"].cpt) == 3 and all(len(r) == 3 for r in nodes["Voice"].cpt)
    cam = nodes["Camera"].cpt  # rows: child state; columns: (True, Prior), Prior fastest
    assert [row[1] for row in cam] == [0.6, 0.3, 0.1]  # (none, circle)
    assert [row[5] for row in cam] == [0.1, 0.6, 0.3]  # (circle, square)
    for node in nodes.values():
        for col in zip(*node.cpt):
            assert sum(col) == pytest.approx(1.0)
    ((node, parent, cpt),) = b.chains
    assert (node, parent) == ("True", "True")
    assert [row[0] for row in cpt] == [0.5, 0.25, 0.25]
    assert [row[2] for row in cpt] == [0.2, 0.2, 0.6]
    voice, camera = b.observes
    assert (voice.node, voice.channel, voice.values) == ("Voice", 0, (1, 2))  # Show(circle), Show(square)
    assert (camera.node, camera.channel) == ("Camera", 1)


# ------------------------------------------------------------------ reward and learning
def test_reward_and_learning():
    mod = module("reward_learning.rdl")
    (r,) = items(mod, A.RewardDecl)
    assert r.turn == A.Unary("-", A.Num(1))
    assert r.goal == A.Binary("+", A.Num(10), A.Name("score"))
    assert [(a.side, [p.name for p in a.patterns]) for a in r.acts] == [("system", ["Back"]),
                                                                        ("system", ["Next", "Back"])]
    assert r.acts[0].value == A.Unary("-", A.Num(2))
    (learning,) = items(mod, A.LearningDecl)
    eps = next(s for s in learning.settings if s.name == "epsilon")
    assert (eps.value, eps.decay, eps.minimum) == (0.5, 0.99, 0.05)

    game, _, _ = compiled("reward_learning.rdl")
    reward = game.model.reward
    assert fold(reward.turn) == -1
    assert reward.goal == I.Binary("+", I.Const(10), I.Var("score"))
    assert [(side, acts, fold(v)) for side, acts, v in reward.acts] == [("system", (1,), -2), ("system", (0, 1), 0.5)]
    assert dict(game.model.learning) == {
        "dialogues": (500, None, None), "max_turns": (20, None, None), "alpha": (0.2, None, None),
        "gamma": (0.95, None, None), "epsilon": (0.5, 0.99, 0.05), "seed": (7, None, None),
    }
    (rule,) = game.model.rules
    assert rule.body[0].value == I.Cond(I.Binary("==", I.FieldValue(0), I.Sym("one")), I.Sym("two"), I.Sym("three"))


# ------------------------------------------------------------------ imports and comments
def test_import_is_an_item_of_the_module():
    mod = module("imports.rdl")
    assert items(mod, A.ImportDecl) == [A.ImportDecl("lib/common.rdl")]
    # `//` and `#` comments take nothing that follows them on the next line
    assert [f.name for f in items(mod, A.FormDecl)] == ["q0", "q1", "q2"]
    assert named(mod, A.ActDecl, "Ask").template == "Shall we?"
    assert named(mod, A.PredicateDecl, "Reply").fields[0].domain == A.DomainRef("Answer")


def test_imported_items_carry_the_imported_files_span():
    program = load_program(FIXTURES / "imports.rdl")
    assert not any(isinstance(i, A.ImportDecl) for i in program.items)
    answer = next(i for i in program.items if isinstance(i, A.DomainDecl) and i.name == "Answer")
    asked = next(i for i in program.items if isinstance(i, A.PredicateDecl) and i.name == "Asked")
    for item, line in ((answer, 2), (asked, 3)):
        assert Path(item.span.file).name == "common.rdl"
        assert Path(item.span.file).parent.name == "lib"
        assert (item.span.line, item.span.column) == (line, 1)
    game_decl = next(i for i in program.items if isinstance(i, A.GameDecl))
    assert Path(game_decl.span.file).name == "imports.rdl"
    assert program.items.index(answer) < program.items.index(game_decl)  # imports first
    assert {Path(p).name for p in program.sources.texts} == {"imports.rdl", "common.rdl"}
    game, _, _ = compiled("imports.rdl")
    assert [f.label for f in game.model.fields] == ["Asked", "Reply"]
    assert game.model.fields[1].domain.values == ("yes", "no")


def test_a_file_imported_twice_is_read_once(tmp_path):
    (tmp_path / "lib").mkdir()
    (tmp_path / "lib" / "common.rdl").write_text((FIXTURES / "lib" / "common.rdl").read_text())
    main = tmp_path / "main.rdl"
    main.write_text('import "lib/common.rdl"\nimport "lib/../lib/common.rdl"\n'
                    "a := Asked(no)\nb := Asked(yes)\nsystem Go()\nallow a, b: Go()\n")
    program = load_program(main)
    assert sum(isinstance(i, A.DomainDecl) for i in program.items) == 1
    game, diags, _ = compile_file(main)
    assert not [d for d in diags if d.is_error] and game.form_names == ("a", "b")


def test_comments_of_both_kinds_are_ignored():
    text = "# one\npredicate P = {a, b} # two\n// three\nx := P(a) // four\ny := P(b)#five\n"
    mod = parse_text(text)
    assert [type(i).__name__ for i in mod.items] == ["PredicateDecl", "FormDecl", "FormDecl"]
    assert mod.items[2].formula == lit("P", "b")


# ------------------------------------------------------------------ spans
def test_spans_point_at_their_text():
    path = FIXTURES / "formulas.rdl"
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    mod = module("formulas.rdl")

    def at(span) -> str:
        return lines[span.line - 1][span.column - 1:]

    def exact(span) -> str:
        assert span.line == span.end_line
        return lines[span.line - 1][span.column - 1:span.end_column - 1]

    prec = named(mod, A.FormDecl, "prec")
    assert prec.span.line == 1 + lines.index("prec  := A(yes) ∧ B(yes) ∨ C(yes)")
    assert prec.span.column == 1
    assert exact(prec.span) == "prec  := A(yes) ∧ B(yes) ∨ C(yes)"
    assert exact(prec.formula.span) == "A(yes) ∧ B(yes) ∨ C(yes)"
    assert exact(prec.formula.parts[0].span) == "A(yes) ∧ B(yes)"
    c = prec.formula.parts[1]
    assert at(c.span).startswith("C(yes)")
    assert c.span.column == lines[c.span.line - 1].index("C(yes)") + 1
    deep = form(mod, "deep")
    assert exact(deep.parts[1].span) == "C(no) | D(no)"
    assert exact(deep.parts[2].parts[0].span) == "refs"
    assert str(prec.span) == f"{path}:{prec.span.line}:1"


def test_spans_of_nested_items():
    path = FIXTURES / "rules.rdl"
    lines = path.read_text(encoding="utf-8").splitlines()
    mod = module("rules.rdl")
    for node, start in [
        (items(mod, A.RuleDecl)[2], "on system Tell(c: Colour) {"),
        (items(mod, A.RuleDecl)[2].body[0], "if c == red {"),
        (items(mod, A.UserModel)[0], "user model {"),
        (items(mod, A.UserModel)[0].responses[0].body[0], "choose {"),
        (named(mod, A.VarDecl, "said"), "var said: Colours = []"),
    ]:
        assert lines[node.span.line - 1][node.span.column - 1:].startswith(start), (node.span, start)


# ------------------------------------------------------------------ keywords and expressions
def test_names_that_begin_with_keywords_are_names():
    mod = parse_text("predicate P = {order, android, notice, starts, iffy}\nx := P(order) ∧ P(android)\n")
    assert mod.items[0].fields[0].domain == A.EnumDomain(("order", "android", "notice", "starts", "iffy"))
    assert mod.items[1].formula == A.And((lit("P", "order"), lit("P", "android")))


def test_expression_precedence():
    (rule,) = parse_text("on turn when a == 1 or b < 2 and not c == 3 { x := 1 + 2 * 3 - 4 }\n").items
    assert rule.when == A.Binary(
        "or", A.Binary("==", A.Name("a"), A.Num(1)),
        A.Binary("and", A.Binary("<", A.Name("b"), A.Num(2)), A.Unary("not", A.Binary("==", A.Name("c"), A.Num(3)))))
    (assign,) = rule.body
    assert assign.value == A.Binary("-", A.Binary("+", A.Num(1), A.Binary("*", A.Num(2), A.Num(3))), A.Num(4))
    (ascii_rule,) = parse_text("on turn when a == 1 | b < 2 & c == 3 { x := 1 }\n").items
    (word_rule,) = parse_text("on turn when a == 1 or b < 2 and c == 3 { x := 1 }\n").items
    assert ascii_rule.when == word_rule.when
