"""Act patterns (`Ask(x)`, `Say(_: Mood)`, `_`): the acts of the symbol table they match."""

from __future__ import annotations

from typing import Any

from rdsl.diagnostics import suggest
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols
from rdsl.syntax import ast as A

Binding = tuple[tuple[str, Any], ...]  # what a pattern's variables bind, for one act


def match_acts(symbols: Symbols, report: Report, side: str, pattern: A.ActPattern,
               binding: bool) -> tuple[list[int], list[Binding]]:
    """Indices of the acts a pattern matches and, for each, the values its variables bind."""
    acts = symbols.acts[side]
    if pattern.name == A.ANY_ACT:
        if not acts:
            report.error(pattern.span, f"'_' matches every {side} act, and the game declares none", code="unknown-act")
        return list(range(len(acts))), [() for _ in acts]
    same_name = [i for i, a in enumerate(acts) if a.name == pattern.name]
    if not same_name:
        names = sorted({a.label for a in acts} | {a.name for a in acts})
        report.error(pattern.span, f"unknown {side} act '{pattern.name}'", suggest(pattern.name, names),
                     code="unknown-act")
        return [], []
    constants = {v for i in same_name for v in acts[i].args}
    matched, binds = [], []
    for i in same_name:
        env = _bind(symbols, report, pattern, acts[i].args, constants, binding)
        if env is not None:
            matched.append(i)
            binds.append(env)
    if not matched:
        labels = [acts[i].label for i in same_name]
        text = pattern_text(pattern)
        report.error(pattern.span, f"no {side} act matches '{text}'",
                     suggest(text, labels) or f"the {side} acts named {pattern.name} are {', '.join(labels)}",
                     code="unknown-act")
    return matched, binds


def _bind(symbols: Symbols, report: Report, pattern: A.ActPattern, args: tuple[Any, ...], constants: set[Any],
          binding: bool) -> Binding | None:
    """What the pattern binds for an act with these arguments, or None if it does not match it."""
    if len(args) != len(pattern.args):
        return None
    env: list[tuple[str, Any]] = []
    ok = True
    for arg, value in zip(pattern.args, args):
        if isinstance(arg, A.PatName):
            if arg.name in constants or not binding:
                ok = ok and arg.name == str(value)
            else:
                env.append((arg.name, value))
        elif isinstance(arg, (A.PatAny, A.PatTyped)):
            if arg.domain is not None:
                dom = symbols.domains.named(report, arg.domain.name, arg.domain.span)
                ok = ok and dom is not None and dom.contains(value)
            if isinstance(arg, A.PatTyped):
                env.append((arg.name, value))
    return tuple(env) if ok else None


def matched(symbols: Symbols, report: Report, side: str,
            patterns: tuple[A.ActPattern, ...]) -> tuple[list[int], list[Binding]]:
    """The acts a rule's patterns match, in order, and what each binds."""
    acts: list[int] = []
    binds: list[Binding] = []
    for pat in patterns:
        a, b = match_acts(symbols, report, side, pat, binding=True)
        acts += a
        binds += b
    return acts, binds


def pattern_text(p: A.ActPattern) -> str:
    """A pattern as the game writes it."""
    if p.name == A.ANY_ACT:
        return "_"

    def one(a: A.PatternArg) -> str:
        if isinstance(a, A.PatName):
            return a.name
        if isinstance(a, A.PatTyped):
            return f"{a.name}: {a.domain.name}"
        return "_" if a.domain is None else f"_: {a.domain.name}"

    return f"{p.name}({', '.join(one(a) for a in p.args)})"
