"""`rdsl fmt`: canonical text that parses back to the same tree, is stable, and keeps every comment."""

from __future__ import annotations

import difflib
import itertools
import random
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rdsl.diagnostics import RdslError
from rdsl.syntax import ast as A
from rdsl.syntax.format import expr, format_text, formula, number, quote
from rdsl.syntax.parser import _lark, parse_text, parse_text_with_comments

ROOT = Path(__file__).resolve().parent.parent
ARM = ROOT / "games" / "arm_imitation.rdl"


def _files() -> list[Path]:
    files = sorted((ROOT / "games").glob("*.rdl"))
    files += sorted((ROOT / "tests" / "fixtures").rglob("*.rdl"))
    files += sorted((ROOT / "tests" / "games").glob("*.rdl"))
    # the bad games that parse (their errors are semantic) are formatted in memory only
    for p in sorted((ROOT / "tests" / "bad").rglob("*.rdl")):
        try:
            parse_text(p.read_text(encoding="utf-8"), str(p))
        except RdslError:
            continue
        files.append(p)
    return files


FILES = _files()


def _id(p: Path) -> str:
    return str(p.relative_to(ROOT))


def fmt(text: str, path: str = "<test>") -> str:
    return format_text(text, path, verify=False)


def test_every_game_and_fixture_is_covered():
    names = {_id(p) for p in FILES}
    assert "games/arm_imitation.rdl" in names
    assert any(n.startswith("tests/fixtures/") for n in names)
    assert any(n.startswith("tests/games/") for n in names)


def test_the_sub_game_constructs_are_covered():
    """tests/fixtures/hierarchy/ holds every construct of sub-games, so the three tests below cover them."""
    root = ROOT / "tests" / "fixtures" / "hierarchy" / "hierarchy.rdl"
    assert root in FILES and root.with_name("round.rdl") in FILES
    items = parse_text(root.read_text(encoding="utf-8"), str(root)).items
    kinds = {type(i) for i in items}
    assert {A.SubgameDecl, A.ParamDecl, A.OutcomeDecl, A.BaselineDecl} <= kinds
    invocations = [a.invokes for a in items if isinstance(a, A.ActDecl) and a.invokes is not None]
    assert any(i.args and i.within for i in invocations) and any(not i.args and not i.within for i in invocations)
    assert any(isinstance(u, A.UserModel) and u.params for u in items)
    assert any(isinstance(b, A.BeliefDecl) and b.afters for b in items)
    assert any(isinstance(b, A.BaselineDecl) and any(ln.when for ln in b.lines) for b in items)


@pytest.mark.parametrize("path", FILES, ids=_id)
def test_formatting_keeps_the_tree(path):
    text = path.read_text(encoding="utf-8")
    out = fmt(text, str(path))
    assert parse_text(out, str(path)).items == parse_text(text, str(path)).items


@pytest.mark.parametrize("path", FILES, ids=_id)
def test_formatting_is_idempotent(path):
    out = fmt(path.read_text(encoding="utf-8"), str(path))
    assert fmt(out, str(path)) == out


@pytest.mark.parametrize("path", FILES, ids=_id)
def test_formatting_keeps_every_comment(path):
    text = path.read_text(encoding="utf-8")
    out = fmt(text, str(path))
    _, before = parse_text_with_comments(text, str(path))
    _, after = parse_text_with_comments(out, str(path))
    kept = "\n".join(c.text for c in after)  # still comments, not merely somewhere in the text
    for c in before:
        assert c.text in kept, c
    # a comment alone on its line stays alone on its line
    own = {c.text for c in after if c.own_line}
    for c in before:
        if c.own_line:
            assert c.text in own, c


def test_the_arm_game_is_in_canonical_form():
    text = ARM.read_text(encoding="utf-8")
    assert fmt(text, str(ARM)) == text


def test_the_comment_parse_gives_the_same_tree_as_the_plain_one():
    for path in FILES:
        text = path.read_text(encoding="utf-8")
        module, _ = parse_text_with_comments(text, str(path))
        assert module == parse_text(text, str(path))


# ---------------------------------------------------- layout-insensitivity
_SAFE_GLUE = {"(", ")", "[", "]", "{", "}", ","}
_SEPARATORS = [" ", "  ", "\n", "\n\n", "\t", "\n        ", " \n  ", "   "]
_SWAPS = {"∧": ["∧", "&", "and"], "&": ["∧", "&", "and"], "and": ["∧", "&", "and"],
          "∨": ["∨", "|", "or"], "|": ["∨", "|", "or"], "or": ["∨", "|", "or"]}


