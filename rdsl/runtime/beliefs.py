"""Beliefs at run time: one network per slot (or one chain over all slots), fed by channels.

A recognised act with confidence c enters as virtual evidence on its observation
node: c on the recognised value, (1-c)/(k-1) on each other (see
`rdsl.compiler.networks.virtual_evidence`). Evidence accumulates until the game says
`reset`; recognitions on a leaf with one parent enter as messages to the parent, so
repeated ones are independent observations (docs/runtime.md).
"""

from __future__ import annotations

import math
from functools import partial, reduce
from operator import add, mul
from typing import cast

import numpy as np

from rdsl.compiler.networks import CompiledNetwork, NetworkError, belief_network, belief_template
from rdsl.runtime.evaluate import GameRuntimeError
from rdsl.semantics.model import BeliefSpec

# A slot's product of messages is scaled back up by an exact power of two once its largest value
# falls below TINY: posteriors normalise, so nothing changes but that it never underflows (runs
# that never get there keep their bytes). Messages are at most 1, so it never overflows.
TINY = 2.0 ** -256

template_spec = belief_template  # the names the benchmarks and tests know
chained_spec = belief_network


def compile_network(spec: BeliefSpec) -> CompiledNetwork:
    return CompiledNetwork.from_spec(belief_network(spec))


