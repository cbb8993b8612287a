"""A game's outcomes: `outcome NAME: DOMAIN = EXPR`, what it reports to the game that invokes it.

Each is evaluated in the game's final context when its dialogue ends, in declaration order (the
invoker reads it as `G.NAME`, docs/design/hierarchy.md, sections 2.3 and 2.6). Its domain is an
enumeration or a range, so its value crosses between games as one number; its value is the robot's
side of the game (it may not read what only the simulated user knows); a constant value is checked
against the domain now, any other when the dialogue ends, as an assignment's is.
"""

from __future__ import annotations

from rdsl.semantics import domains as D
from rdsl.semantics import ir as I
from rdsl.semantics.expressions import Scope, StmtChecker
from rdsl.semantics.interface import BUILTIN_OUTCOMES
from rdsl.semantics.model import OutcomeSpec
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols
from rdsl.source import Span
from rdsl.syntax import ast as A


def check_outcomes(symbols: Symbols, report: Report, stmts: StmtChecker) -> tuple[OutcomeSpec, ...]:
    """The outcomes, checked and lowered, in declaration order (one with an error is left out)."""
    decls: list[A.OutcomeDecl] = symbols.of(A.OutcomeDecl)
    if not decls:
        return ()
    domains = {d.name: symbols.domains.lower(report, d.domain, _label(d)) for d in decls}
    checker = _checker(symbols, report, stmts, [dom for dom in domains.values() if dom is not None])
    seen: dict[str, Span] = {}
    out: list[OutcomeSpec] = []
    for d in decls:
        spec = _outcome(symbols, report, checker, d, domains[d.name], seen)
        if spec is not None:
            out.append(spec)
    return tuple(out)


def _label(d: A.OutcomeDecl) -> str:
    return d.domain.name if isinstance(d.domain, A.DomainRef) else d.name


def _checker(symbols: Symbols, report: Report, stmts: StmtChecker, domains: list[D.Domain]) -> StmtChecker:
    """An expression checker that also knows the values of the outcomes' own domains (`{no, yes}` written in
    place), as an assignment's value knows those of the variable it is assigned to."""
    scope = Scope(symbols)
    for dom in domains:
        if isinstance(dom, D.EnumDomain):
            scope.symbols.update(dom.values)
    return StmtChecker(symbols, report, scope, stmts.forms)


def _outcome(symbols: Symbols, report: Report, checker: StmtChecker, d: A.OutcomeDecl, dom: D.Domain | None,
             seen: dict[str, Span]) -> OutcomeSpec | None:
    if d.name in seen:
        report.error(d.span, f"duplicate outcome '{d.name}'", f"first defined at {seen[d.name]}", code="duplicate")
        return None
    seen[d.name] = d.span
    if d.name in BUILTIN_OUTCOMES:
        report.error(d.span, f"'{d.name}' is an outcome every game has: the game that invokes it reads "
                             f"'G.{d.name}'", "give this outcome another name", code="duplicate")
        return None
    if dom is None:
        return None
    if isinstance(dom, D.SeqDomain):
        at = d.domain.span if d.domain.span != A.NOWHERE else d.span
        report.error(at, f"an outcome is a value of an enumeration or a range, not a sequence ('{d.name}')",
                     "its value crosses to the invoking game as one number", code="domain")
        return None
    before = len(report.diagnostics)
    value = checker._value(d.value, set(), dom, f"the outcome '{d.name}'")
    checker.expect(value, dom, d.value.span, f"the outcome '{d.name}'")
    if _reads_user(symbols, report, d, value) or any(x.is_error for x in report.diagnostics[before:]):
        return None
    return OutcomeSpec(d.name, dom, value, d.span)


def _reads_user(symbols: Symbols, report: Report, d: A.OutcomeDecl, value: I.Node) -> bool:
    """Report each read of what only the simulated user knows: an outcome is what the game itself knows."""
    private = {name for name, v in symbols.variables.items() if v.owner == "user"}
    found = False
    for node in I.walk(value):
        if isinstance(node, I.Var) and node.name in private:
            report.error(node.span, f"the outcome '{d.name}' reads '{node.name}', which only the simulated user "
                                    "knows", "an outcome reports what the robot's side of the game knows when it ends",
                         code="user-only")
            found = True
    return found
