"""The root's side of a hierarchy: its sub-games' names and outcome variables, what its acts invoke, and the
evidence of `observe … after G` (docs/design/hierarchy.md, section 2.3).

A sub-game is known to the root only through its frozen interface (`rdsl.semantics.interface`), built
from the child compiled alone. Its name joins the root's value namespace; its outcomes are the root's
variables `G.x` (role "outcome"), the declared ones in order, then `G.turns` and `G.ended`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from rdsl.diagnostics import suggest
from rdsl.semantics import domains as D
from rdsl.semantics import ir as I
from rdsl.semantics.expressions import StmtChecker, eval_const, param_hint, params_read
from rdsl.semantics.interface import SubgameInterface
from rdsl.semantics.model import (
    AfterSpec,
    BeliefSpec,
    InvocationSpec,
    Predicate,
    SubgameSpec,
    Variable,
)
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols
from rdsl.source import Span
from rdsl.syntax import ast as A

MODES = ("flat", "fixed")  # the experiment conditions of a hierarchy that are no channel set (design §4.2)

# ------------------------------------------------------------------ declaration


def declare_subgames(report: Report, seen: dict[str, Span], predicates: Mapping[str, Predicate],
                     decls: list[A.SubgameDecl], interfaces: Mapping[str, SubgameInterface]
                     ) -> tuple[dict[str, SubgameInterface], dict[str, Variable]]:
    """The sub-games declared (those whose name is free and whose game was loaded), in order, and their
    outcome variables. A name already taken by a constant, table, variable or predicate is a duplicate."""
    subgames: dict[str, SubgameInterface] = {}
    variables: dict[str, Variable] = {}
    for d in decls:
        if d.name in predicates:
            report.error(d.span, f"'{d.name}' is already a predicate", code="duplicate")
            continue
        if d.name in seen:
            report.error(d.span, f"duplicate name '{d.name}'", f"first defined at {seen[d.name]}", code="duplicate")
            continue
        seen[d.name] = d.span
        iface = interfaces.get(d.name)
        if iface is None:  # checked without its children (rdsl.syntax.parser.load_program): nothing to read
            continue
        subgames[d.name] = iface
        for name, dom in iface.outcome_domains():
            label = f"{d.name}.{name}"
            variables[label] = Variable(label, dom, dom.value(0), "game", "outcome")
    return subgames, variables


def subgame_specs(symbols: Symbols) -> tuple[SubgameSpec, ...]:
    spans = {d.name: d.span for d in symbols.of(A.SubgameDecl)}
    return tuple(SubgameSpec(g.name, g.path, g.game, g.source_hash, g.max_turns, spans[name])
                 for name, g in symbols.subgames.items())


def check_subgames(symbols: Symbols, report: Report) -> None:
    """At each `subgame` declaration: a game that can never reach its goal never returns (an error); a game
    no act invokes is a warning."""
    decls = {d.name: d for d in symbols.of(A.SubgameDecl)}
    used = {d.invokes.subgame for d in symbols.of(A.ActDecl) if d.invokes is not None}  # even one with an error
    channels = {c.name for c in symbols.of(A.ChannelDecl)}
    for c in symbols.of(A.ChannelDecl) if decls else ():
        if c.name in MODES:
            report.error(c.span, f"a channel of a game with sub-games may not be named '{c.name}'",
                         f"'{c.name}' is a mode of training a hierarchy (rdsl train --mode {c.name})", code="duplicate")
    for name, g in symbols.subgames.items():
        span = decls[name].span
        if g.goal_problem is not None:
            goal = f" {g.goal}" if g.goal else ""
            where = f"its goal is at {g.goal_span}" if g.goal else "declare its goal: goal FORM"
            report.error(span, f"the sub-game '{name}' ({Path(g.path).name}) cannot reach its goal{goal}: "
                         f"{g.goal_problem}", f"{where}; an invocation ends at its goal or after its turns",
                         code="subgame-goal")
        elif name in channels:
            report.error(span, f"'{name}' is both a sub-game and a channel", "an experiment condition names both "
                         "channels and sub-games (its 'after' evidence): rename one", code="duplicate")
        elif name not in used:
            report.warning(span, f"the sub-game '{name}' is never invoked",
                           f"invoke it from a system act: system ACT() invokes {name}(…)", code="subgame-unused")


# ------------------------------------------------------------------ invocations


def check_invocations(symbols: Symbols, report: Report, stmts: StmtChecker) -> tuple[InvocationSpec | None, ...]:
    """Per system act, what it invokes (None: nothing); () when no act invokes a sub-game."""
    acts = symbols.acts["system"]
    spans = symbols.act_spans["system"]
    out: list[InvocationSpec | None] = [None] * len(acts)
    index = {name: i for i, name in enumerate(symbols.subgames)}
    for decl in symbols.of(A.ActDecl):
        if decl.invokes is None:
            continue
        if decl.side != "system":
            report.error(decl.invokes.span, "only a system act invokes a sub-game",
                         f"'{decl.name}' is a user act: the user says it, the robot cannot run a game with it",
                         code="type")
            continue
        lowered = _invocation(symbols, report, stmts, decl, decl.invokes)
        if lowered is None:
            continue
        args, limit = lowered
        g = index[decl.invokes.subgame]
        for a, act in enumerate(acts):
            if spans[a] == decl.span and act.name == decl.name:
                binds = tuple((p, v) for p, v in zip(act.params, act.args) if p is not None)
                out[a] = InvocationSpec(g, args, binds, limit, decl.invokes.span)
    return tuple(out) if any(v is not None for v in out) else ()


def _invocation(symbols: Symbols, report: Report, stmts: StmtChecker, decl: A.ActDecl,
                inv: A.Invocation) -> tuple[tuple[tuple[str, I.Node], ...], int] | None:
    """The arguments (lowered, in written order) and the turn limit of one invocation; None after an error."""
    iface = symbols.subgames.get(inv.subgame)
    if iface is None:
        declared = [d.name for d in symbols.of(A.SubgameDecl)]
        hint = suggest(inv.subgame, declared) or (f"the sub-games are {', '.join(declared)}" if declared else
                                                  f"declare it: subgame {inv.subgame} = \"FILE.rdl\"")
        if inv.subgame not in declared:
            report.error(inv.span, f"unknown sub-game '{inv.subgame}'", hint, code="unknown-subgame")
        return None
    local = {p.name for p in decl.params if isinstance(p, A.ParamTyped)}
    given: dict[str, Span] = {}
    args = [_argument(symbols, report, stmts, iface, arg, local, given) for arg in inv.args]
    limit = _within(symbols, report, inv, iface)
    if limit is None or any(a is None for a in args):
        return None
    return tuple(a for a in args if a is not None), limit


def _argument(symbols: Symbols, report: Report, stmts: StmtChecker, iface: SubgameInterface, arg: A.InvokeArg,
              local: set[str], given: dict[str, Span]) -> tuple[str, I.Node] | None:
    """`NAME = EXPR`: a parameter of the sub-game, given once, its value fit for the parameter's domain (and of
    the robot's knowledge for a parameter of the robot's side); None after an error."""
    param = iface.param(arg.name)
    if param is None:
        names = [p.name for p in iface.params]
        listed = f"its parameters are {', '.join(names)}" if names else "it declares no parameter"
        close = suggest(arg.name, names)
        report.error(arg.span, f"the sub-game '{iface.name}' has no parameter '{arg.name}'",
                     f"{close} ({listed})" if close else listed, code="unknown-parameter")
        return None
    if arg.name in given:
        report.error(arg.span, f"the parameter '{arg.name}' is given twice", f"first given at {given[arg.name]}",
                     code="duplicate")
        return None
    given[arg.name] = arg.span
    before = len(report.diagnostics)
    what = f"the parameter '{iface.name}.{arg.name}'"
    value = valued(stmts, arg.value, local, param.domain, what)
    stmts.expect(value, param.domain, arg.value.span, what)
    if param.side == "game" and not _robot_side(symbols, report, value, iface.name, arg.name):
        return None
    return None if value == I.INVALID or any(d.is_error for d in report.diagnostics[before:]) else (arg.name, value)


def _robot_side(symbols: Symbols, report: Report, value: I.Node, game: str, param: str) -> bool:
    """A robot-side parameter's value reads only what the robot knows."""
    private = {name for name, v in symbols.variables.items() if v.owner == "user"}
    for node in I.walk(value):
        if isinstance(node, I.Var) and node.name in private:
            report.error(node.span, f"the value of '{game}.{param}', a parameter of the robot's side, reads "
                         f"'{node.name}', which only the simulated user knows",
                         "a parameter declared inside the sub-game's 'user model' may read it", code="user-only")
            return False
    return True


