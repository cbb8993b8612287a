"""`baseline NAME { PATTERN [when COND] … }`: hand-written policies (docs/design/hierarchy.md, section 2.8).

At each decision the first line whose guard holds and whose pattern matches an allowed act gives the
act (the first it matches, in declaration order). A line's pattern matches system acts; its guard is a
truth value of what the robot knows (it reads no user variable: a baseline runs live too).
"""

from __future__ import annotations

from rdsl.semantics import ir as I
from rdsl.semantics.acts import match_acts
from rdsl.semantics.expressions import StmtChecker
from rdsl.semantics.model import BaselineSpec
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols, unique
from rdsl.source import Span
from rdsl.syntax import ast as A


def check_baselines(symbols: Symbols, report: Report, stmts: StmtChecker) -> tuple[BaselineSpec, ...]:
    seen: dict[str, Span] = {}
    out = []
    for b in symbols.of(A.BaselineDecl):
        if not unique(report, "baseline", seen, b.name, b.span):
            continue
        lines = tuple(_line(symbols, report, stmts, b, line) for line in b.lines)
        out.append(BaselineSpec(b.name, lines, b.span))
    return tuple(out)


def _line(symbols: Symbols, report: Report, stmts: StmtChecker, b: A.BaselineDecl,
          line: A.BaselineLine) -> tuple[tuple[int, ...], I.Node | None]:
    acts, _ = match_acts(symbols, report, "system", line.pattern, binding=False)
    if line.when is None:
        return tuple(acts), None
    when = stmts.expr(line.when, set())
    stmts.typed(f"a line's guard in baseline '{b.name}'", [(when, "bool", line.when.span)])
    private = {name for name, v in symbols.variables.items() if v.owner == "user"}
    for node in I.walk(when):
        if isinstance(node, I.Var) and node.name in private:
            report.error(node.span, f"baseline '{b.name}' reads '{node.name}', which only the simulated user knows",
                         "a baseline is a policy of the robot: it reads what the robot can know", code="user-only")
            break
    return tuple(acts), when
