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

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from itertools import repeat
from typing import Any

import numpy as np

from rdsl.compiler.game import CompiledGame
from rdsl.compiler.program import Distribution
from rdsl.runtime.beliefs import BeliefTracker
from rdsl.runtime.draws import Draws
from rdsl.runtime.evaluate import Context, GameRuntimeError
from rdsl.runtime.interpreter import Interpreter
from rdsl.semantics.work import WorkLimitError, dialogue_problem

FALSE_ALARM = -2  # a Recognition's `said` when the channel heard an act nobody said


@dataclass(frozen=True)
class Recognition:
    channel: int
    said: int  # the user act performed (-1 when unknown: a live recogniser's report; FALSE_ALARM for none)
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
    afters: list[tuple[int, int, Any]] = field(default_factory=list)  # `observe … after G`: (G, belief, value)


def check_max_turns(game: CompiledGame, max_turns: int) -> None:
    """Refuse a max_turns whose dialogues could outlast the work limit (a signal waits for the dialogue's end)."""
    problem = dialogue_problem(game.work, int(max_turns))
    if problem is not None:
        raise WorkLimitError(f"max_turns {int(max_turns):,}: {problem}")


def parse_channels(game: CompiledGame, spec: str | None) -> frozenset[int]:
    """`joint` (every channel), a channel name, or a comma-separated subset. In a game that invokes sub-games
    each sub-game is a source too (its `observe … after` evidence), numbered after the channels."""
    names = [c.name for c in game.model.channels]
    subgames = [g.name for g in game.model.subgames]
    if spec in (None, "", "joint", "all"):
        return frozenset(range(len(names) + len(subgames)))
    chosen = set()
    for part in spec.split(","):
        part = part.strip()
        if part in names:
            chosen.add(names.index(part))
        elif part in subgames:
            chosen.add(len(names) + subgames.index(part))
        else:
            known = ", ".join(names) or "none"
            more = f" and its sub-games {', '.join(subgames)}" if subgames else ""
            raise ValueError(f"unknown channel {part!r}; the game's channels are {known}{more} (or 'joint')")
    return frozenset(chosen)


