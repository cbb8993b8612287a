"""The forms pass (logical forms lowered to disjunctive normal form over field indices), and the goal and
allow passes, which take the forms it gives."""

from __future__ import annotations

from rdsl.diagnostics import suggest
from rdsl.semantics import domains as D
from rdsl.semantics.acts import match_acts
from rdsl.semantics.expressions import show_value
from rdsl.semantics.model import Form
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols, unique
from rdsl.source import NOWHERE, Span
from rdsl.syntax import ast as A

MAX_DNF_TERMS = 4096

Term = dict[int, set[int]]  # field index -> the value indices it may take
Lowered = tuple[list[Term], set[int]]  # the terms of a formula, and the fields it binds


def check_forms(symbols: Symbols, report: Report) -> list[Form]:
    """The forms that lower, in the order they are declared; each one that does not is reported."""
    decls: dict[str, A.FormDecl] = {}
    seen: dict[str, Span] = {}
    for f in symbols.of(A.FormDecl):
        if f.name in symbols.predicates:
            report.error(f.span, f"'{f.name}' is already a predicate", code="duplicate")
            continue
        if unique(report, "form", seen, f.name, f.span):
            decls[f.name] = f
    lowering = _Lowering(symbols, report, decls)
    out: list[Form] = []
    for name, decl in decls.items():
        result = lowering.form(name, decl.span)
        if result is None:
            continue
        terms, bound = result
        if not terms:
            report.error(decl.span, f"form '{name}' can never hold: its conditions contradict each other",
                         code="unsatisfiable")
            continue
        canon = tuple(tuple(sorted((f, tuple(sorted(v))) for f, v in t.items())) for t in terms)
        out.append(Form(name, canon, tuple(sorted(bound)), decl.span))
    return out


class _Lowering:
    """Formulas to terms, each form once (a form may name another; a cycle is reported)."""

    def __init__(self, symbols: Symbols, report: Report, decls: dict[str, A.FormDecl]):
        self.sym, self.report, self.decls = symbols, report, decls
        self.done: dict[str, Lowered | None] = {}
        self.stack: list[str] = []

    def form(self, name: str, span: Span) -> Lowered | None:
        if name in self.done:
            return self.done[name]
        if name in self.stack:
            cycle = " -> ".join([*self.stack[self.stack.index(name):], name])
            self.report.error(span, f"cyclic form reference: {cycle}", code="cycle")
            self.done[name] = None
            return None
        self.stack.append(name)
        result = self.lower(self.decls[name].formula)
        self.stack.pop()
        self.done[name] = result
        return result

    def lower(self, formula: A.Formula) -> Lowered | None:
        if isinstance(formula, A.Literal):
            return _literal(self.sym, self.report, formula)
        if isinstance(formula, A.FormRef):
            if formula.name not in self.decls:
                hint = suggest(formula.name, list(self.decls) + list(self.sym.predicates))
                if formula.name in self.sym.predicates:
                    hint = f"a predicate needs its value: {formula.name}(…)"
                self.report.error(formula.span, f"unknown form '{formula.name}'", hint, code="unknown-form")
                return None
            return self.form(formula.name, formula.span)
        parts = [self.lower(p) for p in formula.parts]
        if any(p is None for p in parts):
            return None
        done = [p for p in parts if p is not None]
        bound: set[int] = set().union(*(b for _, b in done))
        if isinstance(formula, A.Or):
            return _dedupe([t for ts, _ in done for t in ts]), bound
        terms: list[Term] = [{}]
        for ts, _ in done:
            terms = [m for a in terms for b in ts if (m := _meet(a, b)) is not None]
            if len(terms) > MAX_DNF_TERMS:
                self.report.error(formula.span, f"the formula expands to more than {MAX_DNF_TERMS} alternatives",
                                  code="limit")
                return None
        return _dedupe(terms), bound


def _literal(symbols: Symbols, report: Report, lit: A.Literal) -> Lowered | None:
    pred = symbols.predicates.get(lit.predicate)
    if pred is None:
        hint = suggest(lit.predicate, list(symbols.predicates))
        report.error(lit.span, f"unknown predicate '{lit.predicate}'", hint, code="unknown-predicate")
        return None
    if len(lit.args) > len(pred.fields):
        report.error(lit.span, f"'{pred.name}' has {len(pred.fields)} field(s) but {len(lit.args)} arguments are "
                     "given", code="arity")
        return None
    term: Term = {}
    bound: set[int] = set()
    for arg, fi in zip(lit.args, pred.fields):
        fld = symbols.fields[fi]
        if isinstance(arg, A.ArgFree):
            continue
        if isinstance(arg, A.ArgName) and arg.name == fld.name and not fld.domain.contains(arg.name):
            bound.add(fi)
            continue
        value = arg.name if isinstance(arg, A.ArgName) else arg.value
        if not fld.domain.contains(value):
            where = f"'{pred.name}'" if pred.single else f"field '{fld.name}' of '{pred.name}'"
            cands = list(fld.domain.values) if isinstance(fld.domain, D.EnumDomain) else []
            listed = f"the values are {', '.join(cands)}" if 0 < len(cands) <= 12 else None
            hint = suggest(str(value), cands) or listed
            if not pred.single:
                hint = hint or f"write '{fld.name}' to bind the field, '_' to leave it free"
            report.error(arg.span, f"{show_value(value)} is not a value of {where}", hint, code="unknown-value")
            return None
        term[fi] = {fld.domain.index(value)}
    return [term], bound


def check_goal(symbols: Symbols, report: Report, forms: list[Form]) -> tuple[int | None, Span]:
    """The goal form's index among the forms (None when there is none, or it did not lower), and its span."""
    goals = symbols.of(A.GoalDecl)
    for g in goals[1:]:
        report.error(g.span, "a second 'goal' declaration", f"the goal is already set at {goals[0].span}",
                     code="duplicate")
    if not goals:
        return None, NOWHERE
    names = [f.name for f in forms]
    g = goals[0]
    if g.form not in names:
        if g.form not in {d.name for d in symbols.of(A.FormDecl)}:
            report.error(g.span, f"unknown form '{g.form}'", suggest(g.form, names), code="unknown-form")
        return None, g.span
    return names.index(g.form), g.span


def check_allow(symbols: Symbols, report: Report, forms: list[Form]) -> tuple[tuple[int, ...], ...]:
    """Per form, the system acts allowed in it."""
    index = {f.name: i for i, f in enumerate(forms)}
    allowed: list[set[int]] = [set() for _ in forms]
    declared = {d.name for d in symbols.of(A.FormDecl)}
    for a in symbols.of(A.AllowDecl):
        acts: set[int] = set()
        for pat in a.acts:
            acts.update(match_acts(symbols, report, "system", pat, binding=False)[0])
        for name, span in zip(a.forms, a.form_spans or [a.span] * len(a.forms)):
            if name in index:
                allowed[index[name]].update(acts)
            elif name not in declared:
                report.error(span, f"unknown form '{name}'", suggest(name, list(index)), code="unknown-form")
    return tuple(tuple(sorted(s)) for s in allowed)


def _meet(a: Term, b: Term) -> Term | None:
    out = dict(a)
    for f, vs in b.items():
        if f in out:
            both = out[f] & vs
            if not both:
                return None
            out[f] = both
        else:
            out[f] = vs
    return out


def _dedupe(terms: list[Term]) -> list[Term]:
    seen, out = set(), []
    for t in terms:
        key = tuple(sorted((f, tuple(sorted(v))) for f, v in t.items()))
        if key not in seen:
            seen.add(key)
            out.append(t)
    return out
