"""Learning over a hierarchy of games (docs/design/hierarchy.md §3.1–3.3): HSMQ, a fixed root, the flat agent.

- `Agents`: one learner per game of the tree (hierarchical semi-Markov Q-learning, HSMQ). Each child is a
  `QAgent` over its own game with its own learning block, learning over its own episodes (one per invocation);
  the root's step that invokes a child lasts 1 + the child's primitive steps and earns r + Σ_j γ^(j+1)·r_j
  (`QAgent.observe`'s duration). A root may instead follow a `BaselineAgent` (§2.8) while the children learn.
- `FlatAgent`: one table over every game's states in context (§3.3), the baseline of the scaling claim.
- `train_hierarchy`: a training run over sessions, from one seed, as `rdsl.runtime.train.train` is for a game.
"""

from __future__ import annotations

import time
from array import array
from collections.abc import Callable
from typing import Any

import numpy as np

from rdsl.compiler.game import CompiledGame
from rdsl.errors import RdslUserError
from rdsl.runtime.agent import QAgent, Settings
from rdsl.runtime.draws import Draws
from rdsl.runtime.env import DialogueEnv
from rdsl.runtime.evaluate import GameRuntimeError
from rdsl.runtime.hierarchy import Decision, End, HierarchyEnv, Invocation, Node, Start, Step

MODES = ("hsmq", "flat", "fixed")


class BaselineAgent:
    """A game's hand-written policy (`baseline NAME { … }`): deterministic, it draws and learns nothing."""

    def __init__(self, env: DialogueEnv, name: str | None = None):
        names = [b for b, _ in env.run.baselines]
        if not names:
            raise RdslUserError(f"the game '{env.game.name}' declares no baseline")
        if name is not None and name not in names:
            raise RdslUserError(f"the game '{env.game.name}' has no baseline '{name}' (its baselines: "
                                f"{', '.join(names)})")
        self.name = name if name is not None else names[0]
        self.index = names.index(self.name)
        self.env = env
        self.q: dict[int, list[float]] = {}  # nothing learned

    def begin(self, episode: int) -> None:
        pass

    def choose(self, state: int, form: int, rng: Draws, explore: bool = True) -> int:
        return self.env.baseline(self.index)

    def observe(self, *args, **kwargs) -> None:
        pass


class Agents:
    """One learner per node (a QAgent, or a BaselineAgent at the root), answering the driver's events."""

    def __init__(self, learners: list, rng: Draws, episodes: list[int] | None = None):
        self.learners = learners
        self.rng = rng
        self.episodes = episodes if episodes is not None else [0] * len(learners)

    def start(self, ev: Start) -> None:
        n = ev.node
        self.learners[n].begin(self.episodes[n])
        self.episodes[n] += 1

    def decide(self, ev: Decision) -> int:
        return self.learners[ev.node].choose(ev.state, ev.form, self.rng)

    def step(self, ev: Step) -> None:
        self.learners[ev.node].observe(ev.state, ev.form, ev.act, ev.reward, ev.next_state, ev.next_form, ev.done,
                                       ev.duration)

    def end(self, ev: End) -> None:
        pass


class _Record:
    """A flat decision waiting to be closed: its id, where it was taken, and its discounted rewards in time
    order (one may be a hole: an invoking root turn's own reward, known only when the sub-game has ended)."""

    __slots__ = ("act", "boot", "form", "hole", "id", "k", "node", "terms")

    def __init__(self, sid: int, node: int, form: int, act: int):
        self.id, self.node, self.form, self.act = sid, node, form, act
        self.terms: list[float] = []
        self.k = 0
        self.hole: int | None = None  # the index in terms of the reward not yet known
        self.boot: float | None = None  # closed while the hole was open: γ^k max Q(next), or None at the end


