"""Bayesian networks for beliefs: plain specs, checks, pgmpy reference, fast numpy inference.

A belief network is described as plain data (:class:`NetworkSpec` of :class:`NodeSpec`),
independent of any library.  Three things are done with a spec:

* :func:`check_network` -- pure-numpy structural checks that return human-readable,
  self-contained problem messages (the compiler attaches source positions to them);
* :func:`to_pgmpy` / :func:`validate_with_pgmpy` -- the reference model in pgmpy, used for
  validation and for testing our inference against pgmpy's.  pgmpy takes about two
  seconds to import, so it is imported only inside these functions;
* :class:`CompiledNetwork` -- numpy factor arrays and exact inference with *virtual
  evidence* (likelihood vectors), compiled once per (query, set of evidenced nodes) into a
  short list of ``np.einsum`` calls.

Conventions
-----------
A CPT uses pgmpy's ``TabularCPD`` layout: shape ``(len(states), prod(parent cards))``; the
column index is the mixed-radix index over the parents in the order given, the last parent
varying fastest; each column sums to 1.  In a :class:`CompiledNetwork` the same numbers are
held as a factor with axes ``(node, *parents)`` (a C-order reshape of the CPT).

A *likelihood* for node ``X`` is a non-negative vector ``l`` over ``X``'s states,
``l[x] ∝ p(observation | X = x)``; it is multiplied into the joint (Pearl's virtual
evidence).  Its scale does not matter.  Hard evidence ``X = x`` is the one-hot vector.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rdsl.errors import RdslUserError

__all__ = [
    "CompiledNetwork",
    "NetworkError",
    "NetworkSpec",
    "NodeSpec",
    "chain",
    "check_network",
    "confusion_cpt",
    "to_pgmpy",
    "validate_with_pgmpy",
    "virtual_evidence",
]

#: Tolerance on a CPT column's sum.
SUM_TOL = 1e-9


class NetworkError(ValueError, RdslUserError):
    """A belief network is malformed, pgmpy rejected it, or evidence is impossible."""


# --------------------------------------------------------------------------- plain data


def _frozen_array(values: Any) -> np.ndarray:
    arr = np.array(values, dtype=np.float64, copy=True)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class NodeSpec:
    """One random variable: its states, its parents (in CPT order) and its CPT.

    ``cpt`` is converted to a read-only float64 copy.  No validation happens here, so
    that :func:`check_network` can report every problem of a malformed spec.
    """

    name: str
    states: tuple[str | int | float, ...]  # names, or the numbers of a range
    parents: tuple[str, ...]
    cpt: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "states", tuple(self.states))
        object.__setattr__(self, "parents", tuple(self.parents))
        object.__setattr__(self, "cpt", _frozen_array(self.cpt))

    @property
    def cardinality(self) -> int:
        return len(self.states)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, NodeSpec):
            return NotImplemented
        return (
            self.name == other.name
            and self.states == other.states
            and self.parents == other.parents
            and np.array_equal(self.cpt, other.cpt)
        )

    def __hash__(self) -> int:
        return hash((self.name, self.states, self.parents, self.cpt.shape, self.cpt.tobytes()))

    def __repr__(self) -> str:
        return (
            f"NodeSpec(name={self.name!r}, states={self.states!r}, parents={self.parents!r}, "
            f"cpt=<{'x'.join(map(str, self.cpt.shape))} float64>)"
        )


@dataclass(frozen=True)
class NetworkSpec:
    """A named Bayesian network: nodes in any order; the graph must be a DAG."""

    name: str
    nodes: tuple[NodeSpec, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "nodes", tuple(self.nodes))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n.name for n in self.nodes)

    def node(self, name: str) -> NodeSpec:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(f"network {self.name!r} has no node {name!r}")


# --------------------------------------------------------------------------- templates


def confusion_cpt(n_states: int, p_correct: float) -> np.ndarray:
    """CPT of a symmetric noisy channel: ``p_correct`` on the diagonal, the rest spread evenly.

    Rows are the observed value (child), columns the true value (parent); entry
    ``[i, j] = p(observed=i | true=j)``.  With one state the channel is trivially exact.
    """
    if n_states < 1:
        raise ValueError(f"confusion_cpt needs at least one state, got {n_states}")
    if not 0.0 <= p_correct <= 1.0:
        raise ValueError(f"p_correct must be in [0, 1], got {p_correct}")
    if n_states == 1:
        return np.ones((1, 1))
    off = (1.0 - p_correct) / (n_states - 1)
    cpt = np.full((n_states, n_states), off)
    np.fill_diagonal(cpt, p_correct)
    return cpt


def virtual_evidence(n_states: int, observed_index: int, confidence: float) -> np.ndarray:
    """Likelihood vector for a recogniser that reported state ``observed_index`` with ``confidence``.

    Returns ``l`` with ``l[observed_index] = confidence`` and ``(1 - confidence) / (n_states - 1)``
    on every other state.

    Why this form: a confidence score is not a posterior over what the user did -- turning
    it into one would throw away the prior and the network's own noise model (the confusion
    CPTs).  Instead we read it as the recogniser's own reliability for this one result: the
    observation "the recogniser said v with confidence c" is treated as the outcome of a
    symmetric noisy channel that is right with probability c, so
    ``p(report | X = v) = c`` and ``p(report | X = x) = (1 - c)/(n - 1)`` for ``x != v``.
    That is a likelihood, entered as Pearl's virtual evidence on the observed node: it is
    multiplied into the joint and the posterior follows by Bayes' rule.  The two ends behave
    as they should: ``c = 1`` is hard evidence (one-hot), ``c = 1/n`` is a uniform likelihood
    (no information), and confidences in between move belief smoothly.  Every entry is in
    [0, 1], as pgmpy's ``virtual_evidence`` requires.
    """
    if n_states < 1:
        raise ValueError(f"virtual_evidence needs at least one state, got {n_states}")
    if not 0 <= observed_index < n_states:
        raise ValueError(f"observed_index {observed_index} out of range for {n_states} states")
    if not 0.0 <= confidence <= 1.0:
        raise ValueError(f"confidence must be in [0, 1], got {confidence}")
    if n_states == 1:
        return np.ones(1)
    lik = np.full(n_states, (1.0 - confidence) / (n_states - 1))
    lik[observed_index] = confidence
    return lik


def chain(
    template: NetworkSpec,
    n: int,
    link: Mapping[str, str],
    transition: Mapping[str, Any],
    name: str | None = None,
) -> NetworkSpec:
    """Instantiate a per-slot template ``n`` times and link consecutive slots.

    Every node ``X`` of ``template`` becomes ``X[0] … X[n-1]`` (its template parents are
    renamed within the same slot).  For each entry ``link[child] = parent`` (both template
    node names; they may be the same, e.g. ``{"Move": "Move"}``), ``child[i]`` for
    ``i >= 1`` gets ``parent[i-1]`` as an extra *first* parent, and its CPT becomes
    ``transition[child]``: shape ``(card(child), card(parent) * prod(template parent cards))``
    in the usual layout, the previous-slot parent varying slowest.  Slot 0 keeps the
    template CPT.  The result is named ``name`` or ``f"{template.name}[{n}]"``.

    Example: a template ``Move -> Speech, Move -> Gesture`` with ``link={"Move": "Move"}``
    and a 5x5 ``transition["Move"] = p(Move[i] | Move[i-1])`` gives the Markov chain
    ``Move[0] -> Move[1] -> …`` with two noisy observations per slot.
    """
    if n < 1:
        raise ValueError(f"chain needs n >= 1, got {n}")
    by_name = {node.name: node for node in template.nodes}
    for child, parent in link.items():
        if child not in by_name:
            raise NetworkError(f"chain link names unknown child node {child!r} of template {template.name!r}")
        if parent not in by_name:
            raise NetworkError(f"chain link names unknown parent node {parent!r} of template {template.name!r}")
        if child not in transition:
            raise NetworkError(f"chain link {child!r} -> {parent!r} has no transition CPT")
    for child in transition:
        if child not in link:
            raise NetworkError(f"chain transition CPT given for {child!r}, which has no link")

    def slot(x: str, i: int) -> str:
        return f"{x}[{i}]"

    nodes: list[NodeSpec] = []
    for i in range(n):
        for node in template.nodes:
            parents = tuple(slot(p, i) for p in node.parents)
            cpt: Any = node.cpt
            if i >= 1 and node.name in link:
                prev = link[node.name]
                parents = (slot(prev, i - 1), *parents)
                cpt = np.asarray(transition[node.name], dtype=np.float64)
                cols = by_name[prev].cardinality * math.prod(
                    by_name[p].cardinality if p in by_name else 1 for p in node.parents
                )
                expected = (node.cardinality, cols)
                if cpt.shape != expected:
                    raise NetworkError(
                        f"chain transition CPT for {node.name!r} has shape {cpt.shape}, expected {expected} "
                        f"(states of {node.name!r} x previous {prev!r} and template parents)"
                    )
            nodes.append(NodeSpec(slot(node.name, i), node.states, parents, cpt))
    return NetworkSpec(name if name is not None else f"{template.name}[{n}]", tuple(nodes))


# --------------------------------------------------------------------------- checks


def belief_template(belief) -> NetworkSpec:
    """A checked belief's (`rdsl.semantics.model.BeliefSpec`) network for one slot: the one place the
    model's nodes become a NetworkSpec, for the compiler's checks and the runtime's inference alike."""
    nodes = tuple(NodeSpec(n.name, n.states, n.parents, np.array(n.cpt, dtype=float)) for n in belief.nodes)
    return NetworkSpec(belief.name, nodes)