class BeliefTracker:
    """The belief over one sequence: per-slot evidence, posteriors, the estimate and its score."""

    def __init__(self, spec: BeliefSpec, enabled_channels: frozenset[int], net: CompiledNetwork | None = None):
        self.spec = spec
        self.slots = spec.slots
        self.chained = bool(spec.chains)
        self.net = net or compile_network(spec)
        self.lift = _lifts(spec)
        self.star = _star(spec, self.lift)
        self.cards = {n.name: len(n.states) for n in spec.nodes}
        self.to_element = spec.to_element
        self.element_values = [spec.element.value(i) for i in range(spec.element.size)]  # names or numbers
        # per enabled channel: act index -> (observed node, value index, the observe's index)
        self.routes: dict[int, dict[int, tuple[str, int, int]]] = {}
        for k, o in enumerate(spec.observes):
            if o.channel not in enabled_channels:
                continue
            for act, value in zip(o.acts, o.values):
                self.routes.setdefault(o.channel, {})[act] = (o.node, value, k)
        self.nodes = [n.name for n in spec.nodes]
        self.node_index = {n: i for i, n in enumerate(self.nodes)}
        # the star shortcut keeps its evidence in Python lists: a slot has a handful of
        # states, where numpy's per-call cost is most of the work
        if self.star is not None:
            self._prior = self.star.tolist()
            self._row_sum = _row_sum(len(self._prior))
            self._rows = {node: [row.tolist() for row in cpt] for node, (_, cpt) in self.lift.items()}
        # evidence[node] is [slots × states]: the product of the likelihoods entered per slot
        self.evidence = {n: np.ones((self.slots, k)) for n, k in self.cards.items()}
        self.has = np.zeros((self.slots, len(self.cards)), dtype=bool)
        self.reset()

    def reset(self) -> None:
        if self.star is not None:
            self._ev: list[list[float] | None] = [None] * self.slots  # per slot: the product of its messages
            self._tops: list[tuple[int, float] | None] = [None] * self.slots  # per slot: (argmax, its posterior)
        else:
            for ev in self.evidence.values():
                ev.fill(1.0)
            self.has.fill(False)
        self._posts: list[np.ndarray | None] = [None] * self.slots
        self._cache: tuple | None = None

    def observes(self, channel: int, act: int) -> bool:
        route = self.routes.get(channel)
        return route is not None and act in route

    def observe(self, slot: int, channel: int, act: int, confidence: float) -> bool:
        """Enter one recognition as virtual evidence; False when it does not concern this belief."""
        return self.observe_many([(slot, channel, act, confidence)]) > 0

    def route(self, channel: int, act: int):
        """Where a recognition goes: (node, value index), or None when this belief does not observe it."""
        r = self.routes.get(channel)
        return r.get(act) if r is not None else None

    def observe_many(self, observations: list[tuple[int, int, int, float]]) -> int:
        """Enter recognitions (slot, channel, act, confidence) at once; returns how many concerned this belief.

        A recognition on a leaf node with one parent enters as its message to the parent,
        Σ_x p(x | parent) · likelihood(x): exact, and it makes repeated recognitions
        independent observations. On any other node the likelihoods multiply on the node.
        """
        by_node: dict[str, list] = {}
        for slot, channel, act, conf in observations:
            route = self.routes.get(channel, {}).get(act)
            if route is None or not 0 <= slot < self.slots:
                continue
            by_node.setdefault(route[0], []).append((slot, route[1], conf, False))
        used = 0
        for node, obs in by_node.items():
            slots, values, confs, against = zip(*obs)
            self.enter(node, slots, values, confs, against)
            used += len(obs)
        return used

    def enter_groups(self, groups: dict[str, list[tuple[int, int, float, bool]]]) -> None:
        """Routed recognitions, node by node in the dict's order (products of floats depend on
        their order): node -> [(slot, value index, confidence, against)]."""
        for node, group in groups.items():
            if self.star is not None:
                self._enter_star(node, group)
            else:
                slots, values, confs, against = zip(*group)
                self.enter(node, slots, values, confs, against)

    def enter(self, node: str, slots, values, confidences, against=None) -> None:
        """Recognitions of one node, at once: slots, value indices and confidences side by side.

        A recognition of confidence c is evidence c on its value and (1 − c)/(k − 1) on each other
        one; one `against` its value (a "no" to "did you say X?") is 1 − c on the value and c on each
        other one, so it lowers the value whatever k is."""
        if against is None:
            against = [False] * len(slots)
        if self.star is not None:
            self._enter_star(node, zip(slots, values, confidences, against))
            return
        k = self.cards[node]
        slots, values, conf = np.array(slots), np.array(values), np.array(confidences, dtype=float)
        neg = np.array(against, dtype=bool)
        n = len(slots)
        other = (1.0 - conf) / (k - 1) if k > 1 else np.ones_like(conf)
        other = np.where(neg, conf, other)
        conf = np.where(neg, 1.0 - conf, conf)
        lifted = self.lift.get(node)
        if lifted is not None:
            target, cpt = lifted
            msg = other[:, None] + (conf - other)[:, None] * cpt[values]
        else:
            target = node
            msg = np.repeat(other[:, None], k, axis=1)
            msg[np.arange(n), values] = conf
        ev = self.evidence[target]
        if len(set(slots.tolist())) == n:
            ev[slots] *= msg
            _rescale(ev, slots)
        else:  # the same slot twice in one batch: one message at a time, as the star path takes them
            for i in range(n):
                ev[slots[i]] *= msg[i]
                _rescale(ev, slots[i:i + 1])
        self.has[slots, self.node_index[target]] = True
        self._cache = None

    def _enter_star(self, node: str, group) -> None:
        """`enter` on the star shortcut: the arithmetic of the arrays in `enter`, element by
        element, so both give equal floats."""
        k, rows, ev, tops = self.cards[node], self._rows.get(node), self._ev, self._tops
        for slot, v, c, against in group:
            if against:
                o, c = c, 1.0 - c
            else:
                o = (1.0 - c) / (k - 1) if k > 1 else 1.0
            cur = ev[slot]
            if rows is not None:
                d = c - o
                row = rows[v]
                ev[slot] = [o + d * x for x in row] if cur is None else [a * (o + d * x) for a, x in zip(cur, row)]
            else:
                msg = [o] * k
                msg[v] = c
                ev[slot] = msg if cur is None else [a * b for a, b in zip(cur, msg)]
            m = max(ev[slot])
            if 0.0 < m < TINY:
                e = -math.frexp(m)[1]
                ev[slot] = [math.ldexp(x, e) for x in ev[slot]]
            tops[slot] = None
        self._cache = None

    def posteriors(self) -> list[np.ndarray | None]:
        """The estimate node's posterior in every slot that has evidence (None elsewhere)."""
        if self.star is not None:  # every message landed on the estimate node
            if self._cache is None:
                self._summarise_star()
            return [np.array(self._normalised(e)) if e is not None else None for e in self._ev]
        if self._cache is not None:
            return self._posts
        q = self.spec.estimate
        observed = cast(np.ndarray, self.has.any(axis=1))  # an array (numpy's stubs say bool or array)
        if self.chained:
            evidence = {f"{n}[{i}]": self.evidence[n][i] for i in range(self.slots) for j, n in enumerate(self.nodes)
                        if self.has[i, j]}
            posts = [self._posterior(f"{q}[{i}]", evidence) if observed[i] else None for i in range(self.slots)]
        else:
            posts = []
            for i in range(self.slots):
                ev = {n: self.evidence[n][i] for j, n in enumerate(self.nodes) if self.has[i, j]}
                posts.append(self._posterior(q, ev) if ev else None)
        self._posts = posts
        values, probs = [], []
        to_element, element_values = self.to_element, self.element_values
        for post in posts:
            if post is None:
                continue
            best = int(post.argmax())
            element = to_element[best]
            if element >= 0:
                values.append(element_values[element])
                probs.append(float(post[best]))
        self._cache = (tuple(values), math.prod(probs) if probs else 0.0)
        return posts

    def _normalised(self, e: list[float]) -> list[float]:
        p = list(map(mul, self._prior, e))
        z = self._row_sum(p)  # not 0: `_summarise_star` has already refused contradictory evidence
        return [x / z for x in p]

    def _contradiction(self, slot: int, z: float) -> GameRuntimeError:
        return GameRuntimeError(
            f"the evidence in slot {slot + 1} of belief '{self.spec.name}' has probability {z}: recognitions that "
            "contradict each other where a CPT has zeros (such as confusion(1.0) with a confidence of 1)")

    def _summarise_star(self) -> None:
        """The estimate and score from per-slot (argmax, posterior), recomputing only changed slots."""
        values, probs = [], []
        to_element, element_values, tops, prior = self.to_element, self.element_values, self._tops, self._prior
        row_sum = self._row_sum
        for i, e in enumerate(self._ev):
            if e is None:
                continue
            top = tops[i]
            if top is None:
                # argmax and max of the normalised row, as numpy's argmax over p / z gives them,
                # dividing once: x -> x / z is monotone, so only a smaller value before the
                # maximum can round to the same quotient (and then it is the first maximum)
                p = list(map(mul, prior, e))
                z = row_sum(p)
                if not 0.0 < z < math.inf:
                    raise self._contradiction(i, z)
                m = max(p)
                b = p.index(m)
                m /= z
                if b and max(p[:b]) / z == m:
                    b = next(j for j in range(b) if p[j] / z == m)
                top = tops[i] = (b, m)
            element = to_element[top[0]]
            if element >= 0:
                values.append(element_values[element])
                probs.append(top[1])
        self._cache = (tuple(values), math.prod(probs) if probs else 0.0)

    def _posterior(self, node: str, evidence: dict) -> np.ndarray:
        try:
            return self.net.posterior(node, evidence)
        except NetworkError as e:  # evidence the network rules out: the game's doing, not a bug
            raise GameRuntimeError(f"belief '{self.spec.name}': {e}") from None

    def estimate(self) -> tuple:
        """The most probable value of each observed slot, dropping values outside the element domain."""
        return self._summary()[0]

    def score(self) -> float:
        """b(s) = ∏ p(X_i = estimate_i) over the estimated slots (the paper's belief, unnormalised over s)."""
        return self._summary()[1]

    def _summary(self) -> tuple:
        """(estimate, score), computed when evidence has changed since the last call."""
        if self._cache is None:
            self._summarise_star() if self.star is not None else self.posteriors()
        assert self._cache is not None  # each of the two sets it
        return self._cache