def _tokens(text: str):
    return [t for t in _lark().lex(text, dont_ignore=True) if t.type != "WS"]


ARM_TEXT = ARM.read_text(encoding="utf-8")
ARM_TOKENS = _tokens(ARM_TEXT)


def _vary(seed: int) -> str:
    """The arm game with random whitespace (and spellings of ∧ ∨) between its tokens; comments stay put."""
    rng = random.Random(seed)
    out = [ARM_TEXT[: ARM_TOKENS[0].start_pos]]
    for a, b in itertools.pairwise(ARM_TOKENS):
        word = str(a)
        out.append(rng.choice(_SWAPS[word]) if word in _SWAPS and a.type in ("AND", "OR") else word)
        gap = ARM_TEXT[a.end_pos: b.start_pos]
        if a.type == "COMMENT" or b.type == "COMMENT":
            out.append(gap)
        elif (str(a) in _SAFE_GLUE or str(b) in _SAFE_GLUE) and rng.random() < 0.3:
            out.append("")
        else:
            out.append(rng.choice(_SEPARATORS))
    out.append(str(ARM_TOKENS[-1]) + "\n")
    return "".join(out)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(min_value=0, max_value=2**32 - 1))
def test_layout_changes_format_to_the_same_text(seed):
    varied = _vary(seed)
    assert varied != ARM_TEXT
    assert parse_text(varied).items == parse_text(ARM_TEXT).items
    assert fmt(varied) == fmt(ARM_TEXT)


# ---------------------------------------------------- expressions, formulas
_NAMES = st.sampled_from(["a", "b", "seq", "Turn", "non-expressed", "x_1"])
_leaf = st.one_of(
    _NAMES.map(A.Name),
    st.integers(min_value=0, max_value=10**6).map(A.Num),
    st.sampled_from([0.5, 0.1, 1e-05, 2.0, 1e20, 0.000123, 123456.789]).map(A.Num),
    st.text(alphabet='ab "\\\n{}', max_size=6).filter(lambda s: "\\n" not in s).map(A.Str),
)


def _compound(children):
    two = st.tuples(children, children)
    return st.one_of(
        st.tuples(st.sampled_from(["or", "and", "==", "!=", "<", "<=", ">", ">=", "in", "not in",
                                   "+", "-", "*", "/", "%"]),
                  children, children).map(lambda t: A.Binary(*t)),
        st.tuples(st.sampled_from(["not", "-"]), children).map(lambda t: A.Unary(*t)),
        st.tuples(children, children, children).map(lambda t: A.IfExpr(*t)),
        st.tuples(children, children).map(lambda t: A.Index(*t)),
        st.tuples(children, st.none() | children, children).map(lambda t: A.Slice(*t)),
        st.tuples(children, children, st.none()).map(lambda t: A.Slice(*t)),
        st.tuples(children, _NAMES).map(lambda t: A.Attr(*t)),
        st.tuples(st.sampled_from(["len", "draw", "belief"]), st.lists(children, max_size=3)).map(
            lambda t: A.Call(t[0], tuple(t[1]))),
        st.lists(children, max_size=3).map(lambda xs: A.ListExpr(tuple(xs))),
        two.map(A.TupleExpr).map(lambda t: A.TupleExpr(t.items)),
    )


_exprs = st.recursive(_leaf, _compound, max_leaves=12)


@settings(max_examples=300, deadline=None)
@given(_exprs)
def test_expressions_print_with_enough_parentheses(e):
    module = parse_text(f"const c = {expr(e)}")
    assert module.items[0].value == e


_atoms = st.one_of(
    st.sampled_from(["l01", "base"]).map(A.FormRef),
    st.tuples(st.sampled_from(["P", "Turn"]), st.lists(st.one_of(
        _NAMES.map(A.ArgName), st.just(A.ArgFree()), st.integers(-5, 5).map(A.ArgNumber)), min_size=1, max_size=3)
    ).map(lambda t: A.Literal(t[0], tuple(t[1]))),
)
_formulas = st.recursive(_atoms, lambda kids: st.one_of(
    st.lists(kids, min_size=2, max_size=3).map(lambda ps: A.And(tuple(ps))),
    st.lists(kids, min_size=2, max_size=3).map(lambda ps: A.Or(tuple(ps)))), max_leaves=10)