def belief_network(belief) -> NetworkSpec:
    """The network a belief's inference runs on: its slot template, chained across slots where it says so."""
    template = belief_template(belief)
    if not belief.chains:
        return template
    link = {child: parent for child, parent, _ in belief.chains}
    transition = {child: np.array(cpt, dtype=float) for child, _, cpt in belief.chains}
    return chain(template, belief.slots, link, transition)


def _find_cycles(graph: Mapping[str, list[str]], order: Iterable[str]) -> list[list[str]]:
    """Distinct elementary cycles met by a DFS (one per back edge), each as a closed path."""
    white, grey, black = 0, 1, 2
    colour = {v: white for v in graph}
    cycles: list[list[str]] = []
    seen: set[tuple[str, ...]] = set()
    for root in order:
        if colour[root] != white:
            continue
        stack: list[tuple[str, Iterator[str]]] = [(root, iter(graph[root]))]
        path = [root]
        colour[root] = grey
        while stack:
            v, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                stack.pop()
                path.pop()
                colour[v] = black
            elif colour[nxt] == grey:
                cyc = path[path.index(nxt):]
                k = cyc.index(min(cyc))  # canonical rotation, to report each cycle once
                key = tuple(cyc[k:] + cyc[:k])
                if key not in seen:
                    seen.add(key)
                    cycles.append([*key, key[0]])
            elif colour[nxt] == white:
                colour[nxt] = grey
                path.append(nxt)
                stack.append((nxt, iter(graph[nxt])))
    return cycles


