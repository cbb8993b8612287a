"""The declaration passes: domains, predicates, constants, tables, variables and acts, resolved into the
frozen symbol table (`rdsl.semantics.symbols.Symbols`) that every later pass reads.

Each pass takes the report and what the passes before it resolved, and returns its product; `declare`
runs them in order and freezes what they give.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Iterator, Mapping
from itertools import product
from types import MappingProxyType
from typing import Any

from rdsl.semantics import domains as D
from rdsl.semantics.expressions import eval_const, param_hint, params_read, show_value
from rdsl.semantics.interface import SubgameInterface
from rdsl.semantics.model import Act, Field, Predicate, Table, Variable
from rdsl.semantics.report import Report
from rdsl.semantics.subgames import declare_subgames
from rdsl.semantics.symbols import Domains, Symbols, frozen, lower_domain, unique
from rdsl.semantics.tables import check_table
from rdsl.source import Span
from rdsl.syntax import ast as A
from rdsl.syntax.parser import Program

MAX_ACT_EXPANSION = 1000
SIDES = ("system", "user")


def items_of(items: tuple[A.Item, ...], kind: type) -> list[Any]:
    return [i for i in items if isinstance(i, kind)]


def declare(program: Program, report: Report,
            interfaces: Mapping[str, SubgameInterface] = MappingProxyType({})) -> Symbols:
    """Every declaration pass, in order; the symbol table they resolve, frozen. `interfaces` are the
    sub-games' (by their declarations' names), compiled before the game that invokes them."""
    items = tuple(program.items)
    domains = declare_domains(report, items_of(items, A.DomainDecl))
    fields, predicates = declare_predicates(report, domains, items_of(items, A.PredicateDecl))
    seen: dict[str, Span] = {}  # constants, tables and variables share one space of names
    params = [v.name for v, _ in variable_decls(items) if isinstance(v, A.ParamDecl)]
    consts = declare_consts(report, seen, items_of(items, A.ConstDecl), params)
    variable_names = {v.name for v in items_of(items, A.VarDecl)} | set(params)
    tables = declare_tables(report, seen, domains, consts, variable_names, items_of(items, A.TableDecl), params)
    variables = declare_variables(report, seen, domains, consts, predicates, variable_decls(items))
    subgames, outcomes = declare_subgames(report, seen, predicates, items_of(items, A.SubgameDecl), interfaces)
    variables.update(outcomes)  # after the game's own: "G.x", per sub-game in order
    acts, spans = declare_acts(report, domains, items_of(items, A.ActDecl))
    beliefs = belief_names(items_of(items, A.BeliefDecl), (variables, predicates, consts, subgames))
    return Symbols(items, program.path, domains, tuple(fields), frozen(predicates), frozen(consts), frozen(tables),
                   frozen(variables), frozen(acts), frozen(spans), beliefs, frozen(subgames))


def declare_domains(report: Report, decls_in_order: list[A.DomainDecl]) -> Domains:
    """The named domains, each resolved once, in the order their resolution ends (what a domain is made
    of first); a cycle is reported once."""
    decls: dict[str, A.DomainDecl] = {}
    seen: dict[str, Span] = {}
    for d in decls_in_order:
        if unique(report, "domain", seen, d.name, d.span):
            decls[d.name] = d
    resolved: dict[str, D.Domain] = {}
    resolving: list[str] = []
    failed: set[str] = set()  # already reported: report each mistake once

    def resolve_named(name: str, span: Span) -> D.Domain | None:
        if name in resolved:
            return resolved[name]
        if name not in decls:
            Domains(resolved, tuple(decls)).named(report, name, span)
            return None
        if name in failed:
            return None
        if name in resolving:
            cycle = " -> ".join([*resolving[resolving.index(name):], name])
            report.error(decls[name].span, f"domain '{name}' is defined in terms of itself: {cycle}", code="cycle")
            failed.update(resolving[resolving.index(name):])
            return None
        resolving.append(name)
        dom = lower_domain(report, decls[name].domain, name, resolve_named)
        resolving.pop()
        if dom is not None:
            resolved[name] = dom
        else:
            failed.add(name)
        return dom

    for name, d in decls.items():
        resolve_named(name, d.span)
    return Domains(frozen(resolved), tuple(decls))


def declare_predicates(report: Report, domains: Domains,
                       decls: list[A.PredicateDecl]) -> tuple[list[Field], dict[str, Predicate]]:
    """The predicates and their fields (numbered across every predicate, in order)."""
    seen: dict[str, Span] = {}
    fields: list[Field] = []
    predicates: dict[str, Predicate] = {}
    for p in decls:
        if not unique(report, "predicate", seen, p.name, p.span):
            continue
        idx, names = [], set()
        for f in p.fields:
            if f.name in names:
                report.error(f.span, f"duplicate field '{f.name}' of predicate '{p.name}'", code="duplicate")
                continue
            names.add(f.name)
            label = p.name if p.single else f"{p.name}.{f.name}"
            dom = domains.lower(report, f.domain, label if not isinstance(f.domain, A.DomainRef) else f.domain.name)
            if dom is None:
                continue
            idx.append(len(fields))
            fields.append(Field(p.name, f.name, dom))
        predicates[p.name] = Predicate(p.name, tuple(idx), p.single)
    return fields, predicates


def declare_consts(report: Report, seen: dict[str, Span], decls: list[A.ConstDecl],
                   params: Collection[str] = ()) -> dict[str, Any]:
    """The constants whose values can be computed; what is made of a failed one is not reported again.
    A constant may not read a parameter (`params`): its value is known only when the game is invoked."""
    consts: dict[str, Any] = {}
    failed: set[str] = set()
    for c in decls:
        if not unique(report, "name", seen, c.name, c.span):
            continue
        read = params_read(c.value, params)
        if read:
            failed.add(c.name)
            report.error(c.value.span, f"a constant cannot read the parameter '{read[0]}'",
                         param_hint(read[0], "make this a variable, or its value a number"), code="const")
            continue
        try:
            consts[c.name] = eval_const(c.value, consts)
        except ValueError as e:
            failed.add(c.name)
            used = {n.id for n in _walk_ast(c.value) if isinstance(n, A.Name)}
            if not used & failed:
                report.error(c.value.span, str(e), code="const")
    return consts


def declare_tables(report: Report, seen: dict[str, Span], domains: Domains, consts: Mapping[str, Any],
                   variable_names: set[str], decls: list[A.TableDecl],
                   params: Collection[str] = ()) -> dict[str, Table | None]:
    """The tables; one with an error is kept as None, so that its uses give no second diagnostic."""
    tables: dict[str, Table | None] = {}
    for t in decls:
        if unique(report, "name", seen, t.name, t.span):
            tables[t.name] = check_table(report, domains, consts, variable_names, t, params)
    return tables


def variable_decls(items: tuple[A.Item, ...]) -> list[tuple[A.VarDecl | A.ParamDecl, str]]:
    """The game's variables and parameters in the order written, then the user model's parameters and
    variables (only the simulated user knows them)."""
    models = items_of(items, A.UserModel)
    user = (*models[0].params, *models[0].variables) if models else ()
    return [(v, "game") for v in items if isinstance(v, (A.VarDecl, A.ParamDecl))] + [(v, "user") for v in user]


def declare_variables(report: Report, seen: dict[str, Span], domains: Domains, consts: Mapping[str, Any],
                      predicates: Mapping[str, Predicate],
                      decls: list[tuple[A.VarDecl | A.ParamDecl, str]]) -> dict[str, Variable]:
    variables: dict[str, Variable] = {}
    for v, owner in decls:
        if not unique(report, "name", seen, v.name, v.span):
            continue
        if v.name in predicates:
            report.error(v.span, f"'{v.name}' is already a predicate", code="duplicate")
            continue
        var = _variable(report, domains, consts, v, owner)
        if var is not None:
            variables[v.name] = var
    return variables


def _variable(report: Report, domains: Domains, consts: Mapping[str, Any], v: A.VarDecl | A.ParamDecl,
              owner: str) -> Variable | None:
    """The variable, or the parameter (a read-only variable whose initial value is its default); after an error
    in its initial value, still declared (its domain's first value standing in, the error stopping the check)
    so that its uses are checked and not each reported unknown."""
    dom = domains.lower(report, v.domain, v.name if not isinstance(v.domain, A.DomainRef) else v.domain.name)
    if dom is None:
        return None
    role, init_expr = ("param", v.default) if isinstance(v, A.ParamDecl) else ("var", v.init)
    first = Variable(v.name, dom, dom.value(0), owner, role)  # `var x: D` starts at D's first value, as a field does
    if role == "param" and isinstance(dom, D.SeqDomain):
        report.error(v.domain.span if v.domain.span != A.NOWHERE else v.span,
                     f"a parameter is a value of an enumeration or a range, not a sequence ('{v.name}')",
                     "its value crosses from the invoking game as one number", code="domain")
        return first
    if init_expr is None:
        return first
    try:
        init = eval_const(init_expr, consts)
    except ValueError as e:
        report.error(init_expr.span, str(e), code="const")
        return first
    if isinstance(init, list):
        init = tuple(init)
    if not dom.contains(init):
        what = "default" if role == "param" else "initial value"
        report.error(init_expr.span, f"the {what} {show_value(init)} is outside the domain of '{v.name}'",
                     code="out-of-domain")
        return first
    return Variable(v.name, dom, init, owner, role)


def declare_acts(report: Report, domains: Domains,
                 decls: list[A.ActDecl]) -> tuple[dict[str, tuple[Act, ...]], dict[str, tuple[Span, ...]]]:
    """Each side's acts, every typed parameter expanded over its domain, and the declaration of each."""
    acts: dict[str, list[Act]] = {side: [] for side in SIDES}
    spans: dict[str, list[Span]] = {side: [] for side in SIDES}
    labels: dict[tuple[str, str], Span] = {}
    for a in decls:
        choices = _act_choices(report, domains, a)
        if choices is None:
            continue
        for combo in product(*choices):
            act = Act(a.side, a.name, tuple(v for v, _ in combo), tuple(n for _, n in combo), a.template)
            key = (a.side, act.label)
            if key in labels:
                report.error(a.span, f"duplicate {a.side} act '{act.label}'", f"first defined at {labels[key]}",
                             code="duplicate")
                continue
            labels[key] = a.span
            acts[a.side].append(act)
            spans[a.side].append(a.span)
    return {s: tuple(acts[s]) for s in SIDES}, {s: tuple(spans[s]) for s in SIDES}


def _act_choices(report: Report, domains: Domains, a: A.ActDecl) -> list[list[tuple[Any, str | None]]] | None:
    """Per parameter, the (value, parameter name) it may take; None after an error."""
    choices: list[list[tuple[Any, str | None]]] = []
    ok = True
    for p in a.params:
        if isinstance(p, A.ParamConst):
            choices.append([(p.value, None)])
            continue
        dom = domains.named(report, p.domain.name, p.domain.span)
        if dom is None:
            ok = False
            continue
        if dom.size > MAX_ACT_EXPANSION:
            report.error(p.span, f"'{p.domain.name}' has {dom.size} values; an act expands to at most "
                         f"{MAX_ACT_EXPANSION}", code="limit")
            ok = False
            continue
        choices.append([(v, p.name) for v in D.iter_values(dom)])
    return choices if ok else None


def belief_names(decls: list[A.BeliefDecl], taken: tuple[Mapping[str, Any], ...]) -> tuple[str, ...]:
    """The beliefs' names that are free (not a second belief's, not a variable's, predicate's or
    constant's); the belief pass reports the others."""
    out: list[str] = []
    for b in decls:
        if b.name not in out and not any(b.name in names for names in taken):
            out.append(b.name)
    return tuple(out)


def _walk_ast(e: object) -> Iterator[object]:
    """Every node of an AST expression (dataclasses whose fields hold nodes or tuples of them)."""
    stack = [e]
    while stack:
        x = stack.pop()
        if dataclasses.is_dataclass(x) and not isinstance(x, type):
            yield x
            stack.extend(getattr(x, f.name) for f in dataclasses.fields(x))
        elif isinstance(x, tuple):
            stack.extend(x)
