"""Every diagnostic, one bad file each (tests/bad/*.rdl), and the CLI that renders them.

A fixture's first line says what it must give:

    // expect: [FILE:]LINE:COL: SEVERITY: MESSAGE-SUBSTRING

LINE:COL is the caret, 1-based, counting the header line; FILE (relative to the
fixture) is given when the diagnostic is in an imported file. A `// budget: N` line
compiles the fixture with a state budget of N. Files without an `expect` header (the
helpers under tests/bad/imports/) are not fixtures.

An `error` fixture must give exactly one error (warnings may come with it); a
`warning` fixture must give no error at all.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from rdsl.compiler.compile import compile_file
from rdsl.diagnostics import Diagnostic, DiagnosticCode, RdslError

ROOT = Path(__file__).resolve().parent.parent
BAD = ROOT / "tests" / "bad"
GAME = ROOT / "games" / "arm_imitation.rdl"
ARCHITECTURE = ROOT / "docs" / "architecture.md"
# the codes no fixture gives, each with why (docs/architecture.md's table says the same)
UNCOVERED = {
    "io": "a fixture is a file that is read; test_missing_root_file checks the code",
    "encoding": "a fixture's header is read as UTF-8; test_not_utf8 writes a file that is not",
    "network": "pgmpy's own check (--verify-networks) finds nothing the checker's have not",
    "state-space": "forms that need over 200,000 boxes to analyse: no small fixture does",
    "unbind": "a flag, not the text; test_unbind_names_no_field checks the code",
    "runtime": "a run-time error rendered as a diagnostic (tests/test_cli_runtime_errors.py), not found by checking",
    "internal": "the language server's report of a bug in rdsl",
}

EXPECT = re.compile(
    r"^//\s*expect:\s*(?:(?P<file>[^:\s]+\.rdl):)?(?P<line>\d+):(?P<col>\d+):\s*(?P<sev>error|warning):\s*(?P<msg>.+?)\s*$")
BUDGET = re.compile(r"^//\s*budget:\s*(\d+)\s*$", re.M)


def fixtures() -> list[Path]:
    return sorted(p for p in BAD.rglob("*.rdl") if p.read_text(encoding="utf-8").startswith("// expect:"))


def run(path: Path, **kw) -> list[Diagnostic]:
    """Every diagnostic for a file: the errors raised, or the warnings returned."""
    try:
        _, diags, _ = compile_file(path, **kw)
    except RdslError as e:
        return e.diagnostics
    return diags


def show(diags: list[Diagnostic]) -> str:
    return ("\n".join(f"  {d.span.file}:{d.span.line}:{d.span.column}: {d.severity}: {d.message}" for d in diags)
            or "  (none)")


def test_there_are_enough_fixtures():
    assert len(fixtures()) >= 40
    helpers = [p for p in (BAD / "imports").glob("*.rdl") if p not in fixtures()]
    assert helpers, "the import helpers are not fixtures"


def expected(path: Path) -> tuple[list[Diagnostic], list[Diagnostic], re.Match]:
    """A fixture's diagnostics, those of them its header expects, and the header."""
    text = path.read_text(encoding="utf-8")
    m = EXPECT.match(text.splitlines()[0])
    assert m, f"{path.name}: malformed expect header"
    budget = BUDGET.search(text)
    diags = run(path, **({"budget": int(budget.group(1))} if budget else {}))
    where = (path.parent / m["file"]).resolve() if m["file"] else path.resolve()
    line, col, sev, msg = int(m["line"]), int(m["col"]), m["sev"], m["msg"]
    hits = [d for d in diags
            if d.severity == sev and d.span.line == line and d.span.column == col and msg in d.message
            and Path(d.span.file).resolve() == where]
    return diags, hits, m


@pytest.mark.parametrize("path", fixtures(), ids=lambda p: p.stem)
def test_bad_file(path: Path):
    diags, hits, m = expected(path)
    line, col, sev, msg = int(m["line"]), int(m["col"]), m["sev"], m["msg"]
    assert hits, f"{path.name}: no {sev} at {line}:{col} containing {msg!r}; got\n{show(diags)}"
    errors = [d for d in diags if d.is_error]
    if sev == "error":
        assert len(errors) == 1, f"{path.name}: one error expected, got\n{show(errors)}"
    else:
        assert not errors, f"{path.name}: a warning fixture must compile; got\n{show(errors)}"
    for d in diags:  # every diagnostic points somewhere real, and has a code of the enumeration
        assert d.span.file and d.span.line >= 1 and d.span.column >= 1, d
        assert type(d.code) is DiagnosticCode, d


def test_not_utf8(tmp_path: Path):
    path = tmp_path / "latin1.rdl"
    path.write_bytes(b"game latin1\n// caf\xe9 au lait\npredicate A = {a}\n")
    diags = run(path)
    assert [(d.severity, d.span.line, d.span.column) for d in diags] == [("error", 2, 7)]
    assert "not UTF-8" in diags[0].message and "0xe9" in diags[0].message
    assert diags[0].code == "encoding"


def test_not_utf8_in_an_import(tmp_path: Path):
    (tmp_path / "lib.rdl").write_bytes(b"domain D = {\xff}\n")
    (tmp_path / "main.rdl").write_text('import "lib.rdl"\n', encoding="utf-8")
    diags = run(tmp_path / "main.rdl")
    assert len(diags) == 1 and "not UTF-8" in diags[0].message
    assert Path(diags[0].span.file).resolve() == (tmp_path / "lib.rdl").resolve()
    assert (diags[0].span.line, diags[0].span.column) == (1, 13)