def _fmt(x: float) -> str:
    return f"{x:.12g}"


def check_network(spec: NetworkSpec) -> list[str]:
    """Structural and numerical problems of ``spec``, as self-contained messages.

    Checks: empty or duplicate state names, duplicate nodes, unknown or repeated parents,
    cycles (named ``A -> B -> A``, arrows from parent to child), CPT shape (expected vs
    got), entries that are not finite or outside [0, 1], and columns whose sum differs from
    1 by more than 1e-9 (naming the parent values of the column).  An empty list means the
    network is sound.
    """
    problems: list[str] = []
    where = f"network {spec.name!r}"
    if not spec.nodes:
        problems.append(f"{where} has no nodes")
        return problems

    counts: dict[str, int] = {}
    for node in spec.nodes:
        counts[node.name] = counts.get(node.name, 0) + 1
    for nm, c in counts.items():
        if c > 1:
            problems.append(f"{where}: duplicate node {nm!r} (defined {c} times)")
    first: dict[str, NodeSpec] = {}
    for node in spec.nodes:
        first.setdefault(node.name, node)

    for node in spec.nodes:
        if not node.states:
            problems.append(f"{where}: node {node.name!r} has no states")
        dup_states = sorted({s for s in node.states if node.states.count(s) > 1})
        for s in dup_states:
            problems.append(f"{where}: node {node.name!r} lists state {s!r} more than once")
        for p in node.parents:
            if p not in first:
                problems.append(f"{where}: node {node.name!r} has unknown parent {p!r}")
        for p in sorted({p for p in node.parents if node.parents.count(p) > 1}):
            problems.append(f"{where}: node {node.name!r} lists parent {p!r} more than once")

    # Cycles: edges parent -> child over known nodes.
    children: dict[str, list[str]] = {nm: [] for nm in first}
    for node in first.values():
        for p in dict.fromkeys(node.parents):
            if p in children:
                children[p].append(node.name)
    for cyc in _find_cycles(children, list(first)):
        problems.append(f"{where}: cycle {' -> '.join(cyc)}")

    # CPTs.
    for node in spec.nodes:
        if any(p not in first for p in node.parents):
            continue  # expected shape unknown; the unknown parent is already reported
        pcards = [first[p].cardinality for p in node.parents]
        expected = (node.cardinality, math.prod(pcards))
        cpt = node.cpt
        if cpt.shape != expected:
            detail = " x ".join(f"{p}:{c}" for p, c in zip(node.parents, pcards)) or "no parents"
            problems.append(
                f"{where}: node {node.name!r} has a CPT of shape {cpt.shape}, expected {expected} "
                f"({node.cardinality} states x {expected[1]} parent combinations; {detail})"
            )
            continue
        if cpt.size == 0:
            continue

        def column_label(j: int, node: NodeSpec = node, pcards: list[int] = pcards) -> str:  # this iteration's
            if not node.parents:
                return "its prior"
            idx = np.unravel_index(j, pcards)
            vals = ", ".join(f"{p}={first[p].states[int(k)]}" for p, k in zip(node.parents, idx))
            return f"the column {vals}"

        finite = np.isfinite(cpt)
        bad_range = ~finite | (cpt < 0.0) | (cpt > 1.0)
        if bad_range.any():
            rows, cols = np.nonzero(bad_range)
            shown = [
                f"p({node.name}={node.states[r]}) = {_fmt(cpt[r, c])} in {column_label(c)}"
                for r, c in zip(rows[:3], cols[:3])
            ]
            more = f" and {len(rows) - 3} more" if len(rows) > 3 else ""
            problems.append(
                f"{where}: node {node.name!r} has probabilities outside [0, 1]: " + "; ".join(shown) + more
            )
        sums = cpt.sum(axis=0)
        bad_sum = ~np.isfinite(sums) | (np.abs(sums - 1.0) > SUM_TOL)
        bad_sum &= finite.all(axis=0)  # non-finite entries are reported above
        if bad_sum.any():
            cols = np.nonzero(bad_sum)[0]
            shown = [f"{column_label(int(c))} sums to {_fmt(sums[c])}" for c in cols[:3]]
            more = f" and {len(cols) - 3} more columns" if len(cols) > 3 else ""
            problems.append(
                f"{where}: node {node.name!r} has a CPT whose columns must sum to 1 (within {SUM_TOL:g}): "
                + "; ".join(shown)
                + more
            )
    return problems