@settings(max_examples=200, deadline=None)
@given(_formulas)
def test_formulas_print_with_enough_parentheses(f):
    assert parse_text(f"f := {formula(f)}").items[0].formula == f


def test_parentheses_are_minimal_except_conjunctions_among_disjuncts():
    def e(src):
        return expr(parse_text(f"const c = {src}").items[0].value)

    assert e("((a + b)) * c") == "(a + b) * c"
    assert e("a + (b * c)") == "a + b * c"
    assert e("a - (b - c)") == "a - (b - c)"
    assert e("(a - b) - c") == "a - b - c"
    assert e("not (a == b)") == "not a == b"
    assert e("(not a) == b") == "(not a) == b"
    assert e("(a or b) and c") == "(a or b) and c"
    assert e("a | b & c") == "a or b and c"
    assert e("-(a[1])") == "-a[1]"
    assert e("(-a)[1]") == "(-a)[1]"
    assert e("(if a then b else c) + 1") == "(if a then b else c) + 1"
    assert e("if (a) then (if b then c else d) else (e)") == "if a then if b then c else d else e"

    def f(src):
        return formula(parse_text(f"f := {src}").items[0].formula)

    # a conjunction among disjuncts is parenthesised for the reader (Fig. 2's l27 style)
    assert f("A(x) & B(y) | C(z)") == "(A(x) ∧ B(y)) ∨ C(z)"
    assert f("(A(x) ∧ B(y)) ∨ C(z)") == "(A(x) ∧ B(y)) ∨ C(z)"
    assert f("A(x) and (B(y) or C(z))") == "A(x) ∧ (B(y) ∨ C(z))"
    assert f("(A(x) ∨ B(y)) ∨ C(z)") == "(A(x) ∨ B(y)) ∨ C(z)"  # the tree keeps the grouping


def test_numbers_and_strings_round_trip():
    for v in (0, 7, 10**40, 0.5, 1e-05, 1e-12, 1e20, 123456789.125, 2.0):
        text = number(v)
        (value,) = [parse_text(f"const c = {text}").items[0].value.value]
        assert value == v and type(value) is type(v), (v, text)
    assert number(1e-05) == "0.00001" and number(1e20) == "100000000000000000000.0"
    for s in ('plain', 'a "quote"', "back\\slash", "new\nline", "\\\"", "{{ m }} [x]", "tab\\t"):
        assert parse_text(f"game g {quote(s)}").items[0].title == s


def test_numbers_in_act_patterns_round_trip():
    text = "allow c: Pick(3), Pick(-2.5), Pick(0.25), Pick(4.0)\non user Say(0, -1) | Say(Five, _) { }\n"
    out = fmt(text)
    assert parse_text(out) == parse_text(text) and fmt(out) == out
    assert "Pick(-2.5), Pick(0.25)" in out and "Say(0, -1)" in out
    (allow, _) = parse_text(out).items
    assert [type(p.args[0]).__name__ for p in allow.acts] == ["PatNumber"] * 4


# ----------------------------------------------------------------- layout
def test_canonical_layout():
    src = """# head

game   g   "T"
domain C={a,b}   domain LongName = 0..3 step 1
predicate P = C  predicate Q(x: C, y: {u, v})
f1:=P(a)&Q(a,_)|P(b)
goal f1
system  A()   "Hi \\"you\\""  system Bee(c:C)
user U()
allow f1: A(), Bee(_: C)
const k = 2 var v: C = a
on system A() { v := b }
on system Bee(c: C) when c == a { if v == a { v := b } else if v == b { v := a } else { reset h } }
reward { turn -1 }
"""
    assert fmt(src) == """# head

game g "T"

domain C        = {a, b}
domain LongName = 0 .. 3 step 1

predicate P = C
predicate Q(x: C, y: {u, v})

f1 := (P(a) ∧ Q(a, _)) ∨ P(b)

goal f1

system A() "Hi \\"you\\""
system Bee(c: C)

user U()

allow f1: A(), Bee(_: C)

const k = 2
var v: C = a

on system A() { v := b }
on system Bee(c: C) when c == a {
    if v == a {
        v := b
    } else if v == b {
        v := a
    } else {
        reset h
    }
}

reward { turn -1 }
"""


