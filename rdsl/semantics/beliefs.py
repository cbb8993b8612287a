"""Belief declarations: per-slot Bayesian-network templates and what feeds them."""

from __future__ import annotations

from dataclasses import replace
from itertools import product
from typing import TYPE_CHECKING

from rdsl.diagnostics import suggest
from rdsl.semantics import domains as D
from rdsl.semantics import ir as I
from rdsl.semantics.expressions import eval_const
from rdsl.semantics.model import BeliefSpec, NodeDef, ObserveSpec
from rdsl.syntax import ast as A

if TYPE_CHECKING:
    from rdsl.semantics.check import Checker

MAX_SLOTS = 64
TOLERANCE = 1e-6


def _written(expr: A.DomainExpr, owner: str) -> str:
    """A domain as a message names it: its name, or the name of what declares it in place."""
    return expr.name if isinstance(expr, A.DomainRef) else owner


def check_belief(c: "Checker", b: A.BeliefDecl) -> BeliefSpec | None:
    ok = True
    dom = c.domain(b.domain, _written(b.domain, b.name))  # a domain's name, or one written in place
    if dom is None:
        return None
    if not isinstance(dom, D.SeqDomain) or not isinstance(dom.element, D.EnumDomain):
        c.error(b.domain.span, f"a belief estimates a sequence over an enumeration; '{_written(b.domain, b.name)}' is "
                               "not one", code="belief")
        return None
    slots = dom.max_length
    if b.slots is not None:
        try:
            slots = eval_const(b.slots, c.consts)
        except ValueError as e:
            c.error(b.slots.span, str(e), code="const")
            return None
        if not isinstance(slots, int) or not 1 <= slots <= MAX_SLOTS:
            c.error(b.slots.span, f"'slots' must be a whole number from 1 to {MAX_SLOTS}", code="range")
            return None

    nodes: dict[str, NodeDef] = {}
    decls: dict[str, A.BeliefNode] = {}
    for n in b.nodes:
        if n.name in decls:
            c.error(n.span, f"duplicate node '{n.name}' in belief '{b.name}'", code="duplicate")
            ok = False
            continue
        decls[n.name] = n
    states: dict[str, tuple[str, ...]] = {}
    for n in decls.values():
        nd = c.domain(n.domain, _written(n.domain, f"{b.name}.{n.name}"))
        if nd is None:
            ok = False
        elif not isinstance(nd, D.EnumDomain):
            c.error(n.domain.span, f"a network node takes an enumeration; '{_written(n.domain, n.name)}' is not one",
                    code="belief")
            ok = False
        else:
            states[n.name] = nd.values
    for n in decls.values():
        for p in n.parents:
            if p not in decls:
                c.error(n.span, f"unknown parent node '{p}' of '{n.name}'", suggest(p, list(decls)), code="unknown-node")
                ok = False
    if not ok:
        return None
    cycle = _find_cycle({n.name: n.parents for n in decls.values()})
    if cycle:
        c.error(decls[cycle[0]].span, f"the network of belief '{b.name}' has a cycle: {' -> '.join(cycle)}", code="network-cycle")
        return None
    for n in decls.values():
        cpt = lower_cpt(c, n.cpt, n.name, states[n.name], [(p, states[p]) for p in n.parents])
        if cpt is None:
            ok = False
            continue
        nodes[n.name] = NodeDef(n.name, states[n.name], n.parents, cpt)

    observes = []
    for o in b.observes:
        if o.node not in decls:
            c.error(o.span, f"unknown node '{o.node}' in belief '{b.name}'", suggest(o.node, list(decls)), code="unknown-node")
            ok = False
            continue
        names = [ch.name for ch in c.channels]
        if o.channel not in names:
            c.error(o.span, f"unknown channel '{o.channel}'", suggest(o.channel, names), code="unknown-channel")
            ok = False
            continue
        acts, binds = c.match_acts("user", o.pattern, binding=True)
        values = []
        for i, env in zip(acts, binds):
            if o.against is not None:  # the value comes from `against`, not from the act
                if env:
                    c.error(o.pattern.span, "an observation with 'against' binds no variable: the value it speaks "
                            f"against is '{_text(o.against)}'", code="belief")
                    ok = False
                    break
                values.append(0)
                continue
            if len(env) != 1:
                c.error(o.pattern.span, "an observation pattern binds exactly one variable: the observed value", code="belief")
                ok = False
                break
            v = env[0][1]
            if v not in states.get(o.node, ()):
                c.error(o.pattern.span, f"the act '{c.acts['user'][i].label}' observes '{v}', which is not a state of node '{o.node}'", code="unknown-value")
                ok = False
                break
            values.append(states[o.node].index(v))
        else:
            carried = set(c.channels[names.index(o.channel)].carries)
            missing = [c.acts["user"][i].label for i in acts if i not in carried]
            if missing:
                c.warning(o.span, f"channel '{o.channel}' does not carry {', '.join(missing[:3])}: this observation never happens", code="belief")
            observes.append(ObserveSpec(o.node, names.index(o.channel), tuple(acts), tuple(values)))
            bound = {name for env in binds for name, _ in env}
            c.observe_clauses.append((b.name, len(observes) - 1, o, states[o.node], bound))

    if b.estimate is None:
        c.error(b.span, f"belief '{b.name}' needs 'estimate NODE'", code="belief")
        return None
    if b.estimate not in decls:
        c.error(b.estimate_span, f"unknown node '{b.estimate}'", suggest(b.estimate, list(decls)), code="unknown-node")
        return None
    to_element = tuple(dom.element.values.index(s) if s in dom.element.values else -1 for s in states[b.estimate])
    if all(i < 0 for i in to_element):
        c.error(b.estimate_span, f"no state of '{b.estimate}' is a value of '{dom.element.name}'", code="belief")
        ok = False

    chains = []
    for ch in b.chains:
        if ch.node not in decls or ch.parent not in decls:
            bad = ch.node if ch.node not in decls else ch.parent
            c.error(ch.span, f"unknown node '{bad}'", suggest(bad, list(decls)), code="unknown-node")
            ok = False
            continue
        cpt = lower_cpt(c, ch.cpt, ch.node, states[ch.node], [(ch.parent, states[ch.parent])])
        if cpt is not None:
            chains.append((ch.node, ch.parent, cpt))
    if not ok:
        return None
    return BeliefSpec(b.name, dom.element, slots, None, tuple(nodes[n] for n in decls), tuple(observes),
                      b.estimate, to_element, tuple(chains))