# --------------------------------------------------------------------------- pgmpy reference


def to_pgmpy(spec: NetworkSpec):  # -> pgmpy.models.DiscreteBayesianNetwork
    """The network as a ``pgmpy.models.DiscreteBayesianNetwork`` with ``TabularCPD``s and state names.

    Does not run :func:`check_network` (so pgmpy's own validation stays independent);
    raises :class:`NetworkError` if pgmpy refuses to build the model.
    """
    from pgmpy.factors.discrete import TabularCPD
    from pgmpy.models import DiscreteBayesianNetwork

    by_name = {node.name: node for node in spec.nodes}
    try:
        model = DiscreteBayesianNetwork()
        model.add_nodes_from([node.name for node in spec.nodes])
        model.add_edges_from([(p, node.name) for node in spec.nodes for p in node.parents])
        cpds = []
        for node in spec.nodes:
            state_names = {node.name: [str(s) for s in node.states]}  # a number of a range as its text
            for p in node.parents:
                state_names[p] = [str(s) for s in by_name[p].states]
            cpds.append(
                TabularCPD(
                    variable=node.name,
                    variable_card=node.cardinality,
                    values=np.array(node.cpt),
                    evidence=list(node.parents) or None,
                    evidence_card=[by_name[p].cardinality for p in node.parents] or None,
                    state_names=state_names,
                )
            )
        model.add_cpds(*cpds)
    except NetworkError:
        raise
    except Exception as exc:  # pgmpy raises ValueError, KeyError, networkx errors, ...
        raise NetworkError(f"pgmpy could not build network {spec.name!r}: {exc}") from exc
    return model


