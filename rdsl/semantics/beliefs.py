"""The belief pass: per-slot Bayesian-network templates and what feeds them.

`check_beliefs` (symbols, report, the channels) checks every `belief` declaration: its domain and slots,
its nodes and their tables, its observations, its estimate and chains. What needs expressions (a belief's
`start`, an observation's `when` and `against`) is lowered after the expression checker exists, by
`lower_belief_expressions`, from the `BeliefDeclarations` the first part returns.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from itertools import product
from typing import Any

from rdsl.diagnostics import suggest
from rdsl.semantics import domains as D
from rdsl.semantics import ir as I
from rdsl.semantics.acts import match_acts
from rdsl.semantics.expressions import StmtChecker, eval_const, param_hint, params_read
from rdsl.semantics.model import BeliefSpec, ChannelSpec, NodeDef, ObserveSpec
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols, unique
from rdsl.source import Span
from rdsl.syntax import ast as A

MAX_SLOTS = 64
TOLERANCE = 1e-6


NodeDomain = D.EnumDomain | D.RangeDomain  # a network node's states: names, or the numbers of a range


@dataclass(frozen=True)
class ObserveClause:
    """An observation whose `when` and `against` wait for the expression checker."""

    belief: str
    index: int  # among the belief's observations
    decl: A.Observe
    states: NodeDomain  # the observed node's: an enumeration's names or a range's numbers
    bound: frozenset[str]  # the pattern's variables


@dataclass(frozen=True)
class BeliefDeclarations:
    """What the belief pass checked: the specs (no `start`, no guards yet), and what waits for expressions."""

    specs: tuple[BeliefSpec, ...]
    starts: Mapping[str, A.Expr | None]  # per belief whose name is free
    clauses: tuple[ObserveClause, ...]


def _written(expr: A.DomainExpr, owner: str) -> str:
    """A domain as a message names it: its name, or the name of what declares it in place."""
    return expr.name if isinstance(expr, A.DomainRef) else owner


def check_beliefs(symbols: Symbols, report: Report, channels: tuple[ChannelSpec, ...]) -> BeliefDeclarations:
    """Every belief declaration, in order; a duplicate name, or one that is already defined, is reported."""
    seen: dict[str, Span] = {}
    specs: list[BeliefSpec] = []
    starts: dict[str, A.Expr | None] = {}
    clauses: list[ObserveClause] = []
    for b in symbols.of(A.BeliefDecl):
        if not unique(report, "belief", seen, b.name, b.span):
            continue
        if b.name in symbols.variables or b.name in symbols.predicates or b.name in symbols.consts:
            report.error(b.span, f"'{b.name}' is already defined", code="duplicate")
            continue
        starts[b.name] = b.start
        spec = _Belief(symbols, report, channels, b, clauses).check()
        if spec is not None:
            specs.append(spec)
    return BeliefDeclarations(tuple(specs), starts, tuple(clauses))


class _Belief:
    """The check of one belief declaration; its observations' clauses are added to `clauses`."""

    def __init__(self, symbols: Symbols, report: Report, channels: tuple[ChannelSpec, ...], b: A.BeliefDecl,
                 clauses: list[ObserveClause]):
        self.sym, self.report, self.channels, self.b, self.clauses = symbols, report, channels, b, clauses
        self.decls: dict[str, A.BeliefNode] = {}
        self.states: dict[str, NodeDomain] = {}
        self.ok = True

    def error(self, span: Span, message: str, hint: str | None = None, *, code: str) -> None:
        self.report.error(span, message, hint, code=code)
        self.ok = False

    def check(self) -> BeliefSpec | None:
        b = self.b
        dom = self._domain()
        slots = self._slots(dom) if dom is not None else None
        if dom is None or slots is None or not self._nodes():
            return None
        cycle = _find_cycle({n.name: n.parents for n in self.decls.values()})
        if cycle:
            self.error(self.decls[cycle[0]].span, f"the network of belief '{b.name}' has a cycle: "
                       f"{' -> '.join(cycle)}", code="network-cycle")
            return None
        nodes = self._tables()
        observes = self._observes()
        to_element = self._estimate(dom)
        if to_element is None:
            return None
        chains = self._chains()
        if not self.ok or b.estimate is None:  # _estimate reported a missing estimate
            return None
        return BeliefSpec(b.name, dom.element, slots, None, tuple(nodes[n] for n in self.decls), tuple(observes),
                          b.estimate, to_element, tuple(chains))

    def _domain(self) -> D.SeqDomain | None:
        """The belief's domain: a sequence over an enumeration or a range."""
        b = self.b
        dom = self.sym.domains.lower(self.report, b.domain, _written(b.domain, b.name))
        if dom is None:
            return None
        if not isinstance(dom, D.SeqDomain):
            one = isinstance(dom, (D.EnumDomain, D.RangeDomain)) and isinstance(b.domain, A.DomainRef)
            hint = f"for one value, a sequence of at most one: '{_written(b.domain, b.name)}[..1]' with 'slots 1'"
            self.error(b.domain.span, "a belief estimates a sequence over an enumeration or a range; "
                       f"'{_written(b.domain, b.name)}' is not one", hint if one else None, code="belief")
            return None
        return dom

    def _slots(self, dom: D.SeqDomain) -> int | None:
        b = self.b
        if b.slots is None:
            return dom.max_length
        params = params_read(b.slots, [n for n, v in self.sym.variables.items() if v.role == "param"])
        if params:
            self.error(b.slots.span, f"'slots' is a constant whole number; '{params[0]}' is a parameter",
                       param_hint(params[0], "'slots' defaults to the domain's maximum length"), code="const")
            return None
        try:
            slots = eval_const(b.slots, self.sym.consts)
        except ValueError as e:
            self.error(b.slots.span, str(e), code="const")
            return None
        if not isinstance(slots, int) or not 1 <= slots <= MAX_SLOTS:
            self.error(b.slots.span, f"'slots' must be a whole number from 1 to {MAX_SLOTS}", code="range")
            return None
        return slots

    def _nodes(self) -> bool:
        """The nodes, their states and their parents: whether all of them are right."""
        b = self.b
        for n in b.nodes:
            if n.name in self.decls:
                self.error(n.span, f"duplicate node '{n.name}' in belief '{b.name}'", code="duplicate")
                continue
            self.decls[n.name] = n
        for n in self.decls.values():
            nd = self.sym.domains.lower(self.report, n.domain, _written(n.domain, f"{b.name}.{n.name}"))
            if nd is None:
                self.ok = False
            elif not isinstance(nd, (D.EnumDomain, D.RangeDomain)):
                self.error(n.domain.span, "a network node takes an enumeration or a range; "
                           f"'{_written(n.domain, n.name)}' is not one", code="belief")
            elif nd.size > D.MAX_ENUM_VALUES:
                self.error(n.domain.span, f"node '{n.name}' has {nd.size:,} states; a network node takes at most "
                           f"{D.MAX_ENUM_VALUES:,}", code="limit")
            else:
                self.states[n.name] = nd
        for n in self.decls.values():
            for p in n.parents:
                if p not in self.decls:
                    self.error(n.span, f"unknown parent node '{p}' of '{n.name}'", suggest(p, list(self.decls)),
                               code="unknown-node")
        return self.ok

    def _tables(self) -> dict[str, NodeDef]:
        nodes: dict[str, NodeDef] = {}
        for n in self.decls.values():
            cpt = lower_cpt(self.report, n.cpt, n.name, self.states[n.name], [(p, self.states[p]) for p in n.parents])
            if cpt is None:
                self.ok = False
                continue
            nodes[n.name] = NodeDef(n.name, tuple(D.iter_values(self.states[n.name])), n.parents, cpt)
        return nodes

    def _observes(self) -> list[ObserveSpec]:
        observes: list[ObserveSpec] = []
        for o in self.b.observes:
            found = self._observe(o)
            if found is not None:
                observes.append(found[0])
                self.clauses.append(ObserveClause(self.b.name, len(observes) - 1, o, self.states[o.node], found[1]))
        return observes

    def _observe(self, o: A.Observe) -> tuple[ObserveSpec, frozenset[str]] | None:
        """An observation and the names its pattern binds, or None after an error."""
        if o.node not in self.decls:
            self.error(o.span, f"unknown node '{o.node}' in belief '{self.b.name}'", suggest(o.node, list(self.decls)),
                       code="unknown-node")
            return None
        names = [ch.name for ch in self.channels]
        if o.channel not in names:
            self.error(o.span, f"unknown channel '{o.channel}'", suggest(o.channel, names), code="unknown-channel")
            return None
        acts, binds = match_acts(self.sym, self.report, "user", o.pattern, binding=True)
        values = self._observed_values(o, acts, binds)
        if values is None:
            return None
        user = self.sym.acts["user"]
        carried = set(self.channels[names.index(o.channel)].carries)
        missing = [user[i].label for i in acts if i not in carried]
        if missing:
            self.report.warning(o.span, f"channel '{o.channel}' does not carry {', '.join(missing[:3])}: this "
                                "observation never happens", code="belief")
        bound = frozenset(name for env in binds for name, _ in env)
        return ObserveSpec(o.node, names.index(o.channel), tuple(acts), tuple(values)), bound

    def _observed_values(self, o: A.Observe, acts: list[int], binds: list[Any]) -> list[int] | None:
        """Per matched act, the index of the state it observes (0 with `against`); None after an error."""
        values = []
        for i, env in zip(acts, binds):
            if o.against is not None:  # the value comes from `against`, not from the act
                if env:
                    self.error(o.pattern.span, "an observation with 'against' binds no variable: the value it speaks "
                               f"against is '{_text(o.against)}'", code="belief")
                    return None
                values.append(0)
                continue
            if len(env) != 1:
                self.error(o.pattern.span, "an observation pattern binds exactly one variable: the observed value",
                           code="belief")
                return None
            v, states = env[0][1], self.states.get(o.node)
            if states is None or not states.contains(v):
                where = f" ({_states(states)})" if states is not None else ""
                self.error(o.pattern.span, f"the act '{self.sym.acts['user'][i].label}' observes {_value(v)}, which "
                           f"is not a state of node '{o.node}'{where}", code="unknown-value")
                return None
            values.append(states.index(v))
        return values

    def _estimate(self, dom: D.SeqDomain) -> tuple[int, ...] | None:
        """Per state of the estimated node, the index of its value in the element domain (-1: dropped)."""
        b = self.b
        if b.estimate is None:
            self.error(b.span, f"belief '{b.name}' needs 'estimate NODE'", code="belief")
            return None
        if b.estimate not in self.decls:
            self.error(b.estimate_span, f"unknown node '{b.estimate}'", suggest(b.estimate, list(self.decls)),
                       code="unknown-node")
            return None
        element = dom.element  # names or numbers: a state is kept when it is one of its values
        states = D.iter_values(self.states[b.estimate])
        to_element = tuple(element.index(s) if element.contains(s) else -1 for s in states)
        if all(i < 0 for i in to_element):
            self.error(b.estimate_span, f"no state of '{b.estimate}' is a value of '{element.name}'", code="belief")
        return to_element

    def _chains(self) -> list[tuple[str, str, tuple[tuple[float, ...], ...]]]:
        chains = []
        first: dict[str, Span] = {}  # a node's chain, by the node: a second would replace the first
        for ch in self.b.chains:
            if ch.node not in self.decls or ch.parent not in self.decls:
                bad = ch.node if ch.node not in self.decls else ch.parent
                self.error(ch.span, f"unknown node '{bad}'", suggest(bad, list(self.decls)), code="unknown-node")
                continue
            if ch.node in first:
                self.error(ch.span, f"a second chain for node '{ch.node}' in belief '{self.b.name}'",
                           f"the first is at {first[ch.node]}: a node depends on one node of the slot before",
                           code="duplicate")
                continue
            first[ch.node] = ch.span
            cpt = lower_cpt(self.report, ch.cpt, ch.node, self.states[ch.node], [(ch.parent, self.states[ch.parent])])
            if cpt is not None:
                chains.append((ch.node, ch.parent, cpt))
        return chains


