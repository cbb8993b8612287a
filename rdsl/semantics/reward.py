"""The reward pass: per-turn, goal, per-act and `becomes` amounts, each a number."""

from __future__ import annotations

from rdsl.semantics import ir as I
from rdsl.semantics.acts import match_acts
from rdsl.semantics.expressions import KIND_WORDS, StmtChecker
from rdsl.semantics.model import RewardSpec
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols
from rdsl.syntax import ast as A


def check_reward(symbols: Symbols, report: Report, stmts: StmtChecker) -> RewardSpec:
    decls = symbols.of(A.RewardDecl)
    for r in decls[1:]:
        report.error(r.span, "a second 'reward' block", f"the reward is already at {decls[0].span}", code="duplicate")
    if not decls:
        return RewardSpec(None, None, ())
    r = decls[0]
    acts = []
    for ra in r.acts:
        idx: list[int] = []
        for pat in ra.patterns:
            idx += match_acts(symbols, report, ra.side, pat, binding=False)[0]
        acts.append((ra.side, tuple(idx), _amount(report, stmts, ra.value)))
    becomes = []
    for b in r.becomes:
        cond = stmts.expr(b.condition, set())
        kind = stmts.kind(cond)
        if kind not in (None, "bool"):
            report.error(b.condition.span, f"a 'becomes' condition is true or false, not {KIND_WORDS[kind]}",
                         "compare it: x == value", code="type")
        becomes.append((cond, _amount(report, stmts, b.value)))
    return RewardSpec(
        _amount(report, stmts, r.turn) if r.turn is not None else None,
        _amount(report, stmts, r.goal) if r.goal is not None else None,
        tuple(acts),
        tuple(becomes),
    )


def _amount(report: Report, stmts: StmtChecker, e: A.Expr) -> I.Node:
    """A reward's value: a number in every branch of its `if`s and every operand of its arithmetic."""
    ir = stmts.expr(e, set())
    leaves = [ir]
    while leaves:
        x = leaves.pop()
        if isinstance(x, I.Cond):
            leaves += [x.then, x.orelse]
        elif isinstance(x, I.Neg):
            leaves.append(x.operand)
        elif isinstance(x, I.Binary) and x.operator in ("+", "-", "*", "/", "%"):
            leaves += [x.left, x.right]
        elif isinstance(x, I.Call) and x.fn in ("abs", "min", "max"):
            leaves += list(x.args)
        elif (kind := stmts.kind(x)) not in (None, "num"):
            report.error(e.span, f"a reward is a number, not {KIND_WORDS[kind]}", code="type")
            break
    return ir