class FlatAgent:
    """One Q-table over the hierarchy's states in context (design §3.3), with the root's settings.

    The id of root state s is s; the id of state c of child G, invoked by the j-th of the m_G root acts that
    invoke G from root state s, is base_G + (s·m_G + j)·S_G + c (base of the first child S_root, each next
    child's after the one before). Every primitive turn is a step of duration 1; the root's invoking turn is
    the step before the child's turns, with the root's own reward r_root (filled in when the child ends); the
    child's last decision bootstraps from the root's next decision."""

    def __init__(self, henv: HierarchyEnv, settings: Settings, rng: Draws):
        nodes = henv.nodes
        if any(n.depth > 1 for n in nodes):
            raise RdslUserError("the flat agent runs a root and its sub-games: this hierarchy is deeper")
        self.settings, self.rng, self.nodes = settings, rng, nodes
        self.allowed = [[np.flatnonzero(row).tolist() for row in n.game.mask] for n in nodes]
        self.decides = [[len(acts) > 1 for acts in rows] for rows in self.allowed]
        self.position = [[{a: i for i, a in enumerate(acts)} for acts in rows] for rows in self.allowed]
        self.invoking = [[a for a, c in enumerate(nodes[0].invokes) if c == node] for node in range(len(nodes))]
        s_root = nodes[0].game.relational_states
        self.base = [0] * len(nodes)
        nxt = s_root
        for node in range(1, len(nodes)):
            self.base[node] = nxt
            nxt += s_root * len(self.invoking[node]) * nodes[node].game.relational_states
        self.size = nxt  # the id space (ids are dict keys, never allocated)
        self.q: dict[int, list[float]] = {}
        self.epsilon, self.alpha = settings.epsilon, settings.alpha
        self.episodes = 0
        self._offset = 0
        self._root: tuple[int, int, int] = (0, 0, 0)  # the root's last decision: state, form, act
        self._pending: _Record | None = None
        self._holed: _Record | None = None

    # -- the driver's events
    def start(self, ev: Start) -> None:
        if ev.node == 0:
            s = self.settings
            self.epsilon = s.schedule(s.epsilon, s.epsilon_decay, s.epsilon_min, self.episodes)
            self.alpha = s.schedule(s.alpha, s.alpha_decay, s.alpha_min, self.episodes)
            self.episodes += 1
            self._pending = self._holed = None
            return
        state, form, act = self._root
        node = ev.node
        m, size = len(self.invoking[node]), self.nodes[node].game.relational_states
        self._offset = self.base[node] + (state * m + self.invoking[node].index(act)) * size
        self._observe(state, 0, form, act, None, False)  # the root's invoking turn, its reward to come

    def decide(self, ev: Decision) -> int:
        acts = self.allowed[ev.node][ev.form]
        if len(acts) == 1:
            act = acts[0]
        elif self.rng.random() < self.epsilon:
            act = acts[self.rng.integers(len(acts))]
        else:
            v = self.q.get(self._id(ev.node, ev.state))
            act = acts[v.index(max(v))] if v is not None else acts[0]
        if ev.node == 0:
            self._root = (ev.state, ev.form, act)
        return act

    def step(self, ev: Step) -> None:
        if ev.node == 0 and ev.invocation is not None:
            self._fill(ev.own)
            if ev.done and self._pending is not None:
                self._close(None)
            return
        self._observe(self._id(ev.node, ev.state), ev.node, ev.form, ev.act, ev.own, ev.done and ev.node == 0)

    def end(self, ev: End) -> None:
        pass

    # -- the semi-Markov steps, as QAgent.observe takes them
    def _id(self, node: int, state: int) -> int:
        return state if node == 0 else self._offset + state

    def _observe(self, sid: int, node: int, form: int, act: int, reward: float | None, done: bool) -> None:
        gamma = self.settings.gamma
        if self.decides[node][form]:
            if self._pending is not None:
                self._close(sid)
            self._pending = _Record(sid, node, form, self.position[node][form][act])
        rec = self._pending
        if rec is not None:
            if reward is None:
                rec.hole = len(rec.terms)
                rec.terms.append(gamma**rec.k)  # the discount, until the reward is known
                self._holed = rec
            else:
                rec.terms.append(gamma**rec.k * reward)
            rec.k += 1
        if done and self._pending is not None:
            self._close(None)

    def _close(self, next_id: int | None) -> None:
        rec, self._pending = self._pending, None
        assert rec is not None
        boot = None
        if next_id is not None:
            nxt = self.q.get(next_id)  # an unseen state's values are all 0
            boot = self.settings.gamma**rec.k * (max(nxt) if nxt is not None else 0.0)
        if rec.hole is not None:
            rec.boot = boot
            rec.k = -1  # closed: updated when the hole is filled
            return
        self._update(rec, boot)

    def _fill(self, reward: float) -> None:
        rec, self._holed = self._holed, None
        if rec is None or rec.hole is None:
            return
        rec.terms[rec.hole] *= reward
        rec.hole = None
        if rec.k == -1:
            self._update(rec, rec.boot)

    def _update(self, rec: _Record, boot: float | None) -> None:
        target = 0.0
        for t in rec.terms:
            target += t
        if boot is not None:
            target += boot
        v = self.q.get(rec.id)
        if v is None:
            v = self.q[rec.id] = [0.0] * len(self.allowed[rec.node][rec.form])
        v[rec.act] += self.alpha * (target - v[rec.act])