Cpt = tuple[tuple[float, ...], ...]  # rows: one per state of the node; columns: parent combinations
Parents = list[tuple[str, NodeDomain]]  # each parent node and its states


def lower_cpt(report: Report, cpt: A.Cpt, node: str, states: NodeDomain, parents: Parents) -> Cpt | None:
    """Rows: one per state of the node; columns: parent combinations, last parent fastest."""
    return _CPTS[type(cpt)](report, cpt, node, states, parents)


def _cpt_uniform(report: Report, cpt: A.CptUniform, node: str, states: NodeDomain, parents: Parents) -> Cpt | None:
    k = states.size
    combos = list(product(*(range(d.size) for _, d in parents)))
    return tuple(tuple(1.0 / k for _ in combos) for _ in range(k))


def _cpt_vector(report: Report, cpt: A.CptVector, node: str, states: NodeDomain, parents: Parents) -> Cpt | None:
    if parents:
        report.error(cpt.span, f"node '{node}' has parents: give one row per parent value ({{ value: p1 p2 … }})",
                     code="cpt-shape")
        return None
    if not _probabilities(report, cpt.span, cpt.values, states.size, node, "the distribution"):
        return None
    return tuple((v,) for v in cpt.values)


def _confusion(k: int, p: float) -> list[list[float]]:
    """p on the parent's value, 1 − p spread evenly over the other states; [child][parent]."""
    off = (1.0 - p) / (k - 1) if k > 1 else 0.0
    return [[p if r == col else off for col in range(k)] for r in range(k)]