def validate_with_pgmpy(spec: NetworkSpec) -> None:
    """Build the pgmpy model and run its ``check_model()``; raise :class:`NetworkError` on failure.

    Note that pgmpy's column-sum tolerance (0.01) is looser than :func:`check_network`'s.
    """
    model = to_pgmpy(spec)
    try:
        ok = model.check_model()
    except Exception as exc:
        raise NetworkError(f"pgmpy rejected network {spec.name!r}: {exc}") from exc
    if not ok:
        raise NetworkError(f"pgmpy rejected network {spec.name!r}: check_model() returned {ok!r}")


# --------------------------------------------------------------------------- compiled inference

#: Largest joint table :meth:`CompiledNetwork.posterior_all` builds instead of one
#: elimination per node.
JOINT_LIMIT = 4096

#: Plans kept per compiled network before the cache is emptied.
PLAN_CACHE_SIZE = 4096

_LETTERS = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ"


# One step: (einsum subscripts, indices into the work list of the dynamic operands, which
# come first in the subscripts, constant operands).
_Step = tuple[str, tuple[int, ...], tuple[np.ndarray, ...]]


@dataclass(frozen=True)
class _Plan:
    """A compiled query: ``work = [likelihoods...]``; each step appends one einsum result."""

    output: tuple[str, ...]
    evidence: tuple[str, ...]
    cards: tuple[int, ...]  # expected length of each likelihood
    steps: tuple[_Step, ...]
    constant: np.ndarray | None  # set when the result does not depend on evidence at all
    direct: bool = False  # a single step whose dynamic operands are the likelihoods in order


# A term of a symbolic factor: (ref, vars).  ref is an int (index into the work list) or a
# constant ndarray with one axis per var.
_Term = tuple[Any, tuple[str, ...]]


@dataclass
class _Expr:
    out: tuple[str, ...]
    terms: list[_Term] = field(default_factory=list)

    def is_const(self) -> bool:
        return all(not isinstance(ref, int) for ref, _ in self.terms)