def lower_cpt(c: "Checker", cpt: A.Cpt, node: str, states: tuple[str, ...], parents: list[tuple[str, tuple[str, ...]]]):
    """Rows: one per state of the node; columns: parent combinations, last parent fastest."""
    k = len(states)
    combos = list(product(*(s for _, s in parents)))
    if isinstance(cpt, A.CptUniform):
        return tuple(tuple(1.0 / k for _ in combos) for _ in range(k))
    if isinstance(cpt, A.CptVector):
        if parents:
            c.error(cpt.span, f"node '{node}' has parents: give one row per parent value ({{ value: p1 p2 … }})", code="cpt-shape")
            return None
        if not _probabilities(c, cpt.span, cpt.values, k, node, "the distribution"):
            return None
        return tuple((v,) for v in cpt.values)
    if isinstance(cpt, A.CptCall):
        if cpt.func != "confusion":
            c.error(cpt.span, f"unknown table '{cpt.func}'", suggest(cpt.func, ["confusion"]) or "use confusion(p)", code="cpt-shape")
            return None
        if len(parents) != 1 or len(parents[0][1]) != k:
            c.error(cpt.span, f"confusion(p) needs one parent with the same number of states as '{node}'", code="cpt-shape")
            return None
        p = cpt.arg
        if not 0.0 <= p <= 1.0:
            c.error(cpt.span, f"the probability {p} must lie in [0, 1]", code="probability")
            return None
        off = (1.0 - p) / (k - 1) if k > 1 else 0.0
        return tuple(tuple(p if r == col else off for col in range(k)) for r in range(k))
    # a table: one row per parent combination
    if not parents:
        c.error(cpt.span, f"node '{node}' has no parents: give its distribution as [p1, p2, …]", code="cpt-shape")
        return None
    columns: dict[tuple[str, ...], tuple[float, ...]] = {}
    for row in cpt.rows:
        if len(row.parents) != len(parents):
            c.error(row.span, f"a row of '{node}' names {len(row.parents)} parent value(s); '{node}' has {len(parents)} parent(s)", code="cpt-shape")
            return None
        for value, (pname, pstates) in zip(row.parents, parents):
            if value not in pstates:
                c.error(row.span, f"'{value}' is not a state of parent '{pname}'", suggest(value, pstates), code="unknown-value")
                return None
        if row.parents in columns:
            c.error(row.span, f"a second row for {', '.join(row.parents)}", code="duplicate")
            return None
        label = f"the row for {', '.join(row.parents)}"
        if not _probabilities(c, row.span, row.values, k, node, label):
            return None
        columns[row.parents] = row.values
    missing = [combo for combo in combos if combo not in columns]
    if missing:
        c.error(cpt.span, f"the table of '{node}' has no row for {', '.join(missing[0])}" + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""), code="cpt-shape")
        return None
    return tuple(tuple(columns[combo][r] for combo in combos) for r in range(k))