class _Traces:
    """Per node, what its learner did at each of its turns (as train.Trace, the sessions as the dialogues)."""

    def __init__(self, nodes: list[Node]):
        self.states = [array("q") for _ in nodes]
        self.codes = [array("q") for _ in nodes]
        self.ends = [array("q") for _ in nodes]
        self.n_acts = [n.game.mask.shape[1] for n in nodes]
        self.rewards = [0.0] * len(nodes)  # per node, the totals of its dialogues so far
        self.dialogues = [0] * len(nodes)  # per node, its dialogues so far

    def close(self) -> list[int]:
        """The session's end; each node's turns in it."""
        turns = []
        for node, ends in enumerate(self.ends):
            before = ends[-1] if ends else 0
            ends.append(len(self.codes[node]))
            turns.append(ends[-1] - before)
        return turns


def run_session(henv: HierarchyEnv, ctl, traces: _Traces | None = None) -> Invocation:
    """One session of the driver answered by `ctl` (start, decide, step, end); its root's Invocation."""
    gen = henv.session()
    send, decide, step = gen.send, ctl.decide, ctl.step
    if isinstance(ctl, Agents):  # the learners' own methods, without a layer of calls between
        learners, rng = ctl.learners, ctl.rng
        decide = lambda ev: learners[ev.node].choose(ev.state, ev.form, rng)  # noqa: E731 (the hot loop's)
        step = lambda ev: learners[ev.node].observe(*ev[1:9])  # noqa: E731 (state … duration, as observe takes them)
    ev: Any = next(gen)
    try:
        while True:
            cls = ev.__class__
            if cls is Decision:
                act = decide(ev)
                if traces is not None:
                    traces.states[ev.node].append(ev.state)
                    traces.codes[ev.node].append(ev.form * traces.n_acts[ev.node] + act)
                ev = send(act)
            elif cls is Step:
                step(ev)
                ev = send(None)
            elif cls is Start:
                ctl.start(ev)
                if traces is not None:
                    traces.dialogues[ev.node] += 1
                ev = send(None)
            else:
                ctl.end(ev)
                if traces is not None:
                    traces.rewards[ev.node] += ev.invocation.total
                ev = send(None)
    except StopIteration as stop:
        return stop.value


def node_settings(henv: HierarchyEnv, settings: Settings) -> list[Settings]:
    """Each node's learning settings: the run's for the root (the command line sets the root's only), each
    child's own learning block for the others."""
    return [settings] + [Settings.from_game(n.game) for n in henv.nodes[1:]]


def train_hierarchy(game: CompiledGame, settings: Settings, seed: int = 0, channels: str = "joint",
                    mode: str = "hsmq", baseline: str | None = None,
                    progress: Callable[[int], None] | None = None, should_stop: Callable[[], bool] | None = None,
                    agent_settings: list[Settings] | None = None, tables: dict[str, tuple] | None = None,
                    resume=None):
    """Train every agent of the hierarchy for `settings.dialogues` sessions (the interpreter); a TrainResult
    whose dialogues are the sessions.

    `mode` "hsmq": a QAgent per game; "fixed": the root follows its baseline (`baseline`, else its first) while
    the children learn; "flat": one FlatAgent. `agent_settings` replaces every node's settings (an evaluation's
    frozen ones, say), and `tables` gives agents their starting values by label: (states, q) as policy files
    hold them. `resume` (a train.Checkpoint of version 2) continues an interrupted run exactly."""
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r} ({', '.join(MODES)})")
    henv = HierarchyEnv(game, channels, trace=False, max_turns=settings.max_turns)
    per_node = agent_settings if agent_settings is not None else node_settings(henv, settings)
    henv.gammas = [s.gamma for s in per_node]
    from rdsl.runtime.train import streams

    env_rng, agent_rng = streams(seed) if resume is None else (resume.env_draws, resume.agent_draws)
    progress_so_far = resume.hierarchy if resume is not None else None
    if progress_so_far is not None:
        tables = {**progress_so_far.tables, **(tables or {})}
    ctl = _controller(henv, mode, baseline, per_node, agent_rng, tables)
    n = settings.dialogues
    rewards, turns = np.zeros(n), np.zeros(n, dtype=np.int64)
    goals = np.zeros(n, dtype=np.bool_)
    by_node = np.zeros((len(henv.nodes), n), dtype=np.int64)
    traces = _Traces(henv.nodes)
    first = 0
    if resume is not None:
        first = resume.done
        rewards[:first], turns[:first], goals[:first] = resume.rewards, resume.turns, resume.goals
        _restore(henv, ctl, traces, by_node, progress_so_far)
    henv.reset(env_rng)
    start = time.perf_counter()
    done = n
    for ep in range(first, n):
        if should_stop is not None and should_stop():
            done = ep
            break
        try:
            result = run_session(henv, ctl, traces)
        except GameRuntimeError as e:
            e.dialogue, e.seed = ep + 1, seed
            raise
        rewards[ep], turns[ep], goals[ep] = result.total, result.steps, not henv.root.truncated
        by_node[:, ep] = traces.close()
        if progress is not None:
            progress(ep + 1)
    seconds = time.perf_counter() - start
    return _result(henv, ctl, mode, settings, per_node, seed, channels, seconds, (env_rng, agent_rng),
                   (rewards[:done], turns[:done], goals[:done], by_node[:, :done]), traces)


