"""The compiled backend for a game with sub-games (docs/design/hierarchy.md §5.1, K3).

Each game of the tree keeps its standalone kernel (the same key, so the same cache folder: the arm game's
machine code is built once for both uses). The root's module imports its children's `dialogues` and calls
it, for one dialogue, at each invoking act (template.RUN's CH: one context per child). Every game draws
from the one environment stream: their frames hold the same stream arrays, over the union of their Beta
streams in pre-order (§3.4); and every agent from the one agent stream. The reference is the interpreter's
driver, rdsl.runtime.hierarchy.HierarchyEnv, with a QAgent per game (each its own learning block; the
command line's settings are the root's).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from rdsl.compiler.game import CompiledGame
from rdsl.runtime.agent import QAgent, Settings
from rdsl.runtime.draws import Draws
from rdsl.runtime.env import DialogueEnv, check_max_turns, parse_channels
from rdsl.runtime.evaluate import GameRuntimeError
from rdsl.runtime.native import support
from rdsl.runtime.native.kernel import (
    TRACE_CHUNK,
    Kernel,
    Layout,
    _export,
    _export_q,
    _export_uniform,
    _import_betas,
    _import_uniform,
    _Start,
    _TraceBlocks,
    _Typed,
)


@dataclass
class HierarchyRun:
    """Sessions of a hierarchy on the kernel: per session the total reward (every primitive reward, in time
    order), the primitive steps and whether the root reached its goal; per game (pre-order, the root first)
    its agent and its dialogues so far; the (env, agent) streams where they ended; the seconds."""

    rewards: np.ndarray
    turns: np.ndarray
    goals: np.ndarray
    agents: list[QAgent]
    episodes: list[int]
    streams: tuple[Draws, Draws]
    seconds: float
    child_turns: list[np.ndarray]  # per sub-game: the primitive steps of each of its dialogues
    trace: Any  # the root's train.Trace
    children: list  # per sub-game, its _Child (its trace, its dialogues' rewards)


def _plan(s: Settings, trace_states: np.ndarray, trace_codes: np.ndarray, used: np.ndarray,
          scripted: int = -1) -> tuple:
    """S of template.RUN: the settings, the trace, and the baseline followed (-1: the agent, learning; a
    baseline learns nothing: its alpha is 0)."""
    alpha, alpha_min = (float(s.alpha), float(s.alpha_min)) if scripted < 0 else (0.0, 0.0)
    return (int(s.max_turns), alpha, float(s.alpha_decay), alpha_min, float(s.gamma), float(s.epsilon),
            float(s.epsilon_decay), float(s.epsilon_min), trace_states, trace_codes, used, scripted)


class _Child:
    """A sub-game's context for the root's kernel (CH[i]) and its trace, made once for a run."""

    def __init__(self, kernel: Kernel, root_settings: Settings, env_rng: Draws, shared: tuple, union: list,
                 worst: int):
        self.kernel, game = kernel, kernel.game
        self.settings = Settings.from_game(game)
        self.agent = QAgent(game, self.settings)
        lay = kernel.layout
        cap = max(TRACE_CHUNK, 4 * root_settings.max_turns * worst)
        self.states, self.codes = np.zeros(cap, dtype=np.int64), np.zeros(cap, dtype=np.int64)
        self.used = np.zeros(1, dtype=np.int64)
        n = max(root_settings.dialogues * root_settings.max_turns, 1)  # at most one invocation a root turn
        self.results = (np.zeros(n), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.bool_),
                        np.zeros(n, dtype=np.int64), 0)
        self.episode = np.zeros(1, dtype=np.int64)
        self.session_ends = np.zeros(max(root_settings.dialogues, 1), dtype=np.int64)
        self.frame = kernel.frame(env_rng, shared, union)
        routes = (*lay.routes(parse_channels(game, "joint")), np.full(lay.form_cache_size, -1, dtype=np.int64),
                  lay.after_on("joint"))
        self.context = (self.frame, kernel.scratch(), routes, _export_q(self.agent, lay.width),
                        _plan(self.settings, self.states, self.codes, self.used), self.results, lay.params(),
                        np.zeros(max(len(game.program.outcomes), 1)), self.episode, self.session_ends)
        self.done_states: list[np.ndarray] = []
        self.done_codes: list[np.ndarray] = []
        self.base, self.ended_to = 0, 0

    def with_table(self, table: tuple) -> tuple:
        c = self.context
        self.context = (*c[:3], table, *c[4:])
        return self.context

    def ended(self, ep: int, reached: int) -> None:
        """Its dialogues since the last call, and the root's sessions ep .. reached - 1, ended: their trace ends
        were written relative to the block."""
        now = int(self.episode[0])
        self.results[3][self.ended_to:now] += self.base
        self.ended_to = now
        self.session_ends[ep:reached] += self.base

    def trace(self, sessions: int):
        from rdsl.runtime.train import Trace

        self.flush()
        return Trace(np.concatenate(self.done_states), np.concatenate(self.done_codes),
                     self.session_ends[:sessions].copy(), 0)

    def flush(self) -> None:
        k = int(self.used[0])
        self.done_states.append(self.states[:k].copy())
        self.done_codes.append(self.codes[:k].copy())
        self.base += k
        self.used[0] = 0


class HierarchyKernel(Kernel):
    """The root's kernel with its children's (`children`, in declaration order)."""

    def __init__(self, game: CompiledGame, layout: Layout, module, children: tuple[Kernel, ...]):
        super().__init__(game, layout, module)
        self.children = children

    def sessions(self, settings: Settings, seed: int = 0, channels: str = "joint", progress=None, should_stop=None,
                 scripted: int = -1) -> HierarchyRun:
        """`settings.dialogues` sessions from the seed's streams, every agent learning (HSMQ, design §3.1), or
        the root following its baseline `scripted` (an index into Program.baselines) while the others learn."""
        check_max_turns(self.game, settings.max_turns)
        start = _Start(self.game, settings, seed, None)
        env_rng, agent_rng = start.env_rng, start.agent_rng
        union: list[tuple[float, float]] = []
        for lay in [self.layout] + [c.layout for c in self.children]:  # pre-order: the root, then each child
            union.extend(b for b in lay.betas if b not in union)
        for a, b in union:
            env_rng.beta_sampler(a, b)
        shared = _export(env_rng, union)
        frame = self.frame(env_rng, shared, union)
        children = [_Child(k, settings, env_rng, shared, union, self.layout.gen._worst(i))
                    for i, k in enumerate(self.children)]
        lay = self.layout
        routes = (*lay.routes(parse_channels(self.game, channels)), np.full(lay.form_cache_size, -1, dtype=np.int64),
                  lay.after_on(channels))
        aub, aus = _export_uniform(agent_rng)
        trace = _TraceBlocks(start, settings)
        plan = _plan(settings, trace.states, trace.codes, trace.used, scripted)
        table, scratch = _export_q(start.agent, lay.width), self.scratch()
        results = (start.rewards, start.turns, start.goals, trace.ends, 0)
        params, outc = lay.params(), np.zeros(max(len(self.game.program.outcomes), 1))
        ch = tuple(c.context for c in children)
        n, ep, chunk, stopped = settings.dialogues, 0, 16, False
        dialogues = _Typed(self.module.dialogues)
        began = time.perf_counter()
        support._STOP.ask = should_stop
        try:
            while ep < n and not stopped:
                t0 = time.perf_counter()
                stop = min(n, ep + chunk)
                try:
                    reached, table, *_, tables = dialogues(
                        ep, stop, frame, scratch, routes, table, plan, agent_rng.rng, aub, aus, results,
                        should_stop is not None, params, outc, False, 0.0, ch)
                except GameRuntimeError as e:
                    raise self._error(str(e), frame, children) from None
                ch = tuple(c.with_table(t) for c, t in zip(children, tables))
                if reached < 0:
                    reached, stopped = -reached - 1, True
                trace.ended(ep, reached)
                for c in children:
                    c.ended(ep, reached)
                if progress is not None:
                    for i in range(ep, reached):
                        progress(i + 1)
                if reached < stop and not stopped:  # a trace block is full: keep them all, go on in empty ones
                    trace.flush()
                    for c in children:
                        c.flush()
                elif time.perf_counter() - t0 < 0.05:
                    chunk = min(chunk * 2, 1 << 14)
                ep = reached
        finally:
            support._STOP.ask = None
        seconds = time.perf_counter() - began
        _import_uniform(env_rng, frame[14], frame[15])
        _import_betas(env_rng, union, frame[16], frame[17])
        _import_uniform(agent_rng, aub, aus)
        start.agent.q = self._values(table[0], table[1], table[2])
        agents, episodes = [start.agent], [ep]
        for c, k in zip(children, self.children):
            t = c.context[3]
            c.agent.q = k._values(t[0], t[1], t[2])
            agents.append(c.agent)
            episodes.append(int(c.episode[0]))
        return HierarchyRun(start.rewards[:ep], start.turns[:ep], start.goals[:ep], agents, episodes,
                            (env_rng, agent_rng), seconds, [c.results[1][:int(c.episode[0])] for c in children],
                            trace.result(ep), children)

    def _error(self, code: str, frame: tuple, children: list[_Child]) -> GameRuntimeError:
        """The error of the deepest game still marked as running (where[3]), with its own message."""
        for c in children:
            if c.frame[-1][3] == 1:
                e = c.kernel.error(code, c.frame)
                e.dialogue = int(frame[-1][0]) + 1  # the session, as train_hierarchy numbers it
                return e
        return self.error(code, frame)

    def train(self, settings: Settings, seed: int = 0, channels: str = "joint", progress=None, resume=None,
              should_stop=None, mode: str = "hsmq", baseline: str | None = None):
        """`rdsl.runtime.hsmq.train_hierarchy` on the kernel, mode "hsmq" or "fixed" (the root follows `baseline`,
        else its first): the same TrainResult, byte for byte."""
        if resume is not None or mode not in ("hsmq", "fixed"):
            raise ValueError(f"the compiled backend runs a hierarchy's fresh hsmq and fixed runs only, not {mode!r}")
        from rdsl.runtime.hierarchy import tree
        from rdsl.runtime.hsmq import BaselineAgent
        from rdsl.runtime.train import TrainResult

        scripted, fixed = -1, None
        if mode == "fixed":
            fixed = BaselineAgent(DialogueEnv(self.game, None), baseline)  # its checks and name, as interpreted
            scripted = fixed.index
        run = self.sessions(settings, seed, channels, progress, should_stop, scripted)
        n = len(run.rewards)
        labels = [node.label for node in tree(self.game)]
        traces = [run.trace] + [c.trace(n) for c in run.children]
        totals = [_summed(run.rewards)] + [_summed(c.results[0][:int(c.episode[0])]) for c in run.children]
        per_node = [settings] + [c.settings for c in run.children]
        agents = dict(zip(labels, run.agents))
        if fixed is not None:  # the root learned nothing: no agent of its own
            del agents[labels[0]]
            run.agents[0] = QAgent(self.game, settings)
            mode = f"fixed:{fixed.name}"
        return TrainResult(run.rewards, run.turns, run.agents[0], settings, seed, channels, run.seconds, run.streams,
                           traces[0], run.goals, mode=mode, agents=agents,
                           agent_settings=dict(zip(labels, per_node)), episodes=dict(zip(labels, run.episodes)),
                           traces=dict(zip(labels, traces)),
                           by_agent={label: np.diff(t.ends, prepend=0) for label, t in zip(labels, traces)},
                           agent_rewards=dict(zip(labels, totals)), flat=None)


def _summed(values: np.ndarray) -> float:
    """A running sum in time order, as the interpreter's driver adds each dialogue's total."""
    total = 0.0
    for x in values.tolist():
        total += x
    return total