def _near(k: int, p: float) -> list[list[float]]:
    """p on the parent's value, (1 − p)/2 on each neighbour, one step down and one up (at either end, 1 − p on
    the one neighbour); [child][parent]."""
    if k == 1:
        return [[1.0]]
    rows = [[0.0] * k for _ in range(k)]
    for col in range(k):
        rows[col][col] = p
        neighbours = [j for j in (col - 1, col + 1) if 0 <= j < k]
        for j in neighbours:
            rows[j][col] += (1.0 - p) / len(neighbours)
    return rows


# the tables written as a call, each of one parent whose value it keeps with probability p
CPT_CALLS = {"confusion": _confusion, "near": _near}


def _cpt_call(report: Report, cpt: A.CptCall, node: str, states: NodeDomain, parents: Parents) -> Cpt | None:
    make = CPT_CALLS.get(cpt.func)
    if make is None:
        report.error(cpt.span, f"unknown table '{cpt.func}'", suggest(cpt.func, list(CPT_CALLS)) or
                     "use confusion(p) or near(p)", code="cpt-shape")
        return None
    k = states.size
    if len(parents) != 1 or parents[0][1].size != k:
        report.error(cpt.span, f"{cpt.func}(p) needs one parent with the same number of states as '{node}'",
                     code="cpt-shape")
        return None
    pname, pstates = parents[0]
    numbers = isinstance(states, D.RangeDomain) and isinstance(pstates, D.RangeDomain)
    if numbers and list(D.iter_values(states)) != list(D.iter_values(pstates)):
        report.error(cpt.span, f"{cpt.func}(p) keeps the parent's value: '{node}' ({_states(states)}) and its "
                     f"parent '{pname}' ({_states(pstates)}) need the same numbers", code="cpt-shape")
        return None
    p = cpt.arg
    if not 0.0 <= p <= 1.0:
        report.error(cpt.span, f"the probability {p} must lie in [0, 1]", code="probability")
        return None
    return tuple(tuple(row) for row in make(k, p))


