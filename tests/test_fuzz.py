"""Fuzzing the front end: whatever the input, the compiler succeeds or raises RdslError.

Random text and bytes, random mutations of the flagship game, and pathological nesting
and numbers go through `load_program` + `compile_program`. Any exception other than
RdslError, or a diagnostic without a file and line, is a bug. Bounded for CI (derandomized,
a fixed number of examples); run with `-s` to see how many inputs were tried.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rdsl.compiler.compile import compile_program
from rdsl.diagnostics import RdslError, render
from rdsl.syntax.parser import decode_source, load_program

ROOT = Path(__file__).resolve().parent.parent
GAME_PATH = ROOT / "games" / "arm_imitation.rdl"
GAME = GAME_PATH.read_text(encoding="utf-8")
LINES = GAME.splitlines(keepends=True)
TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*|\d+(?:\.\d+)?|\"[^\"\n]*\"|:=|==|!=|<=|>=|\.\.|\S")
TOKENS = sorted(set(TOKEN.findall(GAME)))
BUDGET = 1_000_000  # the flagship game has far fewer states; mutants stay cheap

COUNT = {"inputs": 0, "ok": 0, "rejected": 0}
START: list[float] = []  # when the first input was tried


def check(text: str | None = None, data: bytes | None = None) -> None:
    """Compile one input; only success or a well-formed RdslError may come out."""
    START[:] = START or [time.perf_counter()]
    COUNT["inputs"] += 1
    program = None
    try:
        if data is not None:
            text = decode_source(data, str(GAME_PATH))
        # The flagship game's path: a mutant that imports resolves against games/ (no file there is imported).
        program = load_program(GAME_PATH, text=text)
        compile_program(program, budget=BUDGET)
        COUNT["ok"] += 1
    except RdslError as e:
        COUNT["rejected"] += 1
        assert e.diagnostics and any(d.is_error for d in e.diagnostics)
        sources = getattr(e, "sources", None) or (program.sources if program else None)
        for d in e.diagnostics:
            assert d.span.file, d
            assert d.span.line >= 0 and d.span.column >= 0, d
            assert d.message
            render(d, sources)  # rendering a diagnostic never fails either


FAST = settings(max_examples=400, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SLOW = settings(FAST, max_examples=600)


# ------------------------------------------------------------- (a) random input
@FAST
@given(st.text(max_size=400))
def test_random_unicode(text):
    check(text)


@FAST
@given(st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126) | st.sampled_from("\n\t∧∨¬"), max_size=400))
def test_random_printable(text):
    check(text)


@FAST
@given(st.binary(max_size=400))
def test_random_bytes(data):
    check(data=data)


@FAST
@given(st.lists(st.sampled_from(TOKENS), max_size=80))
def test_random_token_soup(tokens):
    check(" ".join(tokens))


# --------------------------------------------------------- (b) mutations of the game
# The constructs the flagship game does not use (tables, `in`, `_`, `becomes`), mutated the same way.
NEWER = [ROOT / "tests" / "fixtures" / "tables.rdl", ROOT / "tests" / "fixtures" / "any_act.rdl",
         ROOT / "tests" / "games" / "becomes.rdl"]
NEWER_LINES = [p.read_text(encoding="utf-8").splitlines(keepends=True) for p in NEWER]


@st.composite
def mutant(draw, base: list[str] | None = None) -> str:
    lines = list(base if base is not None else LINES)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["delete line", "duplicate line", "swap lines", "delete chars",
                                   "insert chars", "replace token", "insert token"]))
        i = draw(st.integers(0, len(lines) - 1))
        line = lines[i]
        if op == "delete line":
            del lines[i]
        elif op == "duplicate line":
            lines.insert(draw(st.integers(0, len(lines))), line)
        elif op == "swap lines":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "delete chars":
            a = draw(st.integers(0, len(line)))
            lines[i] = line[:a] + line[a + draw(st.integers(1, 8)):]
        elif op == "insert chars":
            a = draw(st.integers(0, len(line)))
            chars = st.text(alphabet=st.sampled_from(GAME), min_size=1, max_size=4) | st.text(min_size=1, max_size=2)
            lines[i] = line[:a] + draw(chars) + line[a:]
        else:
            spans = [m.span() for m in TOKEN.finditer(line)]
            if not spans:
                continue
            a, b = draw(st.sampled_from(spans))
            new = draw(st.sampled_from(TOKENS))
            lines[i] = line[:a] + new + line[b:] if op == "replace token" else line[:a] + new + " " + line[a:]
        if not lines:
            break
    return "".join(lines)


@SLOW
@given(mutant())
def test_mutated_game(text):
    check(text)


@settings(FAST, max_examples=150)
@given(st.sampled_from(NEWER_LINES).flatmap(lambda base: mutant(base)))
def test_mutated_newer_constructs(text):
    check(text)


def test_the_game_itself_compiles():
    before = COUNT["ok"]
    check(GAME)
    assert COUNT["ok"] == before + 1


# ------------------------------------------------------------- (c) pathological input
def _with(old: str, new: str) -> str:
    assert GAME.count(old) == 1
    return GAME.replace(old, new)


PATHOLOGICAL = {
    "form nested 5000 deep": _with("l01 := GameInstructions(unprovided)",
                                   "l01 := " + "(" * 5000 + "GameInstructions(unprovided)" + ")" * 5000),
    "form nested 5000 deep, unclosed": _with("l01 := GameInstructions(unprovided)",
                                             "l01 := " + "(" * 5000 + "GameInstructions(unprovided)"),
    "number in a form": GAME + "\nx := ((((1))))\n",
    "expression nested 5000 deep": GAME + "\non turn { points := " + "(" * 5000 + "1" + ")" * 5000 + " }\n",
    "5000 minus signs": GAME + "\non turn { points := " + "-" * 5000 + "1 }\n",
    "5000 nots": GAME + "\non turn when " + "not " * 5000 + "Turn == user { points := 1 }\n",
    "ifs nested 3000 deep": GAME + "\non turn { " + "if Turn == user { " * 3000 + "}" * 3000 + " }\n",
    "lists nested 5000 deep": GAME + "\nconst z = " + "[" * 5000 + "]" * 5000 + "\n",
    "a sum of 20000 terms": GAME + "\nconst z = " + " + ".join(["1"] * 20000) + "\n",
    "a rule sum of 3000 terms": GAME + "\non turn { points := " + " + ".join(["points"] * 3000) + " }\n",
    "a conjunction of 3000 literals": GAME + "\nl99 := " + " ∧ ".join(["TimeOut(no)"] * 3000) + "\n",
    "a disjunction of 3000 forms": GAME + "\nl99 := " + " ∨ ".join(["l01"] * 3000) + "\n",
    "an if-chain of 2000": GAME + "\non turn { points := " + "if Turn == user then 1 else " * 2000 + "0 }\n",
    "a 5000-digit integer": GAME + "\nconst big = 1" + "0" * 5000 + "\n",
    "a 5000-digit range": GAME + "\ndomain Huge = 0 .. 1" + "0" * 5000 + "\n",
    "a 5000-digit decimal": GAME + "\nconst big = 1" + "0" * 5000 + ".5\n",
    "a 99-digit range": GAME + "\ndomain Huge = 0 .. 1" + "0" * 98 + "\n",
    "a 99-digit decimal range": GAME + "\ndomain Huge = 0.5 .. 1" + "0" * 97 + ".5 step 0.5\n",
    "a 99-digit sequence length": GAME + "\ndomain Huge = Movement[..1" + "0" * 98 + "]\n",
    "a 99-digit coherence": _with("coherence 0.9", "coherence 1" + "0" * 98 + ".0"),
    "a 99-digit initial value": GAME + "\nvar huge: Points = 1" + "0" * 98 + "\n",
    "a 99-digit constant product": GAME + "\nconst a = 1" + "0" * 98 + ".0 * 1" + "0" * 98 + ".0 * 1" + "0" * 98
                                   + ".0 * 1" + "0" * 98 + ".0\n",
    "an overflowing constant": GAME + "\nconst a = 1" + "0" * 98 + " * 1" + "0" * 98
                               + "\nconst b = a * a * a * a / 3.0\n",
    "constant plus zero": GAME + "\nconst zero = 0\nconst one = 1 + zero\n",
    "division by zero": GAME + "\nconst z = 1 / 0\n",
    "a tiny step": GAME + "\ndomain Fine = 0 .. 1 step 0." + "0" * 98 + "1\n",
    "a 99-digit choose weight": _with("0.95: say Confirm", "1" + "0" * 98 + ": say Confirm"),
    "a 99-digit CPT entry": _with("[0.04, 0.24, 0.24, 0.24, 0.24]", "[1" + "0" * 98 + ", 0.24, 0.24, 0.24, 0.24]"),
    "a 99-digit slots": _with("    start if LastGesture", "    slots 1" + "0" * 98 + "\n    start if LastGesture"),
    "a 99-digit learning setting": _with("dialogues 10000", "dialogues 1" + "0" * 98),
    "a long name": GAME + "\nvar " + "v" * 100_000 + ": Points = 0\n",
    "a long string": _with('"Okay, my turn."', '"' + "x" * 100_000 + '"'),
    "a long comment": GAME + "\n// " + "x" * 100_000 + "\n",
    "10000 blank lines": "\n" * 10_000 + GAME,
    "10000 empty blocks": GAME + "\n" + "on turn { }\n" * 10_000,
    "only a BOM": "\ufeff",
    "a BOM before the game": "\ufeff" + GAME,
    "NUL bytes": GAME.replace("\n", "\n\0", 3),
    "CRLF line ends": GAME.replace("\n", "\r\n"),
    "CR line ends": GAME.replace("\n", "\r"),
    "a form sequence over 64": GAME + "\ndomain Long = Movement[..65]\n",
    "a template reaching out": _with('"Okay, my turn."', "\"{{ ''.__class__.__mro__[1].__subclasses__() }}\""),
    "a template loop": _with('"Okay, my turn."', '"{% for x in points %}{{ x }}{% endfor %}"'),
    "a template include": _with('"Okay, my turn."', '"{% include \'/etc/passwd\' %}"'),
    "an import of itself": 'import "arm_imitation.rdl"\n' + GAME,
    "an import of a directory": 'import "."\n' + GAME,
    "an import of nothing": 'import ""\n' + GAME,
    "empty": "",
}


@pytest.mark.parametrize("text", PATHOLOGICAL.values(), ids=PATHOLOGICAL.keys())
def test_pathological(text):
    check(text)


@pytest.mark.parametrize("data", [b"\xff\xfe\x00g\x00a\x00m\x00e", b"game x\n\xc3", b"\xed\xa0\x80", b"\x00" * 1000],
                         ids=["utf-16", "truncated utf-8", "surrogate", "NULs"])
def test_pathological_bytes(data):
    check(data=data)


def test_zz_report():
    """Last in the file: how much was tried (visible with -s)."""
    took = time.perf_counter() - START[0]
    print(f"\nfuzz: {COUNT['inputs']} inputs tried ({COUNT['ok']} compiled, {COUNT['rejected']} rejected "
          f"with diagnostics) in {took:.1f} s")
    assert COUNT["inputs"] > 0