class CompiledNetwork:
    """Numpy factors of a :class:`NetworkSpec` and exact inference with virtual evidence.

    ``factors[k]`` is node ``names[k]``'s CPT as an array with axes ``(node, *parents)``;
    ``names`` is a topological order.  :meth:`posterior` compiles, once per (query, set of
    evidenced nodes), a variable-elimination plan: barren nodes are pruned, everything that
    does not depend on the evidence is pre-computed, and the rest becomes a few
    ``np.einsum`` calls (tiny steps fused), so an update costs microseconds.
    """

    def __init__(self, spec: NetworkSpec, names: tuple[str, ...], factors: tuple[np.ndarray, ...]):
        self.spec = spec
        self.names = names
        self.factors = factors
        self.index = {nm: k for k, nm in enumerate(names)}
        nodes = {node.name: node for node in spec.nodes}
        self.states: dict[str, tuple[str | int | float, ...]] = {nm: nodes[nm].states for nm in names}
        self.parents: dict[str, tuple[str, ...]] = {nm: nodes[nm].parents for nm in names}
        self.cards: dict[str, int] = {nm: len(nodes[nm].states) for nm in names}
        self._plans: dict[tuple[tuple[str, ...], frozenset[str]], _Plan] = {}

    # ---------------------------------------------------------------- construction
    @classmethod
    def from_spec(cls, spec: NetworkSpec) -> CompiledNetwork:
        problems = check_network(spec)
        if problems:
            raise NetworkError("\n".join(problems))
        nodes = {node.name: node for node in spec.nodes}
        # Kahn's algorithm, stable with respect to the spec's order.
        indeg = {nm: len(set(nodes[nm].parents)) for nm in nodes}
        kids: dict[str, list[str]] = {nm: [] for nm in nodes}
        for node in spec.nodes:
            for p in dict.fromkeys(node.parents):
                kids[p].append(node.name)
        ready = [nm for nm in nodes if indeg[nm] == 0]
        order: list[str] = []
        while ready:
            nm = ready.pop(0)
            order.append(nm)
            for c in kids[nm]:
                indeg[c] -= 1
                if indeg[c] == 0:
                    ready.append(c)
        factors = []
        for nm in order:
            node = nodes[nm]
            shape = (node.cardinality, *(nodes[p].cardinality for p in node.parents))
            f = np.ascontiguousarray(node.cpt.reshape(shape))
            f.setflags(write=False)
            factors.append(f)
        return cls(spec, tuple(order), tuple(factors))

    # ---------------------------------------------------------------- queries
    def posterior(self, query: str, likelihoods: Mapping[str, np.ndarray]) -> np.ndarray:
        """p(query | evidence) as a vector over ``query``'s states.

        ``likelihoods`` maps node names to non-negative vectors over their states (virtual
        evidence; one-hot for hard evidence); a likelihood on ``query`` itself is included.
        Raises :class:`NetworkError` if the evidence has probability zero or a likelihood
        has the wrong length; negative or non-finite likelihoods are a caller error that is
        caught only when it makes the result invalid (use :meth:`check_likelihoods`).
        """
        key = ((query,), frozenset(likelihoods))
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plan(key)
        return self._run(plan, likelihoods)

    def posterior_all(self, likelihoods: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Posterior of every node (in topological order) given the same evidence."""
        total = math.prod(self.cards.values())
        if total <= JOINT_LIMIT and len(self.names) <= len(_LETTERS):
            key = (self.names, frozenset(likelihoods))
            plan = self._plans.get(key)
            if plan is None:
                plan = self._plan(key)
            joint = self._run(plan, likelihoods)
            axes = tuple(range(joint.ndim))
            return {
                nm: joint.sum(axis=axes[:k] + axes[k + 1 :]) for k, nm in enumerate(self.names)
            }
        return {nm: self.posterior(nm, likelihoods) for nm in self.names}

    def joint(self, likelihoods: Mapping[str, np.ndarray]) -> np.ndarray:
        """The normalised joint over all nodes, axes in :attr:`names` order (small networks only)."""
        if len(self.names) > len(_LETTERS):
            raise NetworkError(f"joint(): more than {len(_LETTERS)} nodes")
        key = (self.names, frozenset(likelihoods))
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plan(key)
        return self._run(plan, likelihoods)

    def check_likelihoods(self, likelihoods: Mapping[str, np.ndarray]) -> None:
        """Raise :class:`NetworkError` unless every likelihood is a finite, non-negative vector
        of the right length for a known node."""
        for nm, lik in likelihoods.items():
            if nm not in self.index:
                raise NetworkError(f"likelihood given for unknown node {nm!r} of network {self.spec.name!r}")
            arr = np.asarray(lik, dtype=np.float64)
            if arr.shape != (self.cards[nm],):
                raise NetworkError(
                    f"likelihood for {nm!r} has shape {arr.shape}, expected ({self.cards[nm]},)"
                )
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise NetworkError(f"likelihood for {nm!r} must be finite and non-negative, got {arr}")

    # ---------------------------------------------------------------- execution
    def _run(self, plan: _Plan, likelihoods: Mapping[str, np.ndarray]) -> np.ndarray:
        if plan.constant is not None:
            return plan.constant.copy()
        try:
            work = [likelihoods[nm] for nm in plan.evidence]
            for x, card in zip(work, plan.cards):
                if len(x) != card:  # einsum would broadcast a length-1 vector silently
                    raise ValueError
            if plan.direct:  # one step over all the likelihoods in order
                subs, _, consts = plan.steps[0]
                res = np.einsum(subs, *work, *consts)
            else:
                einsum = np.einsum
                for subs, dyn, consts in plan.steps:
                    work.append(einsum(subs, *[work[i] for i in dyn], *consts))
                res = work[-1]
        except (ValueError, TypeError):
            self.check_likelihoods(likelihoods)  # raises with a precise message
            raise
        z = res.sum()
        if not 0.0 < z < math.inf:
            raise NetworkError(
                f"evidence on {', '.join(plan.evidence)} has probability {z} in network "
                f"{self.spec.name!r}; likelihoods must be non-negative and not all-zero on "
                f"the states the network allows"
            )
        return res / z  # not in place: einsum may return a view of an operand

    # ---------------------------------------------------------------- compilation
    def _plan(self, key: tuple[tuple[str, ...], frozenset[str]]) -> _Plan:
        output, evset = key
        for nm in (*output, *evset):
            if nm not in self.index:
                raise NetworkError(f"network {self.spec.name!r} has no node {nm!r}")
        plan = self._compile(output, tuple(sorted(evset, key=self.index.__getitem__)))
        if len(self._plans) >= PLAN_CACHE_SIZE:
            self._plans.clear()
        self._plans[key] = plan
        return plan

    def _compile(self, output: tuple[str, ...], evidence: tuple[str, ...]) -> _Plan:
        cards = self.cards
        # 1. Keep only ancestors of the query and evidence: the rest are barren (sum to 1).
        keep: set[str] = set()
        todo = [*output, *evidence]
        while todo:
            v = todo.pop()
            if v not in keep:
                keep.add(v)
                todo.extend(self.parents[v])
        # 2. Initial symbolic factors: CPTs (constants) and likelihoods (work slots).
        factors: list[_Expr] = []
        for nm in self.names:
            if nm in keep:
                vars_ = (nm, *self.parents[nm])
                factors.append(_Expr(vars_, [(self.factors[self.index[nm]], vars_)]))
        for slot, nm in enumerate(evidence):
            factors.append(_Expr((nm,), [(slot, (nm,))]))
        steps: list[_Step] = []
        n_slots = len(evidence)

        def space(vars_: Iterable[str]) -> int:
            return math.prod(cards[v] for v in set(vars_))

        def all_vars(terms: list[_Term]) -> set[str]:
            return {v for _, vs in terms for v in vs}

        def emit(terms: list[_Term], out: tuple[str, ...]) -> _Term:
            """Materialise einsum(terms) -> out: at compile time if constant, else as a step."""
            nonlocal n_slots
            consts = [(r, vs) for r, vs in terms if not isinstance(r, int)]
            dyns = [(r, vs) for r, vs in terms if isinstance(r, int)]
            if len(consts) > 1 or (consts and not dyns):
                # Fold the constant operands into one, summing out what only they carry.
                dyn_vars = all_vars(dyns)
                cvars = sorted(all_vars(consts), key=self.index.__getitem__)
                cout = tuple(v for v in cvars if v in out or v in dyn_vars) if dyns else out
                consts = [(_contract(consts, cout), cout)]
            if not dyns:
                return consts[0][0], out
            ordered = sorted(all_vars(dyns + consts), key=self.index.__getitem__)
            letters = {v: _LETTERS[i] for i, v in enumerate(ordered)}
            subs = ",".join("".join(letters[v] for v in vs) for _, vs in dyns + consts)
            subs += "->" + "".join(letters[v] for v in out)
            steps.append((subs, tuple(r for r, _ in dyns), tuple(np.ascontiguousarray(r) for r, _ in consts)))
            n_slots += 1
            return n_slots - 1, out

        def materialise(e: _Expr) -> _Expr:
            if len(e.terms) == 1 and e.terms[0][1] == e.out:
                return e
            return _Expr(e.out, [emit(e.terms, e.out)])

        def step_cost(terms: list[_Term], out: tuple[str, ...]) -> float:
            dyns = [vs for r, vs in terms if isinstance(r, int)]
            if not dyns:
                return 0.0  # computed at compile time
            live = {v for vs in dyns for v in vs} | set(out)
            nop = len(dyns) + any(not isinstance(r, int) for r, _ in terms)
            return _einsum_cost(nop, space(live))

        def combine(group: list[_Expr], out: tuple[str, ...]) -> _Expr:
            # Fuse each composite member into this step, or materialise it as its own
            # step, whichever the cost model says is cheaper (greedy, largest first).
            terms = [t for e in group if len(e.terms) == 1 and e.terms[0][1] == e.out for t in e.terms]
            composites = [e for e in group if not (len(e.terms) == 1 and e.terms[0][1] == e.out)]
            composites.sort(key=lambda e: -space(all_vars(e.terms)))
            for i, e in enumerate(composites):
                rest = [t for c in composites[i + 1 :] for t in c.terms]
                fused = step_cost(terms + e.terms + rest, out)
                separate = step_cost(e.terms, e.out) + step_cost([*terms, (0, e.out), *rest], out)
                if e.is_const() or fused <= separate:
                    terms += e.terms
                else:
                    terms += materialise(e).terms
            e = _Expr(out, terms)
            if e.is_const():
                e = _Expr(out, [emit(terms, out)])
            return e

        # 3. Eliminate the non-output variables, greedily by size of the factor created.
        out_set = set(output)
        remaining = sorted(keep - out_set, key=self.index.__getitem__)
        while remaining:
            best = None
            for v in remaining:
                scope = set().union(*(f.out for f in factors if v in f.out))
                cost = space(scope)
                if best is None or cost < best[0]:
                    best = (cost, v)
            assert best is not None
            v = best[1]
            remaining.remove(v)
            group = [f for f in factors if v in f.out]
            factors = [f for f in factors if v not in f.out]
            scope = set().union(*(f.out for f in group)) - {v}
            out = tuple(sorted(scope, key=self.index.__getitem__))
            factors.append(combine(group, out))
        # 4. Multiply what is left into the output.
        final = combine(factors, output)
        if final.is_const():
            const = np.array(final.terms[0][0], dtype=np.float64)
            const = const / const.sum()
            const.setflags(write=False)
            return _Plan(output, evidence, tuple(cards[v] for v in evidence), (), const)
        if not (len(final.terms) == 1 and final.terms[0] == (n_slots - 1, output) and steps):
            emit(final.terms, output)
        direct = len(steps) == 1 and steps[0][1] == tuple(range(len(evidence)))
        return _Plan(output, evidence, tuple(cards[v] for v in evidence), tuple(steps), None, direct)


def _einsum_cost(nop: int, space: int) -> float:
    """Rough cost in microseconds of one ``np.einsum`` call (numpy 2.x, measured): a fixed
    overhead, plus a per-element cost that is much higher past three operands, where numpy
    leaves its specialised kernels for the generic one."""
    if nop <= 3:
        return 1.4 + 0.0016 * space
    return 1.4 + 0.3 * (nop - 3) + 0.008 * space


def _contract(terms: list[_Term], out: tuple[str, ...]) -> np.ndarray:
    """einsum of constant terms, at compile time (letters assigned locally)."""
    vars_ = sorted({v for _, vs in terms for v in vs})
    if len(vars_) > len(_LETTERS):
        raise NetworkError(f"elimination step over {len(vars_)} variables exceeds einsum's {len(_LETTERS)} letters")
    letters = {v: _LETTERS[i] for i, v in enumerate(vars_)}
    subs = ",".join("".join(letters[v] for v in vs) for _, vs in terms) + "->" + "".join(letters[v] for v in out)
    return np.einsum(subs, *[r for r, _ in terms], optimize=len(terms) > 2)