def _rescale(ev: np.ndarray, slots: np.ndarray) -> None:
    """Rows of `ev` whose largest value fell below TINY, multiplied by an exact power of two."""
    top = ev[slots].max(axis=1)
    small = (top < TINY) & (top > 0.0)
    if small.any():
        for s, m in zip(slots[small].tolist(), top[small].tolist()):
            ev[s] = np.ldexp(ev[s], -math.frexp(m)[1])


def _row_sum(k: int):
    """Σ p over k states as numpy sums a row, so both paths give equal floats: in order below
    8 states (builtin `sum` compensates from Python 3.12 on), pairwise from 8."""
    if k < 8:
        return partial(reduce, add)  # a C-level call
    return lambda p: float(np.add.reduce(np.array(p)))


def _observed(spec: BeliefSpec) -> set[str]:
    return {o.node for o in spec.observes} | {a.node for a in spec.afters}


def _lifts(spec: BeliefSpec) -> dict[str, tuple[str, np.ndarray]]:
    """Observed leaf nodes with one parent: (parent, CPT rows by the leaf's value). A node is observed by a
    channel's `observe` or by a sub-game's `observe … after` (docs/design/hierarchy.md §2.6)."""
    observed = _observed(spec)
    has_children = {p for n in spec.nodes for p in n.parents} | {parent for _, parent, _ in spec.chains}
    chained = {child for child, _, _ in spec.chains}
    lifts = {}
    for n in spec.nodes:
        if n.name in observed and n.name not in has_children | chained and len(n.parents) == 1:
            lifts[n.name] = (n.parents[0], np.array(n.cpt, dtype=float))
    return lifts


def _star(spec: BeliefSpec, lifts: dict) -> np.ndarray | None:
    """When the estimate node is the root and every observation lifts onto it, the posterior
    is its prior times the messages: exact, and a few vector operations per turn."""
    by_name = {n.name: n for n in spec.nodes}
    root = by_name[spec.estimate]
    observed = _observed(spec)
    if spec.chains or root.parents or any(lifts.get(n, (None,))[0] != root.name for n in observed if n != root.name):
        return None
    return np.array([row[0] for row in root.cpt], dtype=float)