def test_comments_are_placed_by_position():
    src = """game g  // the game
// before the predicate
predicate P = {a, b}
f := P(a)
system A()
allow f: A()
on system A() {   // after the brace
    // before the statement
    P := b  // after the statement
    // at the end of the block
}
on system A() {
    P := a   # hash comment
}
user model {
    // about the response
    respond A() { say A() }
    otherwise { }
    // last in the model
}
// at the end of the file
"""
    out = fmt(src)
    assert out == """game g  // the game

// before the predicate
predicate P = {a, b}

f := P(a)

system A()

allow f: A()

on system A() {  // after the brace
    // before the statement
    P := b  // after the statement
    // at the end of the block
}
on system A() {
    P := a  # hash comment
}

user model {
    // about the response
    respond A() { say A() }
    otherwise { }
    // last in the model
}

// at the end of the file
"""
    assert fmt(out) == out


def test_a_choice_that_would_glue_to_the_next_keeps_its_braces():
    src = "game g\non start { choose { 0.5: { x := a } (0.1 + 0.15) * 2: y := b } }\n"
    out = fmt(src)
    assert "{ x := a }" in out
    assert parse_text(out).items == parse_text(src).items


def test_long_lines_break_under_their_first_element():
    out = fmt(ARM_TEXT)
    assert "predicate Gestures(status: {unfilled, filled, recognized, provided, corrected}," in out
    assert "                   score: Score)" in out
    assert "\n                   else if len(heard) == len(memory) then missing\n" in out
    assert all(len(line) <= 100 for line in out.splitlines() if "carries" in line)


def test_a_syntax_error_raises_a_diagnostic():
    with pytest.raises(RdslError) as e:
        format_text("game g\npredicate P = {a\n", "bad.rdl")
    assert e.value.diagnostics[0].code == "syntax"


# -------------------------------------------------------------------- CLI
def rdsl(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "rdsl.cli", "fmt", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd or ROOT)


MESSY = "game g\npredicate P={a,b}   // c\nf:=P(a)&P(b)\n"
TIDY = "game g\n\npredicate P = {a, b}  // c\n\nf := P(a) ∧ P(b)\n"


def test_cli_prints_the_canonical_text(tmp_path):
    a = tmp_path / "a.rdl"
    a.write_text(MESSY, encoding="utf-8")
    r = rdsl(a)
    assert r.returncode == 0 and r.stdout == TIDY and r.stderr == ""
    assert a.read_text(encoding="utf-8") == MESSY  # printing does not write


def test_cli_prints_several_files_with_headers(tmp_path):
    a, b = tmp_path / "a.rdl", tmp_path / "b.rdl"
    a.write_text(MESSY, encoding="utf-8")
    b.write_text(TIDY, encoding="utf-8")
    r = rdsl(a, b)
    assert r.returncode == 0
    assert r.stdout == f"==> {a} <==\n{TIDY}==> {b} <==\n{TIDY}"


def test_cli_check(tmp_path):
    a, b = tmp_path / "a.rdl", tmp_path / "b.rdl"
    a.write_text(MESSY, encoding="utf-8")
    b.write_text(TIDY, encoding="utf-8")
    r = rdsl("--check", b)
    assert (r.returncode, r.stdout, r.stderr) == (0, "", "")
    r = rdsl("--check", a, b)
    assert r.returncode == 1
    assert r.stderr == f"{a}: not formatted\n"
    assert a.read_text(encoding="utf-8") == MESSY
    # what it would change, as a unified diff that patch(1) applies: the result is the canonical text
    expected = "".join(difflib.unified_diff(MESSY.splitlines(keepends=True), TIDY.splitlines(keepends=True),
                                            fromfile=str(a), tofile=f"{a} (formatted)"))
    assert r.stdout == expected and r.stdout.startswith(f"--- {a}\n+++ {a} (formatted)\n@@")


def test_cli_check_passes_on_the_arm_game():
    r = rdsl("--check", "games/arm_imitation.rdl")
    assert (r.returncode, r.stdout, r.stderr) == (0, "", "")


