"""The environment core: one dialogue of any compiled game, `reset(seed)` then `step(act)`.

A turn: the system act's reward and effects; the simulated user's response (a
sequence of user acts, coherent with the game's probability, otherwise one random
user act); every act through each channel that carries it (mis-recognised with
the channel's error rate, a confidence drawn from its right/wrong distribution);
the beliefs updated from the channels the run enables; the perceived acts' effects;
the end-of-turn effects; the `becomes` rewards whose condition turned true; then the
new relational state. Every draw comes from one
numpy Generator seeded at `reset`.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Sequence
from functools import partial
from itertools import repeat
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rdsl.compiler.game import CompiledGame
from rdsl.runtime.beliefs import BeliefTracker
from rdsl.runtime.draws import Draws
from rdsl.runtime.evaluate import Compiler, Context, GameRuntimeError


@dataclass(frozen=True)
class Recognition:
    channel: int
    said: int  # the user act performed
    heard: int  # the user act recognised
    confidence: float
    position: int  # index of the act within the user's turn


@dataclass
class TurnRecord:
    """What happened in one turn, for traces and Table-2-style printing."""

    state: int
    form: int
    act: int
    said: list[int] = field(default_factory=list)
    recognitions: list[Recognition] = field(default_factory=list)
    perceived: list[int] = field(default_factory=list)
    reward: float = 0.0


def parse_channels(game: CompiledGame, spec: str | None) -> frozenset[int]:
    """`joint` (every channel), a channel name, or a comma-separated subset."""
    names = [c.name for c in game.model.channels]
    if spec in (None, "", "joint", "all"):
        return frozenset(range(len(names)))
    chosen = set()
    for part in spec.split(","):
        part = part.strip()
        if part not in names:
            raise ValueError(f"unknown channel {part!r}; the game's channels are {', '.join(names) or 'none'} (or 'joint')")
        chosen.add(names.index(part))
    return frozenset(chosen)


class DialogueEnv:
    """One simulated dialogue at a time over a compiled game.

    `reset(seed)` returns the initial state id; `step(act)` takes a system act index
    allowed in the current state and returns `(state, reward, done)`. `mask` is the
    allowed-act row of the current state; `truncated` tells a dialogue cut at `max_turns`.
    """

    def __init__(self, game: CompiledGame, channels: str | frozenset[int] | None = None, max_turns: int | None = None,
                 trace: bool = True, noise: bool = True):
        self.game = game
        self.trace = trace
        self.noise = noise  # False: every channel hears each act it carries right, with confidence 1
        m = game.model
        self.model = m
        self.space = game.space
        self.mask_table = game.mask
        self.channels = channels if isinstance(channels, frozenset) else parse_channels(game, channels)
        learning = dict(m.learning)
        self.max_turns = int(max_turns or (learning["max_turns"][0] if "max_turns" in learning else 100))
        c = Compiler(m)
        n_sys, n_user = len(m.system_acts), len(m.user_acts)

        def rules(trigger: str, n: int):
            table: list[list] = [[] for _ in range(n)]
            for r in m.rules:
                if r.trigger == trigger:
                    when = c.expr(r.when) if r.when is not None else None
                    body = c.block(r.body)
                    for act, binds in zip(r.acts, r.binds):
                        table[act].append((dict(binds), when, body))  # shared: bodies never keep locals
            return table

        self.on_system = rules("system", n_sys)
        self.on_user = rules("user", n_user)
        self.on_turn = [(c.expr(r.when) if r.when is not None else None, c.block(r.body)) for r in m.rules if r.trigger == "turn"]
        self.on_start = [c.block(r.body) for r in m.rules if r.trigger == "start"]
        self.responses: list[list] = [[] for _ in range(n_sys)]
        for r in m.user.responses:
            when = c.expr(r.when) if r.when is not None else None
            body = c.block(r.body)
            for act, binds in zip(r.acts, r.binds):
                self.responses[act].append((dict(binds), when, body))
        self.otherwise = c.block(m.user.otherwise)
        self.user_start = c.block(m.user.on_start)
        self.coherence = m.user.coherence
        self.silence = m.user.silence
        self.turn_reward = c.expr(m.reward.turn) if m.reward.turn is not None else None
        self.goal_reward = c.expr(m.reward.goal) if m.reward.goal is not None else None
        self.becomes = [(c.expr(cond), c.expr(value)) for cond, value in m.reward.becomes]
        self._held: list[bool] = []  # each `becomes` condition at the end of the last turn
        self.act_rewards: dict[tuple[str, int], list] = {}
        for side, acts, value in m.reward.acts:
            f = c.expr(value)
            for a in acts:
                self.act_rewards.setdefault((side, a), []).append(f)
        self.system_rewards = [self.act_rewards.get(("system", a), []) for a in range(n_sys)]
        self.user_rewards = [self.act_rewards.get(("user", a), []) for a in range(n_user)]
        self._mask_rows = self.mask_table.tolist()  # indexed once per turn: lists beat numpy there
        self._n_acts = n_sys
        self.belief_start = {b.name: (c.expr(b.start) if b.start is not None else None) for b in m.beliefs}
        # channels: which carry each user act, and what each act may be mistaken for
        self.carriers: list[list[int]] = [[] for _ in range(n_user)]
        self.confusions: dict[tuple[int, int], list[int]] = {}
        for ci, ch in enumerate(m.channels):
            carried = list(ch.carries)
            for u in carried:
                self.carriers[u].append(ci)
                same = [v for v in carried if v != u and m.user_acts[v].name == m.user_acts[u].name]
                self.confusions[(ci, u)] = same or [v for v in carried if v != u]
        self.goal = m.goal
        self.trackers = {b.name: BeliefTracker(b, self.channels) for b in m.beliefs}
        self._trackers = list(self.trackers.values())
        self._limits = [t.slots for t in self._trackers]
        self._start_fns = [self.belief_start[n] for n in self.trackers]
        self._n_channels = len(m.channels)
        self._plan_channels()
        self._index_forms()
        self.rng = Draws(np.random.default_rng(0))
        self._plans_for: Draws | None = None
        self.ctx: Context | None = None
        self.history: list[TurnRecord] = []

    # ------------------------------------------------------------ the API
    def reset(self, seed: int | np.random.Generator | None = None) -> int:
        if isinstance(seed, Draws):
            self.rng = seed
        elif isinstance(seed, np.random.Generator):
            self.rng = Draws(seed)
        elif seed is not None:
            self.rng = Draws(np.random.default_rng(seed))
        ctx = Context(len(self.model.fields))
        ctx.rng = self.rng
        ctx.vars = {v.name: v.init for v in self.model.variables}
        for tracker in self.trackers.values():
            tracker.reset()
        ctx.beliefs = dict(self.trackers)
        if self._plans_for is not self.rng:
            self._bind_draws()
        self.ctx = ctx
        for body in self.on_start:
            body(ctx)
        self.user_start(ctx)
        self.turns = 0
        self.done = False
        self.truncated = False
        self.history = []
        self._held = [bool(cond(ctx)) for cond, _ in self.becomes]
        self._locate()
        return self.state

    @property
    def mask(self) -> np.ndarray:
        return self.mask_table[self.form]

    def allowed(self) -> np.ndarray:
        return np.flatnonzero(self.mask_table[self.form])

    def step(self, act: int, user_acts: Sequence[int] | None = None) -> tuple[int, float, bool]:
        """One turn. `user_acts`, when given, is the user's turn (user act indices, possibly
        none) instead of the simulated user's response; it still goes through the channels."""
        if self.ctx is None or self.done:
            raise RuntimeError("call reset() before step(), and again after a dialogue ends")
        if not 0 <= act < self._n_acts or not self._mask_rows[self.form][act]:
            raise ValueError(f"act {act} is not allowed in form {self.model.forms[self.form].name}")
        if user_acts is not None:
            n_user = len(self.model.user_acts)
            user_acts = [int(u) for u in user_acts]
            if any(not 0 <= u < n_user for u in user_acts):
                raise ValueError(f"user acts {user_acts} are not all in 0..{n_user - 1}")
        ctx = self.ctx
        rec = TurnRecord(self.state, self.form, act) if self.trace else None
        reward = 0.0
        if self.turn_reward is not None:
            reward += self.turn_reward(ctx)
        for f in self.system_rewards[act]:
            reward += f(ctx)
        if self.on_system[act]:
            self._fire(self.on_system[act], act)
        said = self._respond(act) if user_acts is None else user_acts
        if rec is not None:
            rec.said = said
        perceived = self._perceive(said, rec)
        on_user, user_rewards = self.on_user, self.user_rewards
        for u, conf in zip(perceived, self._confidences):
            ctx.conf = conf
            for f in user_rewards[u]:
                reward += f(ctx)
            if on_user[u]:
                self._fire(on_user[u], u)
        ctx.conf = 1.0
        ctx.locals = _NO_LOCALS  # bodies restore what `for` binds, so one empty dict serves
        for when, body in self.on_turn:
            if when is None or when(ctx):
                body(ctx)
        if self.becomes:
            reward += self._rising()
        self.turns += 1
        self._locate()
        if self.at_goal:
            self.done = True
            if self.goal_reward is not None:
                reward += self.goal_reward(ctx)
        elif self.turns >= self.max_turns:
            self.done = self.truncated = True
        if rec is not None:
            rec.reward = float(reward)
            self.history.append(rec)
        return self.state, float(reward), self.done

    # ------------------------------------------------------------ the turn
    def _rising(self) -> float:
        """The `becomes` rewards whose condition turned true in this turn."""
        ctx, paid, held = self.ctx, 0.0, self._held
        for k, (cond, value) in enumerate(self.becomes):
            now = bool(cond(ctx))
            if now and not held[k]:
                paid += value(ctx)
            held[k] = now
        return paid

    def _fire(self, rules: list, act: int) -> None:
        ctx = self.ctx
        for binds, when, body in rules:
            ctx.locals = binds
            if when is None or when(ctx):
                body(ctx)
        ctx.locals = _NO_LOCALS

    def _respond(self, act: int) -> list[int]:
        ctx, rng = self.ctx, self.rng
        ctx.said = []
        if rng.random() < self.coherence:
            for binds, when, body in self.responses[act]:
                ctx.locals = binds
                if when is None or when(ctx):
                    body(ctx)
                    break
            else:
                ctx.locals = _NO_LOCALS
                self.otherwise(ctx)
        else:
            ctx.said.append(rng.integers(len(self.model.user_acts)))
        ctx.locals = _NO_LOCALS  # bodies restore what `for` binds, so one empty dict serves
        said, ctx.said = ctx.said, None
        return said

    def _plan_channels(self) -> None:
        """Per user act, what each channel that carries it does: (channel, error, confusions, right, wrong, beliefs)."""
        m = self.model
        if not self.noise:  # perfect recognition: no errors, confidence fixed at 1
            dists = {ci: (("Fixed", (1.0,)), ("Fixed", (1.0,)), 0.0) for ci in range(len(m.channels))}
        else:
            dists = {ci: (ch.right, ch.wrong, ch.error) for ci, ch in enumerate(m.channels)}
        self.plans = []
        for u in range(len(m.user_acts)):
            row = []
            for ci in self.carriers[u]:
                right, wrong, error = dists[ci]
                options = self.confusions[(ci, u)] if error > 0 else []
                heard = {u, *options}
                beliefs = [(b, t.routes[ci]) for b, t in enumerate(self._trackers)
                           if ci in t.routes and heard & t.routes[ci].keys()]
                row.append((ci, error, options, right, wrong, beliefs))
            self.plans.append(row)

    def _sampler(self, dist: tuple) -> Callable[[], float]:
        kind, params = dist
        if kind == "Beta":
            return self.rng.beta_sampler(params[0], params[1])
        if kind == "Uniform":
            return partial(self.rng.uniform, params[0], params[1])
        return repeat(params[0]).__next__

    def _bind_draws(self) -> None:
        """The channel plans with their confidence samplers bound to the current stream."""
        self._plans = [[(ci, error, options, len(options), self._sampler(right), self._sampler(wrong), beliefs)
                        for ci, error, options, right, wrong, beliefs in row] for row in self.plans]
        self._plans_for = self.rng

    def _perceive(self, said: list[int], rec: TurnRecord | None) -> list[int]:
        ctx = self.ctx
        if not said:
            perceived = [self.silence] if self.silence is not None else []
            self._confidences = [1.0] * len(perceived)
            if rec is not None:
                rec.perceived = perceived
            return perceived
        trackers, limits, start_fns = self._trackers, self._limits, self._start_fns
        starts: list[int] | None = None  # evaluated once, and only if a recognition concerns a belief
        counters: list[list[int]] | None = None
        pending: list[dict] | None = None  # per belief: node -> [(slot, value, confidence)], nodes in order of first use
        perceived, confidences = [], []
        random, integers, plans = self.rng.random, self.rng.integers, self._plans
        for pos, u in enumerate(said):
            best, best_conf = u, -1.0
            for ci, error, options, n_options, right, wrong, beliefs in plans[u]:
                if random() < error and n_options:
                    heard, conf = options[integers(n_options)], wrong()
                else:
                    heard, conf = u, right()
                if rec is not None:
                    rec.recognitions.append(Recognition(ci, u, heard, conf, pos))
                for b, routes in beliefs:
                    target = routes.get(heard)
                    if target is None:
                        continue
                    if starts is None:
                        starts = [int(f(ctx)) if f is not None else 0 for f in start_fns]
                        counters = [[0] * self._n_channels for _ in trackers]
                        pending = [{} for _ in trackers]
                    row = counters[b]
                    slot = starts[b] + row[ci]
                    row[ci] += 1
                    if 0 <= slot < limits[b]:
                        group = pending[b].get(target[0])
                        if group is None:
                            group = pending[b][target[0]] = []
                        group.append((slot, target[1], conf))
                if conf > best_conf:
                    best, best_conf = heard, conf
            perceived.append(best)
            confidences.append(best_conf if best_conf >= 0 else 1.0)
        self._confidences = confidences
        if pending is not None:
            for tracker, groups in zip(trackers, pending):
                if groups:
                    tracker.enter_groups(groups)
        if rec is not None:
            rec.perceived = perceived
        return perceived

    def _index_forms(self) -> None:
        """The most specific form depends only on the constrained fields: cache it by their values."""
        forms = self.model.forms
        self.constrained = tuple(sorted({f for form in forms for term in form.terms for f, _ in term}))
        pick = operator.itemgetter(*self.constrained) if self.constrained else (lambda fields: ())
        self._key = (lambda fields: (pick(fields),)) if len(self.constrained) == 1 else pick
        self.form_terms = [[[(f, frozenset(v)) for f, v in term] for term in form.terms] for form in forms]
        self.form_cache: dict[tuple[int, ...], tuple] = {}  # key -> (form, offset, weights, goal holds)
        sizes = [f.domain.size for f in self.model.fields]
        self.radix = []
        for i, form in enumerate(forms):
            weights, w = [], 1
            for f in reversed(form.bound):
                weights.append((f, w))
                w *= sizes[f]
            self.radix.append((self.space.offsets[i], tuple(reversed(weights))))

    def _holds(self, form: int, fields: list[int]) -> bool:
        return any(all(fields[f] in allowed for f, allowed in term) for term in self.form_terms[form])

    def _locate(self) -> None:
        """The current form, state id and whether the goal holds; the first two need only the
        constrained fields, so they are cached by those fields' values."""
        fields = self.ctx.fields
        key = self._key(fields)
        hit = self.form_cache.get(key)
        if hit is None:
            form = next((i for i in self.space.order if self._holds(i, fields)), -1)
            if form < 0:
                raise GameRuntimeError("no logical form holds in the state " + self.describe_fields())
            goal = self.goal is not None and self._holds(self.goal, fields)
            hit = self.form_cache[key] = (form, *self.radix[form], goal)
        form, state, weights, self.at_goal = hit
        for f, w in weights:
            state += fields[f] * w
        self.form = form
        self.state = state

    # ------------------------------------------------------------ reading
    def describe_fields(self) -> str:
        return describe_fields(self.model, self.ctx.fields)

    def variables(self) -> dict[str, Any]:
        return dict(self.ctx.vars)


_NO_LOCALS: dict = {}


def describe_fields(model, fields) -> str:
    """The state as predicates with their values, e.g. `Phase(asking) ∧ Answer(green, 1)`; `fields` holds
    value indices (a list, or the compiled backend's array)."""
    parts = []
    for p in model.predicates:
        values = [model.fields[i].domain.value(int(fields[i])) for i in p.fields]
        parts.append(f"{p.name}({', '.join(_short(v) for v in values)})")
    return " ∧ ".join(parts)


def _short(v: Any) -> str:
    if isinstance(v, tuple):
        return "[" + " ".join(map(str, v)) + "]"
    return str(v)
