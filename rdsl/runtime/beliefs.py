"""Beliefs at run time: one network per slot (or one chain over all slots), fed by channels.

A recognised act with confidence c enters as virtual evidence on its observation
node: c on the recognised value, (1-c)/(k-1) on each other (see
`rdsl.compiler.networks.virtual_evidence`). Repeated observations of one node in
one slot (the user repeats the sequence) multiply their likelihoods, so evidence
accumulates until the game says `reset`.
"""

from __future__ import annotations

import math

import numpy as np

from rdsl.compiler.networks import CompiledNetwork, NetworkSpec, NodeSpec, chain
from rdsl.semantics.model import BeliefSpec


def template_spec(spec: BeliefSpec) -> NetworkSpec:
    nodes = tuple(NodeSpec(n.name, n.states, n.parents, np.array(n.cpt, dtype=float)) for n in spec.nodes)
    return NetworkSpec(spec.name, nodes)


def chained_spec(spec: BeliefSpec) -> NetworkSpec:
    link = {child: parent for child, parent, _ in spec.chains}
    transition = {child: np.array(cpt, dtype=float) for child, _, cpt in spec.chains}
    return chain(template_spec(spec), spec.slots, link, transition)


def compile_network(spec: BeliefSpec) -> CompiledNetwork:
    return CompiledNetwork.from_spec(chained_spec(spec) if spec.chains else template_spec(spec))


class BeliefTracker:
    """The belief over one sequence: per-slot evidence, posteriors, the estimate and its score."""

    def __init__(self, spec: BeliefSpec, enabled_channels: frozenset[int], net: CompiledNetwork | None = None):
        self.spec = spec
        self.slots = spec.slots
        self.chained = bool(spec.chains)
        self.net = net or compile_network(spec)
        self.star = None if self.chained else _star(spec)
        self.cards = {n.name: len(n.states) for n in spec.nodes}
        self.to_element = spec.to_element
        self.element_values = spec.element.values
        # per enabled channel: act index -> (observed node, value index)
        self.routes: dict[int, dict[int, tuple[str, int]]] = {}
        for o in spec.observes:
            if o.channel not in enabled_channels:
                continue
            for act, value in zip(o.acts, o.values):
                self.routes.setdefault(o.channel, {})[act] = (o.node, value)
        self.nodes = [n.name for n in spec.nodes]
        self.node_index = {n: i for i, n in enumerate(self.nodes)}
        self.reset()

    def reset(self) -> None:
        # evidence[node] is [slots × states]: the product of the likelihoods entered per slot
        self.evidence = {n: np.ones((self.slots, k)) for n, k in self.cards.items()}
        self.has = np.zeros((self.slots, len(self.cards)), dtype=bool)
        self._posts: list[np.ndarray | None] = [None] * self.slots
        self._cache: tuple | None = None

    def observes(self, channel: int, act: int) -> bool:
        route = self.routes.get(channel)
        return route is not None and act in route

    def observe(self, slot: int, channel: int, act: int, confidence: float) -> bool:
        """Enter one recognition as virtual evidence; False when it does not concern this belief."""
        return self.observe_many([(slot, channel, act, confidence)]) > 0

    def observe_many(self, observations: list[tuple[int, int, int, float]]) -> int:
        """Enter recognitions (slot, channel, act, confidence) at once; returns how many concerned this belief."""
        by_node: dict[str, list] = {}
        for slot, channel, act, conf in observations:
            route = self.routes.get(channel, {}).get(act)
            if route is None or not 0 <= slot < self.slots:
                continue
            by_node.setdefault(route[0], []).append((slot, route[1], conf))
        used = 0
        for node, obs in by_node.items():
            k = self.cards[node]
            slots, values, conf = (np.array(x) for x in zip(*obs))
            lik = np.repeat(((1.0 - conf) / (k - 1) if k > 1 else np.ones_like(conf))[:, None], k, axis=1)
            lik[np.arange(len(obs)), values] = conf
            ev = self.evidence[node]
            if len(set(slots.tolist())) == len(obs):
                ev[slots] *= lik
            else:  # the same slot twice in one batch
                np.multiply.at(ev, slots, lik)
            self.has[slots, self.node_index[node]] = True
            used += len(obs)
        if used:
            self._cache = None
        return used

    def posteriors(self) -> list[np.ndarray | None]:
        """The estimate node's posterior in every slot that has evidence (None elsewhere)."""
        if self._cache is not None:
            return self._posts
        q = self.spec.estimate
        observed = self.has.any(axis=1)
        if self.star is not None:
            prior, children = self.star
            p = np.broadcast_to(prior, (self.slots, len(prior)))
            for node, cpt in children.items():
                p = p * (self.evidence[node] @ cpt)
            if q in self.evidence:
                p = p * self.evidence[q]
            p = p / p.sum(axis=1, keepdims=True)
            posts = [p[i] if observed[i] else None for i in range(self.slots)]
        elif self.chained:
            evidence = {f"{n}[{i}]": self.evidence[n][i] for i in range(self.slots) for j, n in enumerate(self.nodes)
                        if self.has[i, j]}
            posts = [self.net.posterior(f"{q}[{i}]", evidence) if observed[i] else None for i in range(self.slots)]
        else:
            posts = []
            for i in range(self.slots):
                ev = {n: self.evidence[n][i] for j, n in enumerate(self.nodes) if self.has[i, j]}
                posts.append(self.net.posterior(q, ev) if ev else None)
        self._posts = posts
        values, probs = [], []
        for post in posts:
            if post is None:
                continue
            best = int(post.argmax())
            element = self.to_element[best]
            if element >= 0:
                values.append(self.element_values[element])
                probs.append(float(post[best]))
        self._cache = (tuple(values), math.prod(probs) if probs else 0.0)
        return posts

    def estimate(self) -> tuple:
        """The most probable value of each observed slot, dropping values outside the element domain."""
        self.posteriors()
        return self._cache[0]

    def score(self) -> float:
        """b(s) = ∏ p(X_i = estimate_i) over the estimated slots (the paper's belief, unnormalised over s)."""
        self.posteriors()
        return self._cache[1]


def _star(spec: BeliefSpec):
    """When the estimate node is the root and every other node its child, the posterior is
    prior × ∏ (likelihood · CPT): exact, and a few vector products instead of elimination."""
    by_name = {n.name: n for n in spec.nodes}
    root = by_name[spec.estimate]
    if root.parents or any(n.parents != (spec.estimate,) for n in spec.nodes if n is not root):
        return None
    prior = np.array([row[0] for row in root.cpt], dtype=float)
    children = {n.name: np.array(n.cpt, dtype=float) for n in spec.nodes if n is not root}
    return prior, children
