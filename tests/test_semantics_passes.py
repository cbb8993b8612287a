"""The semantic checker is passes over a frozen symbol table (docs/architecture.md, section 2).

The modules of rdsl/semantics import one another without a circle, counting every form of import
(`tests/test_layers.py`'s `imports`: in a function, under `TYPE_CHECKING`, relative, by importlib), and
the passes read a symbol table that cannot be changed.
"""

import dataclasses
from pathlib import Path

import pytest
from test_layers import imports

from rdsl.semantics.check import check_program
from rdsl.semantics.declarations import declare
from rdsl.semantics.report import Report
from rdsl.source import NOWHERE
from rdsl.syntax.parser import load_program

SEMANTICS = Path(__file__).resolve().parent.parent / "rdsl" / "semantics"
PACKAGE = "rdsl.semantics"


def graph(sources: dict[str, str]) -> dict[str, set[str]]:
    """Module -> the modules of the package it imports (`from rdsl.semantics import ir` imports rdsl.semantics.ir)."""
    out = {}
    for module, text in sources.items():
        found = imports(text, module, module == PACKAGE)
        out[module] = {m for m in found if m in sources and m != module}
    return out


def cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """A circle of imports (its modules, the first repeated at the end), or None."""
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for n in sorted(edges[m]):
            if state.get(n) == 1:
                return path[path.index(n):] + [n]
            if n not in state and (found := visit(n)):
                return found
        path.pop()
        state[m] = 2
        return None

    for m in sorted(edges):
        if m not in state and (found := visit(m)):
            return found
    return None


def sources() -> dict[str, str]:
    out = {}
    for p in sorted(SEMANTICS.glob("*.py")):
        name = PACKAGE if p.name == "__init__.py" else f"{PACKAGE}.{p.stem}"
        out[name] = p.read_text(encoding="utf-8")
    return out


def test_the_semantics_modules_import_without_a_circle():
    found = cycle(graph(sources()))
    assert found is None, "an import circle in rdsl/semantics: " + " -> ".join(found or [])


# the circle the checker had before it was passes: beliefs.py imported check.py under TYPE_CHECKING
OLD_BELIEFS = '''
from typing import TYPE_CHECKING
from rdsl.semantics.expressions import eval_const
if TYPE_CHECKING:
    from rdsl.semantics.check import Checker
'''


def test_the_cycle_test_sees_a_circle_under_type_checking():
    planted = sources() | {f"{PACKAGE}.beliefs": OLD_BELIEFS}
    found = cycle(graph(planted))
    assert found is not None and f"{PACKAGE}.check" in found and f"{PACKAGE}.beliefs" in found


def test_the_cycle_test_sees_a_relative_import_in_a_function():
    planted = sources() | {f"{PACKAGE}.ir": "def f():\n    from . import check\n"}
    assert cycle(graph(planted)) is not None


def test_only_the_driver_imports_the_driver():
    importers = [m for m, ns in graph(sources()).items() if f"{PACKAGE}.check" in ns]
    assert importers == []


GAME = """
domain Mood = {happy, sad}
predicate Asked = {no, yes}
const limit = 3
const score: Mood -> {low, high} = {happy: high, sad: low}
var count: 0 .. 9 = 0
system Ask() "How are you?"
user Say(m: Mood) "{{ m }}"
channel speech {
    error 0.1
    carries Say(_)
}
Start := Asked(no)
Done := Asked(yes)
allow Start: Ask()
goal Done
on user Say(_) { Asked := yes }
"""


def test_the_symbol_table_is_frozen():
    program = load_program("t.rdl", text=GAME)
    symbols = declare(program, Report())
    assert dict(symbols.consts) == {"limit": 3}
    with pytest.raises(dataclasses.FrozenInstanceError):
        symbols.consts = {}  # type: ignore[misc]
    for mapping in (symbols.domains, symbols.predicates, symbols.consts, symbols.tables, symbols.variables,
                    symbols.acts):
        with pytest.raises(TypeError):
            mapping["x"] = None  # type: ignore[index]
    assert isinstance(symbols.fields, tuple) and isinstance(symbols.acts["user"], tuple)
    assert [a.label for a in symbols.acts["user"]] == ["Say(happy)", "Say(sad)"]


def test_every_diagnostic_of_the_checker_has_a_code():
    report = Report()
    with pytest.raises(TypeError):
        report.error(NOWHERE, "a message")  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        report.warning(NOWHERE, "a message", None, "limit")  # type: ignore[misc]
    report.error(NOWHERE, "a message", code="limit")
    assert [str(d.code) for d in report.diagnostics] == ["limit"] and report.has_errors


def test_check_program_runs_the_passes():
    model, warnings = check_program(load_program("t.rdl", text=GAME))
    assert [f.name for f in model.forms] == ["Start", "Done"] and model.goal == 1
    assert model.channels[0].carries == (0, 1) and warnings == []