class DialogueEnv:
    """One simulated dialogue at a time over a compiled game.

    `reset(seed)` returns the initial state id; `step(act)` takes a system act index
    allowed in the current state and returns `(state, reward, done)`. `mask` is the
    allowed-act row of the current state; `truncated` tells a dialogue cut at `max_turns`.
    """

    def __init__(self, game: CompiledGame, channels: str | frozenset[int] | None = None, max_turns: int | None = None,
                 trace: bool = True, noise: bool = True, live: bool = False):
        self.game = game
        self.trace = trace
        self.noise = noise  # False: every channel hears each act it carries right, with confidence 1
        # live: no simulated user; each turn's recognitions come from real recognisers (`step(act, heard=...)`),
        # and a reward that reads what only the simulated user knows is not computed (it is unknown)
        self.live = live
        self.model = game.model
        self.space = game.space
        self.mask_table = game.mask
        self.channels = channels if isinstance(channels, frozenset) else parse_channels(game, channels)
        self.max_turns = int(max_turns or game.program.max_turns)
        check_max_turns(game, self.max_turns)
        # everything derived from the game is built once per game and shared: this object holds one dialogue
        self.run = run = Interpreter.of(game)
        self.trackers = {b.name: BeliefTracker(b, self.channels, net)
                         for b, net in zip(game.program.beliefs, run.networks)}
        self._trackers = list(self.trackers.values())
        self._slots = [t.slots for t in self._trackers]
        self.plans = run.plans(self.channels, noise, [t.routes for t in self._trackers])
        self.alarms = run.alarms(self.channels, noise, [t.routes for t in self._trackers])
        self._mask_rows = run.mask_rows
        n_channels = len(game.program.channels)
        self._n_sources = n_channels + len(run.subgame_names)  # the slot counters: channels, then sub-games
        self._after_routes = [row if n_channels + g in self.channels else [] for g, row in enumerate(run.afters)]
        self._after: int | None = None  # the sub-game whose invocation this turn's finish() closes
        self._partial: tuple | None = None  # begin()'s turn, until finish()
        self._invoking = run.invoking  # the system acts that invoke a sub-game, which step() refuses
        self._params: Mapping[str, Any] | None = None  # the parameters of the dialogue reset() is starting
        self.rng = Draws(np.random.default_rng(0))
        self._plans_for: Draws | None = None
        self.ctx: Context | None = None
        self.history: list[TurnRecord] = []
        self._held: list[bool] = []  # each `becomes` condition at the end of the last turn

    # ------------------------------------------------------------ the API
    def reset(self, seed: int | np.random.Generator | Draws | None = None,
              params: Mapping[str, Any] | None = None) -> int:
        """A new dialogue. `params` sets the game's parameters (by name; an enumeration's value by its name), after
        the variables' initial values and before the `on start` rules: what an invocation passes."""
        self._params = params  # read by _reset (whose signature subclasses keep)
        try:
            return self._reset(seed)
        except GameRuntimeError as e:  # the turn it happened in: 0, the start
            e.turn = 0 if e.turn is None else e.turn
            raise

    def step(self, act: int, user_acts: Sequence[int] | None = None,
             heard: Sequence[Recognition] | None = None) -> tuple[int, float, bool]:
        """One turn. `user_acts`, when given, is the user's turn (user act indices, possibly
        none) instead of the simulated user's response; it still goes through the channels.
        `heard` (a live environment's only input) is what the recognisers reported instead:
        the channels are not simulated. The reward is NaN when it cannot be known.
        An act that invokes a sub-game is refused: rdsl.runtime.hierarchy runs it (begin, the
        sub-game's dialogue, finish)."""
        return self._turn(act, user_acts, heard, _STEP, None)

    def begin(self, act: int) -> None:
        """The first part of a turn (docs/design/hierarchy.md §2.6, step 1): the act checked, the turn's reward
        and the act's own rewards, which come before it changes anything. `finish(act)` completes the turn."""
        self._turn(act, None, None, _BEGIN, None)

    def finish(self, act: int, outcomes: Mapping[str, Any] | None = None, user_acts: Sequence[int] | None = None,
               heard: Sequence[Recognition] | None = None) -> tuple[int, float, bool]:
        """The rest of the turn begun by `begin(act)`: for an invoking act, `outcomes` (the invoker's outcome
        variables by name: `arm.won`, `arm.turns`, `arm.ended`) are written first; then the act's rules, the
        user's turn, perception (with the sub-game's `observe … after` evidence), and the end of the turn.
        `begin(act)` then `finish(act)` is exactly `step(act)`."""
        if self._partial is None or self._partial[0] != act:
            raise RuntimeError(f"finish({act}) without begin({act})")
        return self._turn(act, user_acts, heard, _FINISH, outcomes)

    def _turn(self, act: int, user_acts, heard, phase: int, outcomes) -> tuple[int, float, bool]:
        turn = self.turns + 1 if self.ctx is not None else None
        try:
            return self._step(act, user_acts, heard, phase, outcomes)
        except GameRuntimeError as e:  # the turn it happened in, from 1
            e.turn = turn if e.turn is None else e.turn
            raise

    def arguments(self, act: int) -> dict[str, Any]:
        """An invoking act's arguments, evaluated in this dialogue's context in written order with the act's
        bindings: the invoked game's parameters by name (an enumeration's value by its name)."""
        inv = self.run.invocations[act]
        if inv is None:
            raise ValueError(f"{self.game.system_acts[act]} invokes no sub-game")
        ctx = self.ctx
        assert ctx is not None, "reset() first"
        ctx.locals = inv[2]
        try:
            return {name: f(ctx) for name, f in inv[1]}
        except GameRuntimeError as e:
            e.turn = self.turns + 1 if e.turn is None else e.turn
            raise
        finally:
            ctx.locals = _NO_LOCALS

    def invocation(self, act: int) -> tuple[int, int] | None:
        """(the sub-game's index in game.children, the turn limit) of an invoking act; None for any other."""
        inv = self.run.invocations[act]
        return None if inv is None else (inv[0], inv[3])

    def outcomes(self) -> dict[str, Any]:
        """This game's declared outcomes, in declaration order, evaluated in the dialogue's current (final)
        context."""
        ctx = self.ctx
        assert ctx is not None, "reset() first"
        try:
            return {name: f(ctx) for name, f in self.run.outcome_fns}
        except GameRuntimeError as e:
            e.turn = self.turns if e.turn is None else e.turn
            raise

    def baseline(self, index: int) -> int:
        """The act baseline `index` takes in the current state (design §2.8): the first line whose guard holds
        and whose pattern matches an allowed act (the first such act in declaration order), else the first
        allowed act. It draws nothing."""
        ctx, row = self.ctx, self._mask_rows[self.form]
        assert ctx is not None, "reset() first"
        for acts, when in self.run.baselines[index][1]:
            if when is None or when(ctx):
                for act in acts:
                    if row[act]:
                        return act
        return row.index(True)

    def bind(self, rng: Draws) -> None:
        """Use `rng` from the next reset on, with the channels' samplers registered now (a hierarchy binds every
        game's in pre-order at its first session, so that the Beta streams are listed in that order)."""
        self.rng = rng
        self._bind_draws()

    def _invokes(self, act: int) -> str:
        inv = self.run.invocations[act]
        assert inv is not None
        return (f"{self.game.system_acts[act]} invokes the sub-game '{self.run.subgame_names[inv[0]]}': "
                "run the game through rdsl.runtime.hierarchy")

    def _write_outcomes(self, act: int, outcomes: Mapping[str, Any]) -> None:
        """An invocation's results into this game's outcome variables (each stored as an assignment would)."""
        inv = self.run.invocations[act]
        if inv is None:
            raise ValueError(f"{self.game.system_acts[act]} invokes no sub-game: it has no outcomes")
        ctx = self.ctx
        assert ctx is not None
        for name, value in outcomes.items():
            if name not in ctx.vars:
                raise ValueError(f"{name!r} is not a variable of the game {self.game.name!r}")
            ctx.vars[name] = self.run.var_writer(name)(value)
        self._after = inv[0]

    def _set_params(self, ctx: Context, params: Mapping[str, Any]) -> None:
        writers = self.run.param_writers
        for name, value in params.items():
            write = writers.get(name)
            if write is None:
                known = ", ".join(writers) or "none"
                raise ValueError(f"the game {self.game.name!r} has no parameter {name!r} (its parameters: {known})")
            ctx.vars[name] = write(value)

    def _reset(self, seed) -> int:
        if isinstance(seed, Draws):
            self.rng = seed
        elif isinstance(seed, np.random.Generator):
            self.rng = Draws(seed)
        elif seed is not None:
            self.rng = Draws(np.random.default_rng(seed))
        ctx = Context(len(self.model.fields))
        ctx.rng = self.rng
        ctx.vars = {v.name: v.init for v in self.model.variables}
        if self._params:
            self._set_params(ctx, self._params)
        for tracker in self.trackers.values():
            tracker.reset()
        ctx.beliefs = dict(self.trackers)
        if self._plans_for is not self.rng:
            self._bind_draws()
        self.ctx = ctx
        run = self.run
        for body in run.on_start:
            body(ctx)
        if not self.live:
            run.user_start(ctx)
        self.scored = not (self.live and run.reward_reads_user)
        self.turns = 0
        self.done = False
        self.truncated = False
        self.history = []
        self._after = self._partial = None
        self._held = [bool(cond(ctx)) for cond, _ in run.becomes] if self.scored else []
        self._locate()
        return self.state

    @property
    def mask(self) -> np.ndarray:
        return self.mask_table[self.form]

    def allowed(self) -> np.ndarray:
        return np.flatnonzero(self.mask_table[self.form])

    def _step(self, act: int, user_acts, heard, phase: int = 0, outcomes=None) -> tuple[int, float, bool]:
        """A whole turn (phase _STEP), its beginning kept for finish() (_BEGIN: the act's own rewards, as step 1
        of the design's §2.6), or the rest of the turn so begun (_FINISH). One function, as it is the hot path."""
        if phase != _FINISH:
            if self.ctx is None or self.done:
                raise RuntimeError("call reset() before step(), and again after a dialogue ends")
            if not 0 <= act < len(self._mask_rows[0]) or not self._mask_rows[self.form][act]:
                raise ValueError(f"act {act} is not allowed in form {self.model.forms[self.form].name}")
            if phase == _STEP and act in self._invoking:
                raise ValueError(self._invokes(act))
        if user_acts is not None:
            n_user = len(self.model.user_acts)
            user_acts = [int(u) for u in user_acts]
            if any(not 0 <= u < n_user for u in user_acts):
                raise ValueError(f"user acts {user_acts} are not all in 0..{n_user - 1}")
        if heard is not None and not self.live:
            raise ValueError("a simulated environment hears through its channels: step(act, heard=...) is live only")
        if self.live and heard is None and user_acts is None and phase != _BEGIN:
            raise ValueError("a live environment has no simulated user: give heard=... or user_acts=...")
        ctx, run, scored = self.ctx, self.run, self.scored
        assert ctx is not None  # made by reset()
        if phase != _FINISH:
            rec = TurnRecord(self.state, self.form, act) if self.trace else None
            reward = 0.0
            if run.turn_reward is not None and scored:
                reward += run.turn_reward(ctx)
            if scored:
                for f in run.system_rewards[act]:
                    reward += f(ctx)
            if phase == _BEGIN:
                self._partial = (act, rec, reward)
                return self.state, reward, False
        else:
            assert self._partial is not None
            _, rec, reward = self._partial
            self._partial = None
            if outcomes is not None:
                self._write_outcomes(act, outcomes)
        if run.on_system[act]:
            self._fire(run.on_system[act], act)
        if heard is not None:
            perceived = self._perceive_heard(heard, rec)
        else:
            said = self._respond(act) if user_acts is None else user_acts
            if rec is not None:
                rec.said = said
            perceived = self._perceive(said, rec)
        on_user, user_rewards = run.on_user, run.user_rewards if scored else _NO_REWARDS
        for u, conf in zip(perceived, self._confidences):
            ctx.conf = conf
            for f in user_rewards[u]:
                reward += f(ctx)
            if on_user[u]:
                self._fire(on_user[u], u)
        ctx.conf = 1.0
        ctx.locals = _NO_LOCALS  # bodies restore what `for` binds, so one empty dict serves
        for when, body in run.on_turn:
            if when is None or when(ctx):
                body(ctx)
        if run.becomes and scored:
            reward += self._rising()
        self.turns += 1
        self._locate()
        if self.at_goal:
            self.done = True
            if run.goal_reward is not None and scored:
                reward += run.goal_reward(ctx)
        elif self.turns >= self.max_turns:
            self.done = self.truncated = True
        if not scored:
            reward = math.nan
        if rec is not None:
            rec.reward = float(reward)
            self.history.append(rec)
        return self.state, float(reward), self.done

    # ------------------------------------------------------------ the turn
    def _rising(self) -> float:
        """The `becomes` rewards whose condition turned true in this turn."""
        ctx, paid, held = self.ctx, 0.0, self._held
        for k, (cond, value) in enumerate(self.run.becomes):
            now = bool(cond(ctx))
            if now and not held[k]:
                paid += value(ctx)
            held[k] = now
        return paid

    def _fire(self, rules: list, act: int) -> None:
        ctx = self.ctx
        assert ctx is not None  # made by reset()
        for binds, when, body in rules:
            ctx.locals = binds
            if when is None or when(ctx):
                body(ctx)
        ctx.locals = _NO_LOCALS

    def _respond(self, act: int) -> list[int]:
        ctx, rng, run = self.ctx, self.rng, self.run
        assert ctx is not None  # made by reset()
        if run.notices[act]:
            self._fire(run.notices[act], act)
        ctx.said = []
        if rng.random() < run.program.user.coherence:
            for binds, when, body in run.responses[act]:
                ctx.locals = binds
                if when is None or when(ctx):
                    body(ctx)
                    break
            else:
                ctx.locals = _NO_LOCALS
                run.otherwise(ctx)
        else:
            ctx.said.append(rng.integers(len(run.carriers)))
        ctx.locals = _NO_LOCALS  # bodies restore what `for` binds, so one empty dict serves
        said, ctx.said = ctx.said, None
        return said

    def _sampler(self, dist: Distribution) -> Callable[[], float]:
        kind, params = dist.kind, dist.params
        if kind == "Beta":
            return self.rng.beta_sampler(params[0], params[1])
        if kind == "Uniform":
            return partial(self.rng.uniform, params[0], params[1])
        return repeat(params[0]).__next__

    def _bind_draws(self) -> None:
        """The channel plans and false alarms with their confidence samplers bound to the current stream
        (in this order: the kernel's Layout lists the Beta streams in it too)."""
        sampler = self._sampler
        self._plans = [[(ci, error, options, len(options), sampler(right), sampler(wrong), beliefs,
                         more if more is None else (*more[:4], [(when, sampler(c.right), sampler(c.wrong))
                                                                for when, c in more[4]]))
                        for ci, error, options, right, wrong, beliefs, more in row] for row in self.plans]
        self._alarms = [(ci, rate, rate_fn, acts, len(acts), sampler(wrong), beliefs,
                         [(when, sampler(c.wrong)) for when, c in confidences])
                        for ci, rate, rate_fn, acts, wrong, beliefs, confidences in self.alarms]
        self._plans_for = self.rng

    def _recognise(self, u: int, error: float, options: list, n_options: int, right, wrong, more) -> tuple | None:
        """One recognition of act u that is not plain: None when the channel misses it, else (heard, confidence).
        The draws, in order: the miss (only when its probability is above 0); the error, one uniform for a
        confusion row (walked in order) or for `error` (then one more for the act misheard as); the confidence
        from the first `confidence … when` that holds, else from the plain pair."""
        ctx, random = self.ctx, self.rng.random
        miss, miss_fn, error_fn, row, confidences = more
        if miss_fn is not None:
            miss = miss_fn(ctx)
        if miss > 0 and random() < miss:
            return None
        if error_fn is not None:
            error = error_fn(ctx)
        heard = u
        if row:
            r, acc = random(), 0.0
            for target, p in row:
                acc += p
                if r < acc:
                    heard = target
                    break
        elif random() < error and n_options:
            heard = options[self.rng.integers(n_options)]
        for when, r_sampler, w_sampler in confidences:
            if when(ctx):
                right, wrong = r_sampler, w_sampler
                break
        return heard, (wrong() if heard != u else right())

    def _alarm(self, alarm: tuple) -> tuple[int, float] | None:
        """A channel's false alarm in this turn, or None: one uniform (only when its rate is above 0), then the
        act (one more uniform) and a wrong recognition's confidence."""
        ctx = self.ctx
        _, rate, rate_fn, acts, n_acts, wrong, _, confidences = alarm
        if rate_fn is not None:
            rate = rate_fn(ctx)
        if not (rate > 0 and self.rng.random() < rate):
            return None
        heard = acts[self.rng.integers(n_acts)]
        for when, w_sampler in confidences:
            if when(ctx):
                wrong = w_sampler
                break
        return heard, wrong()

    def _perceive(self, said: list[int], rec: TurnRecord | None) -> list[int]:
        """Each said act through every channel that carries it, then each channel's false alarm, then an ended
        invocation's `observe … after` evidence: the beliefs' evidence, and the acts perceived (per said act heard
        at all, its recognition of highest confidence; then each false alarm), or the silence act when nothing is.
        The evidence of a recognition is routed here inline, as it is the turn's hot loop (`_evidence` does the
        same for the rarer false alarms)."""
        alarms = self._alarms
        if not said and not alarms and self._after is None:
            return self._silence(rec)
        # the turn's evidence, [starts, counters, pending, clauses], made at its first routed recognition
        ev: list | None = None
        starts: Any = None
        counters: Any = None
        pending: Any = None
        clauses: Any = None
        slots: Any = None
        perceived, confidences = [], []
        random, integers, plans, trackers = self.rng.random, self.rng.integers, self._plans, self._trackers
        for pos, u in enumerate(said):
            best, best_conf, heard_any = u, -1.0, not plans[u]
            for ci, error, options, n_options, right, wrong, beliefs, more in plans[u]:
                if more is not None:
                    got = self._recognise(u, error, options, n_options, right, wrong, more)
                    if got is None:  # missed: no recognition, no evidence
                        continue
                    heard, conf = got
                elif random() < error and n_options:
                    heard, conf = options[integers(n_options)], wrong()
                else:
                    heard, conf = u, right()
                heard_any = True
                if rec is not None:
                    rec.recognitions.append(Recognition(ci, u, heard, conf, pos))
                for b, routes in beliefs:
                    target = routes.get(heard)
                    if target is None:
                        continue
                    if ev is None:
                        ev = self._open_evidence()
                        starts, counters, pending, clauses = ev
                        slots = self._slots
                    value, against = _routed(target, clauses[b]) if clauses is not None else (target[1], False)
                    if value is None:  # `observe … when`: no evidence, and no slot taken
                        continue
                    row = counters[b]
                    slot = starts[b] + row[ci]
                    row[ci] += 1
                    if 0 <= slot < slots[b]:
                        group = pending[b].get(target[0])
                        if group is None:
                            group = pending[b][target[0]] = []
                        group.append((slot, value, conf, against))
                if conf > best_conf:
                    best, best_conf = heard, conf
            if heard_any:  # an act every carrying channel missed is not perceived
                perceived.append(best)
                confidences.append(best_conf if best_conf >= 0 else 1.0)
        if alarms or self._after is not None:
            ev = self._extras(ev, len(said), perceived, confidences, rec)
        if ev is not None:
            for tracker, groups in zip(trackers, ev[2]):
                if groups:
                    tracker.enter_groups(groups)
        if not perceived:
            return self._silence(rec)
        self._confidences = confidences
        if rec is not None:
            rec.perceived = perceived
        return perceived

    def _extras(self, ev: list | None, position: int, perceived: list[int], confidences: list[float],
                rec: TurnRecord | None) -> list | None:
        """After the said acts: each channel's false alarm, at a position of its own, then the evidence of the
        invocation this turn ended (`observe … after G`)."""
        for alarm in self._alarms:
            got = self._alarm(alarm)
            if got is None:
                continue
            ci, (heard, conf), beliefs = alarm[0], got, alarm[6]
            if rec is not None:
                rec.recognitions.append(Recognition(ci, FALSE_ALARM, heard, conf, position))
            position += 1
            if beliefs:
                ev = self._evidence(ev, ci, heard, conf, beliefs)
            perceived.append(heard)
            confidences.append(conf)
        if self._after is not None:
            ev = self._after_evidence(ev, rec)
        return ev

    def _after_evidence(self, ev: list | None, rec: TurnRecord | None) -> list | None:
        """The ended invocation of sub-game G as evidence: per `observe NODE after G: EXPR`, in the beliefs' order
        and then their declaration order, EXPR's value (read now) on NODE with confidence 1, a recognition of the
        source G (its slot counter numbered after the channels' counters)."""
        g, self._after = self._after, None
        assert g is not None and self.ctx is not None
        source, ctx, trackers = len(self.run.program.channels) + g, self.ctx, self._trackers
        for b, node, value_of, states in self._after_routes[g]:
            value = value_of(ctx)
            if rec is not None:
                rec.afters.append((g, b, value))
            if ev is None:
                ev = self._open_evidence()
            starts, counters, pending = ev[0], ev[1], ev[2]
            row = counters[b]
            slot = starts[b] + row[source]
            row[source] += 1
            if 0 <= slot < trackers[b].slots:
                pending[b].setdefault(node, []).append((slot, states[value], 1.0, False))
        return ev

    def _open_evidence(self) -> list:
        """The turn's evidence at its first routed recognition: [the beliefs' starts, per belief its slot counter
        per source, per belief node -> [(slot, value, confidence, against)], the observations' clauses]."""
        trackers = self._trackers
        return [[int(f(self.ctx)) if f is not None else 0 for f in self.run.belief_starts],
                [[0] * self._n_sources for _ in trackers], [{} for _ in trackers], self._clauses()]

    def _silence(self, rec: TurnRecord | None) -> list[int]:
        """Nothing perceived: the game's silence act, if it has one."""
        silence = self.run.program.user.silence
        perceived = [silence] if silence is not None else []
        self._confidences = [1.0] * len(perceived)
        if rec is not None:
            rec.perceived = perceived
        return perceived

    def _evidence(self, ev: list | None, ci: int, heard: int, conf: float, beliefs: list) -> list | None:
        """A recognition on channel ci as evidence for the beliefs that observe it; ev is the turn's evidence
        so far, [starts, counters, pending, clauses], made at its first routed recognition (the beliefs'
        starts and the observations' clauses are read then)."""
        trackers = self._trackers
        for b, routes in beliefs:
            target = routes.get(heard)
            if target is None:
                continue
            if ev is None:
                ev = self._open_evidence()
            starts, counters, pending, clauses = ev
            value, against = _routed(target, clauses[b]) if clauses is not None else (target[1], False)
            if value is None:  # `observe … when`: no evidence, and no slot taken
                continue
            row = counters[b]
            slot = starts[b] + row[ci]
            row[ci] += 1
            if 0 <= slot < trackers[b].slots:
                group = pending[b].get(target[0])
                if group is None:
                    group = pending[b][target[0]] = []
                group.append((slot, value, conf, against))
        return ev

    def _perceive_heard(self, heard: Sequence[Recognition], rec: TurnRecord | None) -> list[int]:
        """What live recognisers reported, entered as the simulated channels' recognitions are: each
        channel's k-th recognition that a belief observes fills its next slot, and at each position of
        the user's turn the act recognised with the highest confidence is perceived."""
        if not heard:
            return self._silence(rec)  # live: nothing to simulate, no false alarm either
        ctx, trackers, start_fns = self.ctx, self._trackers, self.run.belief_starts
        starts: list[int] | None = None
        counters: list[list[int]] = []
        pending: list[dict] = []
        clauses: list | None = None
        best: dict[int, tuple[int, float]] = {}
        for h in heard:
            if rec is not None:
                rec.recognitions.append(h)
            for b, tracker in enumerate(trackers):
                route = tracker.routes.get(h.channel)
                target = route.get(h.heard) if route is not None else None
                if target is None:
                    continue
                if starts is None:
                    starts = [int(f(ctx)) if f is not None else 0 for f in start_fns]
                    counters = [[0] * len(self.run.program.channels) for _ in trackers]
                    pending = [{} for _ in trackers]
                    clauses = self._clauses()
                value, against = _routed(target, clauses[b]) if clauses is not None else (target[1], False)
                if value is None:
                    continue
                slot = starts[b] + counters[b][h.channel]
                counters[b][h.channel] += 1
                if 0 <= slot < tracker.slots:
                    pending[b].setdefault(target[0], []).append((slot, value, h.confidence, against))
            if h.position not in best or h.confidence > best[h.position][1]:
                best[h.position] = (h.heard, h.confidence)
        for tracker, groups in zip(trackers, pending):
            if groups:
                tracker.enter_groups(groups)
        perceived = [best[p][0] for p in sorted(best)]
        self._confidences = [best[p][1] for p in sorted(best)]
        if rec is not None:
            rec.perceived = perceived
        return perceived

    def _clauses(self) -> list | None:
        """Per belief and observe, at the turn's first recognition for a belief: (its guard holds, the node
        state its `against` names or None); None when no observe has either."""
        run = self.run
        if not run.clauses_matter:
            return None
        ctx = self.ctx
        return [[(when is None or bool(when(ctx)), None if against is None else against[1][against[0](ctx)])
                 for when, against in row] for row in run.observe_clauses]

    def _locate(self) -> None:
        """The current form, state id and whether the goal holds; the first two need only the
        constrained fields, so they are cached by those fields' values."""
        assert self.ctx is not None  # made by reset()
        fields, run = self.ctx.fields, self.run
        key = run.key(fields)
        hit = run.form_cache.get(key)
        if hit is None:
            forms = run.program.forms
            form = next((i for i in forms.order if run.holds(i, fields)), -1)
            if form < 0:
                raise GameRuntimeError("no logical form holds in the state " + self.describe_fields())
            goal = forms.goal is not None and run.holds(forms.goal, fields)
            hit = run.form_cache[key] = (form, *run.radix[form], goal)
        form, state, weights, self.at_goal = hit
        for f, w in weights:
            state += fields[f] * w
        self.form = form
        self.state = state

    # ------------------------------------------------------------ reading
    def describe_fields(self) -> str:
        assert self.ctx is not None, "reset() first"
        return describe_fields(self.model, self.ctx.fields)

    def variables(self) -> dict[str, Any]:
        assert self.ctx is not None, "reset() first"
        return dict(self.ctx.vars)


_NO_LOCALS: dict = {}
_STEP, _BEGIN, _FINISH = 0, 1, 2  # what DialogueEnv._step runs of a turn


def _routed(target: tuple, clauses: list) -> tuple[int | None, bool]:
    """A routed recognition's (value, against) under its observe's clauses: (None, False) when its guard is false."""
    gate, value_of = clauses[target[2]]
    if not gate:
        return None, False
    return (value_of, True) if value_of is not None else (target[1], False)


class _NoRewards:
    """Every user act earns nothing: the rewards of a live dialogue that cannot be known."""

    def __getitem__(self, act: int) -> tuple:
        return ()


_NO_REWARDS = _NoRewards()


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