def _within(symbols: Symbols, report: Report, inv: A.Invocation, iface: SubgameInterface) -> int | None:
    """`within N`: a constant whole number from 1 to the child's max_turns (its max_turns when not given)."""
    if inv.within is None:
        return iface.max_turns
    try:
        value: Any = eval_const(inv.within, symbols.consts)
    except ValueError:
        value = None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value) \
            or not 1 <= value <= iface.max_turns:
        params = params_read(inv.within, [n for n, v in symbols.variables.items() if v.role == "param"])
        report.error(inv.within.span, f"'within' takes a constant whole number of turns from 1 to "
                     f"{iface.max_turns} (the max_turns of '{iface.name}')",
                     param_hint(params[0], "'within' is written as a number") if params else None, code="setting")
        return None
    return int(value)


# ------------------------------------------------------------------ observe … after


def lower_afters(symbols: Symbols, report: Report, stmts: StmtChecker,
                 beliefs: tuple[BeliefSpec, ...]) -> tuple[BeliefSpec, ...]:
    """Each belief with its `observe NODE after G: EXPR` clauses lowered: EXPR an enumeration value read in
    the root's context, every value of which is a state of NODE."""
    decls = {b.name: b for b in symbols.of(A.BeliefDecl)}
    index = {name: i for i, name in enumerate(symbols.subgames)}
    out = []
    for b in beliefs:
        afters: tuple[A.ObserveAfter, ...] = getattr(decls.get(b.name), "afters", ())
        seen: dict[tuple[str, str], Span] = {}
        specs = []
        for o in afters:
            if (o.node, o.subgame) in seen:
                report.error(o.span, f"a second 'observe {o.node} after {o.subgame}' in belief '{b.name}'",
                             f"the first is at {seen[o.node, o.subgame]}: one value per invocation", code="duplicate")
                continue
            seen[o.node, o.subgame] = o.span
            spec = _after(symbols, report, stmts, b, o, index)
            if spec is not None and _robot_knows(symbols, report, spec.value, f"belief '{b.name}'"):
                specs.append(spec)
        out.append(replace(b, afters=tuple(specs)) if specs else b)
    return tuple(out)