def _probabilities(c, span, values, k, node, label) -> bool:
    if len(values) != k:
        c.error(span, f"{label} of '{node}' has {len(values)} probabilities; '{node}' has {k} states", code="cpt-shape")
        return False
    bad = [v for v in values if not 0.0 <= v <= 1.0]
    if bad:
        c.error(span, f"the probability {bad[0]} must lie in [0, 1]", code="probability")
        return False
    total = sum(values)
    if abs(total - 1.0) > TOLERANCE:
        c.error(span, f"{label} of '{node}' sums to {total:g}, not 1", code="cpt-sum")
        return False
    return True


def _find_cycle(parents: dict[str, tuple[str, ...]]) -> list[str] | None:
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        path.append(n)
        for p in parents.get(n, ()):
            if state.get(p) == 1:
                return path[path.index(p):] + [p]
            if state.get(p) is None:
                found = visit(p)
                if found:
                    return found
        path.pop()
        state[n] = 2
        return None

    for n in parents:
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def lower_observe_clauses(c: "Checker", stmts, beliefs: tuple[BeliefSpec, ...]) -> tuple[BeliefSpec, ...]:
    """The observations' guards (`when`, a truth value of the state) and `against` values (a variable or
    field whose every value is a state of the node), once expressions can be lowered."""
    by_name = {b.name: list(b.observes) for b in beliefs}
    for belief, k, o, states, bound in c.observe_clauses:
        if belief not in by_name:
            continue
        spec = by_name[belief][k]
        seen = sorted({e.id for e in _names(o.when)} & bound)
        if seen:
            c.error(o.when.span, f"an observation's guard reads the game's state, not the observed value '{seen[0]}'",
                    "it decides whether a recognition counts before its value is entered", code="belief")
        elif o.when is not None:
            when = stmts.expr(o.when, set())
            if stmts.typed("an observation's guard", [(when, "bool", o.when.span)]):
                spec = replace(spec, when=when)
        if o.against is not None:
            against = stmts.expr(o.against, set())
            dom = stmts.domain_of(against) if isinstance(against, (I.Var, I.FieldValue)) else None
            if against == I.INVALID:
                pass
            elif not isinstance(dom, D.EnumDomain):
                c.error(o.against.span, "'against' takes a variable or predicate field over an enumeration, whose "
                        f"value the recognition speaks against; '{_text(o.against)}' is not one", code="belief")
            else:
                missing = [v for v in dom.values if v not in states]
                if missing:
                    c.error(o.against.span, f"'{_text(o.against)}' can be '{missing[0]}', which is not a state of "
                            f"node '{o.node}'", code="unknown-value")
                else:
                    spec = replace(spec, against=against, against_states=tuple(states.index(v) for v in dom.values))
        by_name[belief][k] = spec
    return tuple(replace(b, observes=tuple(by_name[b.name])) for b in beliefs)


def _text(e) -> str:
    from rdsl.syntax.format import expr

    return expr(e)


def _names(e) -> list:
    """The bare names in an expression (none for no expression)."""
    if e is None:
        return []
    out, stack = [], [e]
    while stack:
        x = stack.pop()
        if isinstance(x, A.Name):
            out.append(x)
        elif hasattr(x, "__dataclass_fields__"):
            for f in x.__dataclass_fields__:
                v = getattr(x, f)
                stack.extend(v if isinstance(v, tuple) else [v])
    return out