def _cpt_table(report: Report, cpt: A.CptTable, node: str, states: NodeDomain, parents: Parents) -> Cpt | None:
    """A table: one row per parent combination, keyed by the parents' names or numbers."""
    if not parents:
        report.error(cpt.span, f"node '{node}' has no parents: give its distribution as [p1, p2, …]",
                     code="cpt-shape")
        return None
    columns: dict[tuple[int, ...], tuple[float, ...]] = {}
    for row in cpt.rows:
        key = _cpt_row(report, row, node, states.size, parents, columns)
        if key is None:
            return None
        columns[key] = row.values
    combos = list(product(*(range(d.size) for _, d in parents)))
    missing = [combo for combo in combos if combo not in columns]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        report.error(cpt.span, f"the table of '{node}' has no row for {_combo(missing[0], parents)}{more}",
                     code="cpt-shape")
        return None
    return tuple(tuple(columns[combo][r] for combo in combos) for r in range(states.size))


def _cpt_row(report: Report, row: A.CptRow, node: str, k: int, parents: Parents,
             columns: dict[tuple[int, ...], tuple[float, ...]]) -> tuple[int, ...] | None:
    """A row's key, the index of each parent's value, when the row is right (reported if not)."""
    if len(row.parents) != len(parents):
        report.error(row.span, f"a row of '{node}' names {len(row.parents)} parent value(s); '{node}' has "
                     f"{len(parents)} parent(s)", code="cpt-shape")
        return None
    key = []
    for value, (pname, pstates) in zip(row.parents, parents):
        if not pstates.contains(value):
            _not_a_parent_state(report, row.span, value, pname, pstates)
            return None
        key.append(pstates.index(value))
    if tuple(key) in columns:  # `4` and `4.0` are one row
        report.error(row.span, f"a second row for {_combo(tuple(key), parents)}", code="duplicate")
        return None
    if not _probabilities(report, row.span, row.values, k, node, f"the row for {_combo(tuple(key), parents)}"):
        return None
    return tuple(key)


