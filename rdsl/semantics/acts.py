"""Act patterns (`Ask(x)`, `Say(_: Mood)`, `Say(5)`, `_`): the acts of the symbol table they match."""

from __future__ import annotations

from typing import Any

from rdsl.diagnostics import suggest
from rdsl.semantics import domains as D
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
        _no_match(symbols, report, side, pattern, [acts[i].label for i in same_name])
    return matched, binds


def _no_match(symbols: Symbols, report: Report, side: str, pattern: A.ActPattern, labels: list[str]) -> None:
    """Why no act of the pattern's name matches it: its number, its arity, or (in general) which acts there are."""
    decls = [d for d in symbols.of(A.ActDecl) if d.side == side and d.name == pattern.name]
    arities = sorted({len(d.params) for d in decls})
    if arities and len(pattern.args) not in arities:
        counts = " or ".join(str(n) for n in arities)
        report.error(pattern.span, f"the {side} act {pattern.name} takes {counts} argument"
                     f"{'' if arities == [1] else 's'}; '{pattern_text(pattern)}' gives {len(pattern.args)}",
                     f"the {side} acts named {pattern.name} are {_some(labels)}", code="unknown-act")
        return
    for k, arg in enumerate(pattern.args):
        value = _number(symbols, arg, _constants(symbols, side, pattern.name))
        if value is None:
            continue
        why = [_misfit(symbols, d, k, value) for d in decls if len(d.params) == len(pattern.args)]
        if why and all(why):
            report.error(arg.span, why[0], f"the {side} acts named {pattern.name} are {_some(labels)}",
                         code="out-of-domain")
            return
    text = pattern_text(pattern)
    report.error(pattern.span, f"no {side} act matches '{text}'",
                 suggest(text, labels) or f"the {side} acts named {pattern.name} are {_some(labels)}",
                 code="unknown-act")


def _some(labels: list[str]) -> str:
    return ", ".join(labels) if len(labels) <= 8 else f"{', '.join(labels[:3])}, …, {labels[-1]}"


def _misfit(symbols: Symbols, decl: A.ActDecl, k: int, value: int | float) -> str:
    """Why a number cannot be argument k of this declaration's acts ('' if it can)."""
    param = decl.params[k]
    if isinstance(param, A.ParamConst):
        return f"the act {decl.name}({', '.join(_param(p) for p in decl.params)}) has the constant '{param.value}' " \
               f"there, not a number"
    dom = symbols.domains.resolved.get(param.domain.name)
    if isinstance(dom, D.RangeDomain):
        where = "falls between the steps of" if dom.low <= value <= dom.high else "is outside"
        return "" if dom.contains(value) else \
            f"{show_number(value)} {where} {dom.name} ({dom.describe()}), the range of {decl.name}'s '{param.name}'"
    if isinstance(dom, D.EnumDomain):
        return f"{decl.name}'s '{param.name}' is a value of {dom.name} ({', '.join(dom.values)}), not a number"
    if dom is None:
        return ""
    return f"{decl.name}'s '{param.name}' is a value of {dom.name}, not a number"


def _param(p: A.ParamConst | A.ParamTyped) -> str:
    return p.value if isinstance(p, A.ParamConst) else f"{p.name}: {p.domain.name}"


def show_number(v: int | float) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _constants(symbols: Symbols, side: str, name: str) -> set[Any]:
    return {v for a in symbols.acts[side] if a.name == name for v in a.args}


def _number(symbols: Symbols, arg: A.PatternArg, constants: set[Any]) -> int | float | None:
    """The number a pattern argument stands for: a number written, or the name of a numeric const."""
    if isinstance(arg, A.PatNumber):
        return arg.value
    if isinstance(arg, A.PatName) and arg.name not in constants:
        value = symbols.consts.get(arg.name)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return value
    return None


def same_number(a: Any, b: int | float) -> bool:
    """An act's argument is this number: `4` and `4.0` alike, and a decimal range's rounding forgiven."""
    return isinstance(a, (int, float)) and not isinstance(a, bool) and abs(a - b) <= 1e-9 * max(1.0, abs(b))


def _bind(symbols: Symbols, report: Report, pattern: A.ActPattern, args: tuple[Any, ...], constants: set[Any],
          binding: bool) -> Binding | None:
    """What the pattern binds for an act with these arguments, or None if it does not match it."""
    if len(args) != len(pattern.args):
        return None
    env: list[tuple[str, Any]] = []
    ok = True
    for arg, value in zip(pattern.args, args):
        number = _number(symbols, arg, constants)
        if number is not None:
            ok = ok and same_number(value, number)
        elif isinstance(arg, A.PatName):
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
        if isinstance(a, A.PatNumber):
            return f"-{show_number(-a.value)}" if a.value < 0 else show_number(a.value)
        return "_" if a.domain is None else f"_: {a.domain.name}"

    return f"{p.name}({', '.join(one(a) for a in p.args)})"