def _restore(henv: HierarchyEnv, ctl, traces: _Traces, by_node: np.ndarray, progress) -> None:
    """Every node's episodes, trace, turns per session and rewards as a checkpoint left them."""
    for i, node in enumerate(henv.nodes):
        label = node.label
        trace = progress.traces[label]
        traces.states[i].extend(trace.states.tolist())
        traces.codes[i].extend(trace.codes.tolist())
        traces.ends[i].extend(trace.ends.tolist())
        traces.rewards[i] = progress.agent_rewards[label]
        traces.dialogues[i] = progress.episodes[label]
        by_node[i, :len(progress.by_agent[label])] = progress.by_agent[label]
        if isinstance(ctl, Agents):
            ctl.episodes[i] = progress.episodes[label]


def _controller(henv: HierarchyEnv, mode: str, baseline: str | None, per_node: list[Settings], rng: Draws,
                tables: dict[str, tuple] | None):
    """Who answers the driver: a FlatAgent, or Agents (a QAgent per node; the root's baseline when fixed)."""
    if mode == "flat":
        return FlatAgent(henv, per_node[0], rng)
    learners: list = [QAgent(node.game, s) for node, s in zip(henv.nodes, per_node)]
    for node, agent in zip(henv.nodes, learners):
        if tables and node.label in tables:
            agent.load_table(node.game, *tables[node.label])
    if mode == "fixed":
        learners[0] = BaselineAgent(henv.root, baseline)
    return Agents(learners, rng)


def _result(henv: HierarchyEnv, ctl, mode: str, settings: Settings, per_node: list[Settings], seed: int,
            channels: str, seconds: float, draws: tuple[Draws, Draws], runs: tuple, traces: _Traces):
    from rdsl.runtime.train import Trace, TrainResult

    rewards, turns, goals, by_node = runs
    labels = [node.label for node in henv.nodes]
    trace_of = {label: Trace(np.frombuffer(traces.states[i], dtype=np.int64).copy(),
                             np.frombuffer(traces.codes[i], dtype=np.int64).copy(),
                             np.frombuffer(traces.ends[i], dtype=np.int64).copy(), 0)
                for i, label in enumerate(labels)}
    learners = ctl.learners if isinstance(ctl, Agents) else []
    agents = {label: a for label, a in zip(labels, learners) if isinstance(a, QAgent)}
    root = agents.get(labels[0]) or QAgent(henv.game, settings)
    episodes = dict(zip(labels, traces.dialogues))
    return TrainResult(rewards, turns, root, settings, seed, channels, seconds, draws, trace_of[labels[0]], goals,
                       mode=mode if mode != "fixed" else f"fixed:{learners[0].name}", agents=agents,
                       agent_settings=dict(zip(labels, per_node)), episodes=episodes, traces=trace_of,
                       by_agent={label: by_node[i] for i, label in enumerate(labels)},
                       agent_rewards=dict(zip(labels, traces.rewards)),
                       flat=ctl if isinstance(ctl, FlatAgent) else None)