def test_utf8_byte_order_mark_is_accepted(tmp_path: Path):
    path = tmp_path / "bom.rdl"
    path.write_bytes(b"\xef\xbb\xbf" + (BAD / "act_allowed_nowhere.rdl").read_bytes())
    diags = run(path)
    assert [d.severity for d in diags] == ["warning"] and (diags[0].span.line, diags[0].span.column) == (11, 1)


def test_missing_root_file(tmp_path: Path):
    diags = run(tmp_path / "nothing.rdl")
    assert len(diags) == 1 and diags[0].is_error and "cannot read" in diags[0].message
    assert diags[0].code == "io"


def test_unbind_names_no_field():
    diags = run(GAME, unbind=("Nope.x",))
    assert [d.code for d in diags if d.is_error] == ["unbind"], show(diags)
    assert "--unbind: the game has no field 'Nope.x'" in diags[-1].message


# ------------------------------------------------------------------ the codes
def test_every_code_a_fixture_expects_is_a_member_and_every_member_is_given():
    given: dict[str, list[str]] = {}
    for path in fixtures():
        _, hits, _ = expected(path)
        for d in hits:
            assert type(d.code) is DiagnosticCode, (path.name, d)
            given.setdefault(d.code.value, []).append(path.name)
    members = {c.value for c in DiagnosticCode}
    assert set(UNCOVERED) <= members, set(UNCOVERED) - members
    missing = members - set(given) - set(UNCOVERED)
    assert not missing, f"no fixture gives {sorted(missing)}: add one, or list the code in UNCOVERED with why"
    stale = set(UNCOVERED) & set(given)
    assert not stale, f"{sorted(stale)} are listed as uncovered but fixtures give them: {[given[c] for c in stale]}"


def test_a_diagnostic_refuses_a_code_that_is_no_member():
    assert Diagnostic("error", "x", code="limit").code is DiagnosticCode.LIMIT  # the plain string is normalised
    assert Diagnostic("error", "x", code=DiagnosticCode.SYNTAX).code == "syntax"
    for bad in ("bogus", "", "Limit"):
        with pytest.raises(ValueError, match="a diagnostic's code must be a DiagnosticCode"):
            Diagnostic("error", "x", code=bad)
    with pytest.raises(ValueError):
        Diagnostic("error", "no code given")
    doc = Diagnostic("warning", "x", code="shadowed").to_json()
    assert doc["code"] == "shadowed" and type(doc["code"]) is str


def test_the_table_of_codes_in_the_docs_is_the_enumeration():
    text = ARCHITECTURE.read_text(encoding="utf-8")
    section = text.split("## Diagnostic codes", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `([a-z-]+)`", section, re.M)
    assert sorted(rows) == sorted(c.value for c in DiagnosticCode) and len(rows) == len(set(rows))
    for code in UNCOVERED:  # the table says which no fixture gives
        row = next(line for line in section.splitlines() if line.startswith(f"| `{code}`"))
        assert "no fixture" in row, row


def test_flagship_game_compiles():
    diags = run(GAME)
    assert not [d for d in diags if d.is_error], show(diags)


# ------------------------------------------------------------------ the real CLI
def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rdsl.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, encoding="utf-8", timeout=120)


def test_hints_point_where_they_should():
    """A target that matches several acts is told of others than the row's own act (which would be 'confused
    with itself'); a line given twice is told where the first is."""
    (d,) = [d for d in run(BAD / "channel_confusion_target_many.rdl") if d.is_error]
    assert d.hint == "write each act with its own probability, such as Utter(bye) 0.1, Utter(yo) 0.1"
    (d,) = [d for d in run(BAD / "channel_miss_twice.rdl") if d.is_error]
    assert d.code == "duplicate" and d.span.line == 23 and d.hint.endswith("channel_miss_twice.rdl:22:5: keep one")


def test_cli_renders_diagnostics(tmp_path: Path):
    cases = [
        # (fixture, the quoted source line, caret column, caret width, hint)
        ("unknown_predicate.rdl", "l02 := Asked(yes) ∧ Anwser(none)", 21, 6, "did you mean 'Answer'?"),
        ("unknown_system_act.rdl", "allow l01: Aks()", 12, 5, "did you mean 'Ask'?"),
        ("syntax_unexpected_token.rdl", "l02 := Asked(yes) ∧ ∧ Answer(none)", 21, 1, "expected '(', a name"),
        ("unknown_learning_setting.rdl", "    gama 0.9", 5, 8, "did you mean 'gamma'?"),
    ]
    for name, source, col, width, hint in cases:
        rel = f"tests/bad/{name}"
        m = EXPECT.match((BAD / name).read_text(encoding="utf-8").splitlines()[0])
        r = cli("check", rel)
        assert r.returncode == 1, (name, r.stdout, r.stderr)
        assert "Traceback" not in r.stderr, r.stderr
        lines = r.stderr.splitlines()
        head = f"{rel}:{m['line']}:{m['col']}: error: "
        i = next((k for k, s in enumerate(lines) if s.startswith(head)), None)
        assert i is not None, (head, r.stderr)
        assert m["msg"] in lines[i]
        assert lines[i + 1] == "    " + source, r.stderr
        assert lines[i + 2] == "    " + " " * (col - 1) + "^" * width, r.stderr
        assert lines[i + 3] == f"    hint: {hint}", r.stderr

    bad = tmp_path / "latin1.rdl"
    bad.write_bytes(b"game x\npredicate A = {caf\xe9}\n")
    r = cli("check", str(bad))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert f"{bad}:2:19: error: the file is not UTF-8 text (byte 0xe9)" in r.stderr

    r = cli("check", "games/arm_imitation.rdl")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert "games/arm_imitation.rdl: ok" in r.stdout