def _not_a_parent_state(report: Report, span: Span, value: str | float, pname: str, pstates: NodeDomain) -> None:
    if isinstance(value, str) and isinstance(pstates, D.EnumDomain):
        report.error(span, f"'{value}' is not a state of parent '{pname}'", suggest(value, list(pstates.values)),
                     code="unknown-value")
        return
    kind = "numbers" if isinstance(pstates, D.RangeDomain) else "names"
    report.error(span, f"{_value(value)} is not a state of parent '{pname}': its states are the {kind} "
                 f"{_states(pstates)}", code="unknown-value")


def _value(v: str | float) -> str:
    """A state as a message quotes it: a name in quotes, a number as written."""
    if isinstance(v, str):
        return f"'{v}'"
    from rdsl.syntax.format import signed

    return signed(v)


def _combo(key: tuple[int, ...], parents: Parents) -> str:
    """The parents' values of a row's key, as a row names them."""
    return ", ".join(str(v) if isinstance(v, str) else _value(v) for v in (d.value(i) for i, (_, d) in
                                                                              zip(key, parents)))


def _states(d: NodeDomain) -> str:
    """A node's states for a message: a range's bounds (and step), or its first names."""
    if isinstance(d, D.RangeDomain):
        return f"{_value(d.low)} .. {_value(d.high)}" + (f" step {_value(d.step)}" if d.step != 1 else "")
    return ", ".join(d.values[:6]) + (", …" if d.size > 6 else "")


_CPTS: dict[type, Any] = {A.CptUniform: _cpt_uniform, A.CptVector: _cpt_vector, A.CptCall: _cpt_call,
                          A.CptTable: _cpt_table}