def _robot_knows(symbols: Symbols, report: Report, value: I.Node, where: str) -> bool:
    """An `after` value reads only what the robot knows (a belief is the robot's)."""
    private = {name for name, v in symbols.variables.items() if v.owner == "user"}
    for node in I.walk(value):
        if isinstance(node, I.Var) and node.name in private:
            report.error(node.span, f"an 'observe … after' of {where} reads '{node.name}', which only the simulated "
                         "user knows", "a belief is the robot's: it reads the sub-game's outcomes and what the robot "
                         "knows", code="user-only")
            return False
    return True


def _after(symbols: Symbols, report: Report, stmts: StmtChecker, b: BeliefSpec, o: A.ObserveAfter,
           index: Mapping[str, int]) -> AfterSpec | None:
    node = next((n for n in b.nodes if n.name == o.node), None)
    if node is None:
        report.error(o.span, f"belief '{b.name}' has no node '{o.node}'", suggest(o.node, [n.name for n in b.nodes]),
                     code="unknown-node")
        return None
    if o.subgame not in index:
        declared = [d.name for d in symbols.of(A.SubgameDecl)]
        if o.subgame not in declared:
            report.error(o.span, f"unknown sub-game '{o.subgame}'", suggest(o.subgame, declared)
                         or (f"the sub-games are {', '.join(declared)}" if declared else None), code="unknown-subgame")
        return None
    value = _after_value(stmts, o.value, node.name, node.states)
    if value == I.INVALID or any(n == I.INVALID for n in I.walk(value)):
        return None
    values = _possible(stmts, value)
    if values is None:
        report.error(o.value.span, f"'observe … after' takes an enumeration value whose every value is a state of "
                     f"node '{o.node}'; this expression's values cannot be told before it runs", code="belief")
        return None
    missing = [v for v in values if v not in node.states]
    if missing:
        report.error(o.value.span, f"the value can be '{missing[0]}', which is not a state of node '{o.node}' "
                     f"({', '.join(str(s) for s in node.states)})", code="unknown-value")
        return None
    return AfterSpec(o.node, index[o.subgame], value, tuple(node.states.index(v) for v in values), tuple(values),
                     o.span)


def _after_value(stmts: StmtChecker, e: A.Expr, node: str, states: tuple) -> I.Node:
    """An `after` value: a state of the node (see `valued`), so a node whose states are written in place needs
    no domain."""
    names = tuple(v for v in states if isinstance(v, str))
    dom = D.EnumDomain(node, names) if len(names) == len(states) else None
    return valued(stmts, e, set(), dom, f"node '{node}'")


def valued(stmts: StmtChecker, e: A.Expr, local: set[str], dom: D.Domain | None, what: str) -> I.Node:
    """An expression that gives a value of `dom`, a domain of another game (a sub-game's parameter) or written
    in place (a node's states): where it gives a value (the expression itself, or a branch of an `if`), a bare
    name that names nothing else is a value of `dom`, and one that is not is reported as such."""
    if isinstance(e, A.IfExpr):
        return I.Cond(stmts.expr(e.cond, local), valued(stmts, e.then, local, dom, what),
                      valued(stmts, e.orelse, local, dom, what), span=e.span)
    if isinstance(e, A.Name) and isinstance(dom, D.EnumDomain) and e.id in dom.values \
            and not stmts._known(e.id, local):
        return I.Sym(e.id, span=e.span)
    return stmts._value(e, local, dom, what)


def _possible(stmts: StmtChecker, value: I.Node) -> list[str] | None:
    """The enumeration values an expression may give, in a fixed order; None when they cannot be told."""
    if isinstance(value, I.Sym):
        return [value.name]
    if isinstance(value, I.Cond):
        a, b = _possible(stmts, value.then), _possible(stmts, value.orelse)
        return None if a is None or b is None else list(dict.fromkeys(a + b))
    dom = stmts.domain_of(value)
    return list(dom.values) if isinstance(dom, D.EnumDomain) else None