def test_cli_write(tmp_path):
    a, b = tmp_path / "a.rdl", tmp_path / "b.rdl"
    a.write_text(MESSY, encoding="utf-8")
    b.write_text(TIDY, encoding="utf-8")
    a.chmod(0o640)
    before = b.stat().st_mtime_ns
    r = rdsl("--write", a, b)
    assert r.returncode == 0 and r.stdout == f"{a}: formatted\n"
    assert a.read_text(encoding="utf-8") == TIDY
    assert a.stat().st_mode & 0o777 == 0o640
    assert b.stat().st_mtime_ns == before  # a canonical file is left alone
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left
    assert rdsl("--check", a).returncode == 0


def test_cli_syntax_error_is_a_diagnostic_not_a_traceback(tmp_path):
    bad, good = tmp_path / "bad.rdl", tmp_path / "good.rdl"
    bad.write_text("game g\npredicate P = {a\n", encoding="utf-8")
    good.write_text(MESSY, encoding="utf-8")
    for flags in ((), ("--check",), ("--write",)):
        r = rdsl(*flags, bad, good)
        assert r.returncode == 1
        assert "Traceback" not in r.stderr
        assert f"{bad}:2:" in r.stderr and "error: unexpected end of file" in r.stderr
    assert bad.read_text(encoding="utf-8") == "game g\npredicate P = {a\n"
    assert good.read_text(encoding="utf-8") == TIDY  # the --write run still formatted the good file


def test_cli_missing_file_and_bad_encoding(tmp_path):
    r = rdsl(tmp_path / "nope.rdl")
    assert r.returncode == 1 and "cannot read" in r.stderr and "Traceback" not in r.stderr
    latin = tmp_path / "latin.rdl"
    latin.write_bytes(b"game g \"caf\xe9\"\n")
    r = rdsl(latin)
    assert r.returncode == 1 and "not UTF-8" in r.stderr and "Traceback" not in r.stderr


def test_cli_check_and_write_exclude_each_other(tmp_path):
    r = rdsl("--check", "--write", tmp_path / "a.rdl")
    assert r.returncode == 2


def test_fmt_json_reports_each_file(tmp_path):
    import json as _json

    ugly = tmp_path / "ugly.rdl"
    ugly.write_text("game g\npredicate P = {a, b}\nf1 := P(a) & P(a)\n")
    r = subprocess.run([sys.executable, "-m", "rdsl.cli", "fmt", "--check", "--json", str(ugly),
                        str(ROOT / "games" / "arm_imitation.rdl")], capture_output=True, text=True)
    assert r.returncode == 1
    doc = _json.loads(r.stdout)
    assert doc["ok"] is False
    assert [f["canonical"] for f in doc["files"]] == [False, True]


def test_sub_items_keep_their_order_and_their_comments():
    """User model, channel, belief and reward items print in the order written, so a comment
    between two of them stays between them."""
    src = """\
game g
predicate P = {a, b}
l01 := P(a)
l02 := P(b)
goal l02
system Go()
user Yes()
allow l01: Go()
user model {
    respond Go() { say Yes() }
    // the child mostly answers
    coherence 0.9
}
channel ears {
    carries Yes()
    // a noisy room
    error 0.2
}
reward {
    on system Go() -1
    // the cost of a turn
    turn -1
}
"""
    out = fmt(src)
    assert "    respond Go() { say Yes() }\n    // the child mostly answers\n    coherence 0.9\n" in out
    assert "    carries Yes()\n    // a noisy room\n    error 0.2\n" in out
    assert "    on system Go() -1\n    // the cost of a turn\n    turn -1\n" in out
    assert parse_text(out).items == parse_text(src).items
    assert fmt(out) == out


def test_cpt_rows_keyed_by_numbers_round_trip():
    """A row's key is a name or a number of a range (negative, decimal, beside a name); near(p) is a call."""
    text = ("belief b: N[..1] {\n"
            "    node X: N = uniform\n"
            "    node Y: N given X = near(0.7)\n"
            "    node Z: {lo, hi} given X, M = {\n"
            "        -1,  lo: 1 0\n"
            "        0.5 ,hi: 0.25 0.75\n"
            "        2,hi  :0 1\n"
            "    }\n"
            "}\n")
    out = fmt(text)
    assert "        -1, lo:  1 0\n        0.5, hi: 0.25 0.75\n        2, hi:   0 1\n" in out
    assert "near(0.7)" in out and fmt(out) == out
    rows = parse_text(out, "<test>").items[0].nodes[2].cpt.rows
    assert [r.parents for r in rows] == [(-1, "lo"), (0.5, "hi"), (2, "hi")]
    assert [type(k) for k in rows[0].parents] == [int, str]