def _probabilities(report: Report, span: Span, values: tuple[float, ...], k: int, node: str, label: str) -> bool:
    if len(values) != k:
        report.error(span, f"{label} of '{node}' has {len(values)} probabilities; '{node}' has {k} states",
                     code="cpt-shape")
        return False
    bad = [v for v in values if not 0.0 <= v <= 1.0]
    if bad:
        report.error(span, f"the probability {bad[0]} must lie in [0, 1]", code="probability")
        return False
    total = sum(values)
    if abs(total - 1.0) > TOLERANCE:
        report.error(span, f"{label} of '{node}' sums to {total:g}, not 1", code="cpt-sum")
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
                return [*path[path.index(p):], p]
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


def lower_belief_expressions(report: Report, stmts: StmtChecker,
                             declared: BeliefDeclarations) -> tuple[BeliefSpec, ...]:
    """The beliefs with their `start`s, then their observations' guards (`when`, a truth value of the state)
    and `against` values (a variable or field whose every value is a state of the node)."""
    beliefs = tuple(replace(b, start=stmts.expr(start, set())) if (start := declared.starts.get(b.name)) else b
                    for b in declared.specs)
    by_name = {b.name: list(b.observes) for b in beliefs}
    for clause in declared.clauses:
        if clause.belief in by_name:
            observes = by_name[clause.belief]
            observes[clause.index] = _clause(report, stmts, clause, observes[clause.index])
    return tuple(replace(b, observes=tuple(by_name[b.name])) for b in beliefs)


def _clause(report: Report, stmts: StmtChecker, clause: ObserveClause, spec: ObserveSpec) -> ObserveSpec:
    o = clause.decl
    seen = sorted({e.id for e in _names(o.when)} & clause.bound)
    if seen and o.when is not None:
        report.error(o.when.span, f"an observation's guard reads the game's state, not the observed value '{seen[0]}'",
                     "it decides whether a recognition counts before its value is entered", code="belief")
    elif o.when is not None:
        when = stmts.expr(o.when, set())
        if stmts.typed("an observation's guard", [(when, "bool", o.when.span)]):
            spec = replace(spec, when=when)
    if o.against is not None:
        spec = _against(report, stmts, clause, o.against, spec)
    return spec


def _against(report: Report, stmts: StmtChecker, clause: ObserveClause, e: A.Expr, spec: ObserveSpec) -> ObserveSpec:
    against = stmts.expr(e, set())
    dom = stmts.domain_of(against) if isinstance(against, (I.Var, I.FieldValue)) else None
    if against == I.INVALID:
        return spec
    if not isinstance(dom, (D.EnumDomain, D.RangeDomain)):
        report.error(e.span, "'against' takes a variable or predicate field over an enumeration or a range, whose "
                     f"value the recognition speaks against; '{_text(e)}' is not one", code="belief")
        return spec
    values, states = list(D.iter_values(dom)), clause.states
    missing = [v for v in values if not states.contains(v)]
    if missing:
        report.error(e.span, f"'{_text(e)}' can be {_value(missing[0])}, which is not a state of node "
                     f"'{clause.decl.node}' ({_states(states)})", code="unknown-value")
        return spec
    return replace(spec, against=against, against_states=tuple(states.index(v) for v in values))


def _text(e: A.Expr) -> str:
    from rdsl.syntax.format import expr

    return expr(e)


def _names(e: A.Expr | None) -> list[A.Name]:
    """The bare names in an expression (none for no expression)."""
    if e is None:
        return []
    out: list[A.Name] = []
    stack: list[Any] = [e]
    while stack:
        x = stack.pop()
        if isinstance(x, A.Name):
            out.append(x)
        elif hasattr(x, "__dataclass_fields__"):
            for f in x.__dataclass_fields__:
                v = getattr(x, f)
                stack.extend(v if isinstance(v, tuple) else [v])
    return out
