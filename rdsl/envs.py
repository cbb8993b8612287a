"""Gymnasium face: any compiled game as a `gymnasium.Env`.

    import gymnasium
    import rdsl.envs  # registers "rdsl/Dialogue-v0"

    env = gymnasium.make("rdsl/Dialogue-v0", game="games/arm_imitation.rdl", channels="joint")
    obs, info = env.reset(seed=7)
    obs, reward, terminated, truncated, info = env.step(int(info["action_mask"].nonzero()[0][0]))

Without the import, gymnasium's module prefix loads it: ``gymnasium.make("rdsl.envs:rdsl/Dialogue-v0", ...)``
(gymnasium 1.x has no entry-point plugins).

* **Actions**: ``Discrete(n_system_acts)``, in the order of ``game.system_acts``.
* **Observation**: a ``Dict``; by default ``{"state": Discrete(relational_states), "belief": Box(0, 1, (F,))}``.
  ``observe=`` picks the keys from ``state`` (the relational state id), ``belief`` (below),
  ``form`` (``Discrete(n_forms)``, the current form's index) and ``fields`` (``Box(0, 1, (n_fields,))``,
  each field's value index divided by its domain size − 1; the propositional state, for neural
  policies, since a one-hot over the relational states is huge).
* **Belief features**, float32 in [0, 1], for each belief in declaration order: its posterior over
  the estimate node's states in each slot, ``slots × states`` flattened slot-major (a row of zeros
  for a slot without evidence), then its score ``belief(name)``; after all the beliefs, one last
  feature: the turns taken divided by ``max_turns``. ``belief_layout(game)`` names every feature.
* **info** at reset and at every step: ``action_mask`` (a new ``np.int8`` array, 1 where the act is
  allowed: gymnasium's convention, so ``env.action_space.sample(mask=info["action_mask"])`` works;
  ``action_masks()`` returns the same for sb3-contrib's MaskablePPO), ``form`` (its name),
  ``turns`` and, after a step, ``masked`` (whether the act was masked).
* **Masked acts.** Every act of the action space may be passed to ``step`` (``check_env`` samples
  acts without a mask). With ``masked="skip"`` (the default) a masked act is not performed: the turn
  passes with nothing said and costs ``masked_reward`` (default: the game's ``turn`` reward).
  With ``masked="raise"`` it raises ``ValueError``. An act outside the action space always raises.
* **Episodes.** ``terminated`` when the goal form holds; ``truncated`` at ``max_turns``.
* **Seeding.** ``reset(seed=s)`` reseeds ``self.np_random`` and the dialogue draws from it: the
  same seed gives the same episodes, and the first one is the one ``DialogueEnv.reset(s)`` gives.
  ``reset()`` without a seed goes on with the same stream.
* **Rendering.** ``render_mode="ansi"``: ``render()`` returns the last turn as text.

**A game with sub-games** (docs/design/hierarchy.md, section 4.5) is a session per episode. With
``hierarchy="root"`` (the default for such a game) the caller is the root's agent: the action space is
the root's system acts, and the observation, mask, belief features and ``core`` are the root's. An act
that invokes a sub-game runs that game's whole dialogue inside ``step``, its acts chosen by its own
agent: greedy from ``policy`` (a ``policy.npz`` of the hierarchy) when one is given, else learning as
it goes (Q-learning with its game's learning block, one episode per invocation, ε-greedy from a stream
of its own). The step's reward is every primitive reward of the turn, the sub-game's included, summed;
``info["duration"]`` is the primitive steps it took (τ = 1 + the sub-game's) and ``info["discounted"]``
the reward discounted to the step's start (R = r + Σ_j γ^(j+1)·r_j), for SMDP-aware learners. The same
seed gives the same sessions as ``HierarchyEnv`` driven by the same agents. With ``hierarchy="flat"``
(`FlatSessionGymEnv`) the caller takes every decision of every game, one primitive turn a step, over the
flat agent's composite states.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from rdsl.compiler.game import CompiledGame
from rdsl.runtime.agent import QAgent, Settings
from rdsl.runtime.draws import Draws
from rdsl.runtime.env import FALSE_ALARM, DialogueEnv, TurnRecord
from rdsl.runtime.hierarchy import Decision, End, HierarchyEnv, Start, Step

ENV_ID = "rdsl/Dialogue-v0"
OBSERVATION_KEYS = ("state", "belief", "form", "fields")
HIERARCHY_MODES = ("root", "flat")

_compiled: dict[tuple, CompiledGame] = {}


def load_game(game: str | os.PathLike | CompiledGame, unbind: tuple[str, ...] | list[str] = (),
              max_states: int | None = None) -> CompiledGame:
    """A CompiledGame from a game, a compiled-game directory or a `.rdl` file (compiled once per file version)."""
    if isinstance(game, CompiledGame):
        if unbind:
            raise ValueError("unbind applies when compiling a .rdl file, not to a CompiledGame")
        return game
    path = Path(game)
    if path.is_dir():
        if unbind:
            raise ValueError(f"{path}: unbind applies when compiling a .rdl file, not to a compiled game")
        return CompiledGame.load(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no game file or compiled-game directory here")
    from rdsl.compiler.compile import DEFAULT_STATE_BUDGET, compile_file
    from rdsl.diagnostics import RdslError

    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size, tuple(sorted(unbind)), max_states)
    hit = _compiled.get(key)
    if hit is None:
        try:
            hit, _, _ = compile_file(path, budget=max_states or DEFAULT_STATE_BUDGET, unbind=tuple(unbind))
        except RdslError as e:
            first = "; ".join(d.message for d in e.diagnostics if d.is_error)
            raise ValueError(f"{path}: the game does not compile: {first}") from e
        _compiled[key] = hit
    return hit


def belief_layout(game: CompiledGame) -> list[str]:
    """The name of each belief feature: `belief[slot]=state`, `belief.score`, then `turns/max_turns`."""
    names = []
    for b in game.model.beliefs:
        states = next(n for n in b.nodes if n.name == b.estimate).states
        names += [f"{b.name}[{i}]={s}" for i in range(b.slots) for s in states]
        names.append(f"{b.name}.score")
    names.append("turns/max_turns")
    return names


def _action_of(action, n: int) -> int:
    """An action as an int, or ValueError: integers only (numpy's and 0-d integer arrays too), never a bool, a
    float, None or an array of several."""
    if isinstance(action, np.ndarray) and action.ndim == 0:
        action = action[()]
    ok = isinstance(action, (int, np.integer)) and not isinstance(action, (bool, np.bool_))
    if not ok or not 0 <= int(action) < n:
        raise ValueError(f"action {action!r} is not in the action space Discrete({n}): give a whole number")
    return int(action)


class SubAgents:
    """The agents of a hierarchy's sub-games, for a caller that plays the root: one QAgent per node below it,
    greedy with the values of `tables` (node index -> (states, q)) where given, else learning from each Step
    with its own game's learning block, its schedules over that node's invocations."""

    def __init__(self, env: HierarchyEnv, tables: dict[int, tuple[np.ndarray, np.ndarray]] | None = None):
        self.agents: dict[int, QAgent] = {}
        self.learning = tables is None
        self.episodes = dict.fromkeys(range(1, len(env.nodes)), 0)
        for i, node in enumerate(env.nodes[1:], start=1):
            agent = QAgent(node.game, Settings.from_game(node.game))
            if tables is not None and i in tables:
                agent.load_table(node.game, *tables[i])
            self.agents[i] = agent

    def start(self, event: Start) -> None:
        if self.learning and event.node:
            self.agents[event.node].begin(self.episodes[event.node])
            self.episodes[event.node] += 1

    def choose(self, event: Decision, rng: Draws) -> int:
        return self.agents[event.node].choose(event.state, event.form, rng, explore=self.learning)

    def observe(self, event: Step) -> None:
        if self.learning and event.node:
            self.agents[event.node].observe(event.state, event.form, event.act, event.reward, event.next_state,
                                            event.next_form, event.done, event.duration)


class DialogueGymEnv(gymnasium.Env):
    """One simulated dialogue of a compiled game per episode (see the module's docstring)."""

    # a plain class attribute, as gymnasium.Env declares it (a ClassVar would clash with the base's declaration)
    metadata = {"render_modes": ["ansi"], "render_fps": 4}  # noqa: RUF012
    action_space: spaces.Discrete  # one action per system act (the base declares any Space)

    def __init__(self, game: str | os.PathLike | CompiledGame, channels: str | None = "joint",
                 max_turns: int | None = None, unbind: tuple[str, ...] | list[str] = (),
                 max_states: int | None = None, observe: tuple[str, ...] | list[str] = ("state", "belief"),
                 masked: str = "skip", masked_reward: float | None = None, render_mode: str | None = None,
                 hierarchy: str | None = None, policy: str | os.PathLike | None = None):
        if max_turns is not None and (not isinstance(max_turns, (int, np.integer)) or isinstance(max_turns, bool)
                                      or max_turns < 1):
            raise ValueError(f"max_turns {max_turns!r} is not a whole number from 1")
        if masked_reward is not None and not (isinstance(masked_reward, (int, float, np.number))
                                              and math.isfinite(masked_reward)):
            raise ValueError(f"masked_reward {masked_reward!r} is not a finite number")
        self.game = load_game(game, unbind, max_states)
        self.hierarchy = _hierarchy_mode(self.game, hierarchy, policy)
        self.session: HierarchyEnv | None = None
        if self.hierarchy is None:
            self.core = DialogueEnv(self.game, channels=channels, max_turns=max_turns, trace=True)
        else:
            self.session = HierarchyEnv(self.game, channels=channels, trace=True, max_turns=max_turns)
            self.core = self.session.root
            self.sub_agents = SubAgents(self.session, _policy_tables(self.session, policy))
        self._events: Any = None  # the running session's generator (a hierarchy)
        self._agent_draws: Draws | None = None
        self._agent_draws_for: Draws | None = None
        self._root_step: Step | None = None
        if masked not in ("skip", "raise"):
            raise ValueError(f"masked must be 'skip' or 'raise', not {masked!r}")
        unknown = [k for k in observe if k not in OBSERVATION_KEYS]
        if unknown or not observe:
            raise ValueError(f"observe: {unknown or 'nothing'}; choose from {', '.join(OBSERVATION_KEYS)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.masked = masked
        self.masked_reward = masked_reward
        self.render_mode = render_mode
        self.observe = tuple(observe)
        m = self.game.model
        self._beliefs = [(self.core.trackers[b.name], b.slots,
                          len(next(n for n in b.nodes if n.name == b.estimate).states)) for b in m.beliefs]
        self.n_belief_features = sum(s * k + 1 for _, s, k in self._beliefs) + 1
        self._sizes = np.array([max(f.domain.size - 1, 1) for f in m.fields], dtype=np.float64)
        every = {
            "state": spaces.Discrete(self.game.relational_states),
            "belief": spaces.Box(0.0, 1.0, (self.n_belief_features,), dtype=np.float32),
            "form": spaces.Discrete(len(m.forms)),
            "fields": spaces.Box(0.0, 1.0, (len(m.fields),), dtype=np.float32),
        }
        self.observation_space = spaces.Dict({k: every[k] for k in self.observe})
        self.action_space = spaces.Discrete(len(m.system_acts))
        self._draws: Draws | None = None
        self._draws_for: np.random.Generator | None = None
        self._last: tuple[str, int] | None = None

    def _action(self, action) -> int:
        return _action_of(action, int(self.action_space.n))

    # ------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        if self._draws is None or seed is not None or self._draws_for is not rng:
            self._draws, self._draws_for = Draws(rng), rng
        if self.session is None:
            self.core.reset(self._draws)
        else:
            self._begin_session()
        self._last, self._root_step = None, None
        return self._observation(), self._info()

    def step(self, action):
        core = self.core
        if core.ctx is None or core.done:
            raise RuntimeError("call reset() before step(), and again after an episode ends")
        act = self._action(action)
        masked = not core.mask[act]
        step: Step | None = None
        if masked:
            form = self.game.form_names[core.form]
            if self.masked == "raise":
                raise ValueError(f"act {act} ({self.game.system_acts[act]}) is masked in form {form}; "
                                 f"allowed: {', '.join(self.game.system_acts[a] for a in core.allowed())}")
            if self.masked_reward is not None:
                reward = float(self.masked_reward)
            else:
                turn = core.run.turn_reward
                reward = float(turn(core.ctx)) if turn is not None else 0.0
            core.turns += 1
            if core.turns >= core.max_turns:
                core.done = core.truncated = True
        elif self.session is None:
            _, reward, _ = core.step(act)
        else:
            step = self._root_turn(act)
            inv = step.invocation
            reward = step.own + (inv.total if inv is not None else 0.0)
        self._last = ("masked" if masked else "turn", act)
        info = self._info()
        info["masked"] = masked
        if self.session is not None:
            info["duration"], info["discounted"] = (1, float(reward)) if step is None else (step.duration, step.reward)
        return self._observation(), float(reward), bool(core.done and not core.truncated), bool(core.truncated), info

    def action_masks(self) -> np.ndarray:
        """The allowed acts of the current state (an int8 array, 1 where allowed), as MaskablePPO asks for them."""
        return np.array(self.core.mask, dtype=np.int8)

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        return self.describe_last_turn()

    # ------------------------------------------------------------ a hierarchy's session
    def _begin_session(self) -> None:
        """A new session: the root's dialogue up to its first decision, from the episode's streams (the agents
        of the sub-games draw from a stream spawned from the episode's generator, not from the dialogue's)."""
        assert self.session is not None and self._draws is not None
        if self._agent_draws is None or self._agent_draws_for is not self._draws:
            seq = self.np_random.bit_generator.seed_seq
            assert isinstance(seq, np.random.SeedSequence)
            self._agent_draws = Draws(np.random.default_rng(seq.spawn(1)[0]))
            self._agent_draws_for = self._draws
        self.session.reset(self._draws)
        self._events = self.session.session()
        self._run_to_root(next(self._events))

    def _run_to_root(self, event) -> Step | None:
        """Answer the session's events up to the root's next decision (or its end): the sub-games' decisions
        by their agents. Returns the root's Step among them, if any."""
        root_step = None
        while True:
            if isinstance(event, Decision):
                if event.node == 0:
                    return root_step
                assert self._agent_draws is not None
                event = self._events.send(self.sub_agents.choose(event, self._agent_draws))
                continue
            if isinstance(event, Start):
                self.sub_agents.start(event)
            elif isinstance(event, Step):
                if event.node == 0:
                    root_step = event
                else:
                    self.sub_agents.observe(event)
            try:
                event = self._events.send(None)
            except StopIteration:
                self._events = None
                return root_step

    def _root_turn(self, act: int) -> Step:
        step = self._run_to_root(self._events.send(act))
        assert step is not None  # every act sent to the root's decision comes back as its Step
        self._root_step = step
        return step

    # ------------------------------------------------------------ reading
    @property
    def state(self) -> int:
        return self.core.state

    def belief_features(self) -> np.ndarray:
        out = np.zeros(self.n_belief_features, dtype=np.float32)
        i = 0
        for tracker, slots, k in self._beliefs:
            posts = tracker.posteriors()
            for s in range(slots):
                if posts[s] is not None:
                    out[i + s * k:i + (s + 1) * k] = posts[s]
            i += slots * k
            out[i] = tracker.score()
            i += 1
        out[i] = self.core.turns / self.core.max_turns
        return np.clip(out, 0.0, 1.0, out=out)

    def describe_last_turn(self) -> str:
        g, core = self.game, self.core
        lines = []
        if self._last is None:
            lines.append(f"turn 0 · form {g.form_names[core.form]}")
        elif self._last[0] == "masked":
            lines.append(f"turn {core.turns} · robot: {g.system_acts[self._last[1]]} is masked: the turn passes")
        else:
            rec: TurnRecord = core.history[-1]
            lines.append(f"turn {core.turns} · robot: {g.system_acts[rec.act]}   reward {rec.reward:g}")
            inv = self._root_step.invocation if self._root_step is not None else None
            if inv is not None and self.session is not None:
                child = self.session.nodes[self.session.nodes[0].invokes[rec.act]]
                lines.append(f"  played {child.label}: {inv.turns} turns, reward {inv.total:g} ({inv.ended}); "
                             + ", ".join(f"{child.name}.{k} = {v}" for k, v in inv.outcomes.items()))
            lines.append("  user said: " + (", ".join(g.user_acts[u] for u in rec.said) or "nothing"))
            channels = g.model.channels
            for r in rec.recognitions:
                mark = "" if r.heard == r.said else "  (a false alarm: nobody said it)" if r.said == FALSE_ALARM \
                    else f"  (said {g.user_acts[r.said]})"
                lines.append(f"  {channels[r.channel].name} heard: {g.user_acts[r.heard]} @ {r.confidence:.2f}{mark}")
            lines.append("  perceived: " + (", ".join(g.user_acts[u] for u in rec.perceived) or "nothing"))
        end = " · goal" if core.done and not core.truncated else " · cut at max_turns" if core.truncated else ""
        lines.append(f"  now: form {g.form_names[core.form]} (state {core.state}){end}")
        if not core.done:
            lines.append("  allowed: " + ", ".join(g.system_acts[a] for a in core.allowed()))
        return "\n".join(lines) + "\n"

    # ------------------------------------------------------------ internals
    def _observation(self) -> dict[str, Any]:
        core = self.core
        obs: dict[str, Any] = {}
        for k in self.observe:
            if k == "state":
                obs[k] = np.int64(core.state)
            elif k == "belief":
                obs[k] = self.belief_features()
            elif k == "form":
                obs[k] = np.int64(core.form)
            else:
                assert core.ctx is not None  # an observation is of a dialogue that reset() began
                fields = np.asarray(core.ctx.fields, dtype=np.float64)
                obs[k] = np.clip(fields / self._sizes, 0.0, 1.0).astype(np.float32)
        return obs

    def _info(self) -> dict[str, Any]:
        return {"action_mask": self.action_masks(), "form": self.game.form_names[self.core.form],
                "turns": self.core.turns}


def _hierarchy_mode(game: CompiledGame, hierarchy: str | None, policy) -> str | None:
    """`root` or `flat` for a game with sub-games (root by default), None for a single game."""
    if not game.children:
        if hierarchy is not None or policy is not None:
            raise ValueError(f"hierarchy= and policy= are for a game with sub-games; {game.name} invokes none")
        return None
    mode = hierarchy or "root"
    if mode not in HIERARCHY_MODES:
        raise ValueError(f"hierarchy must be 'root' or 'flat', not {hierarchy!r}")
    return mode


def _policy_tables(session: HierarchyEnv, policy) -> dict[int, tuple[np.ndarray, np.ndarray]] | None:
    """The sub-games' values in a hierarchy's policy.npz (version 2), by node index; None without a policy."""
    if policy is None:
        return None
    from rdsl.runtime.evaluation import policy_tables

    tables, _ = policy_tables(Path(policy), session.game)
    return {i: tables[node.label] for i, node in enumerate(session.nodes) if i and node.label in tables}


def flat_ids(session: HierarchyEnv) -> tuple[list[int], list[int], list[dict[int, int]], int]:
    """The flat agent's composite state ids (docs/design/hierarchy.md, section 3.3), per node: its base, its block
    (how many ids it has: its invoker's block × the invoker's acts that invoke it × its states), per act of its
    invoker that invokes it that act's rank j among them, and the whole id space. A root state s is id s; a state c
    of node G invoked by the j-th such act from its invoker's id p (p − base within the invoker's block) is
    `base_G + ((p − base_P) · m_G + j) · S_G + c`."""
    nodes = session.nodes
    bases, blocks = [0] * len(nodes), [0] * len(nodes)
    ranks: list[dict[int, int]] = [{} for _ in nodes]
    blocks[0], end = nodes[0].game.relational_states, nodes[0].game.relational_states
    for i, node in enumerate(nodes[1:], start=1):
        parent = nodes[node.parent]
        ranks[i] = {a: j for j, a in enumerate(a for a, c in enumerate(parent.invokes) if c == i)}
        bases[i], blocks[i] = end, blocks[node.parent] * len(ranks[i]) * node.game.relational_states
        end += blocks[i]
    return bases, blocks, ranks, end


class FlatSessionGymEnv(gymnasium.Env):
    """A hierarchy as one flat agent's environment (``hierarchy="flat"``): the caller takes every decision of
    every game of the session. The action space is every game's system acts, game g's at its offset
    (``offsets``); the mask is the active game's allowed acts there. The observation is ``game`` (the active
    game's node, pre-order), ``state`` (the flat agent's composite id, `flat_ids`) and ``belief`` (every game's
    belief features, as `belief_layout` names them per game, zeros for a game not running). A step is one
    primitive turn; its reward is the primitive rewards that turn brings (an invoking turn's own reward is
    known when its sub-game ends, and comes with the step that ends it). An act of another game, or masked
    in the active one, is refused with ``masked="raise"``; by default the turn of the active game passes
    (its turn reward, or ``masked_reward``), and at its limit the game ends with its next act (the root's
    episode is cut at once)."""

    # a plain class attribute, as gymnasium.Env declares it (a ClassVar would clash with the base's declaration)
    metadata = {"render_modes": ["ansi"], "render_fps": 4}  # noqa: RUF012
    action_space: spaces.Discrete  # every game's system acts, each game's at its offset

    def __init__(self, game: str | os.PathLike | CompiledGame, channels: str | None = "joint",
                 max_turns: int | None = None, unbind: tuple[str, ...] | list[str] = (),
                 max_states: int | None = None, masked: str = "skip", masked_reward: float | None = None,
                 render_mode: str | None = None):
        if masked not in ("skip", "raise"):
            raise ValueError(f"masked must be 'skip' or 'raise', not {masked!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.game = load_game(game, unbind, max_states)
        if not self.game.children:
            raise ValueError(f"hierarchy='flat' is for a game with sub-games; {self.game.name} invokes none")
        self.hierarchy = "flat"
        self.masked, self.masked_reward, self.render_mode = masked, masked_reward, render_mode
        self.session = HierarchyEnv(self.game, channels=channels, trace=True, max_turns=max_turns)
        nodes = self.session.nodes
        sizes = [len(n.game.system_acts) for n in nodes]
        self.offsets = [int(x) for x in np.concatenate(([0], np.cumsum(sizes)[:-1]))]
        self.bases, self.blocks, self.ranks, space = flat_ids(self.session)
        if space >= 2**63:
            raise ValueError(f"the flat id space of {self.game.name} ({space:.3g} ids) is over int64's")
        self._features = []  # per node: (trackers, slots, states) of its beliefs
        for env in self.session.envs:
            m = env.game.model
            self._features.append([(env.trackers[b.name], b.slots,
                                    len(next(n for n in b.nodes if n.name == b.estimate).states)) for b in m.beliefs])
        self._widths = [sum(s * k + 1 for _, s, k in f) + 1 for f in self._features]
        self.observation_space = spaces.Dict({
            "game": spaces.Discrete(len(nodes)), "state": spaces.Discrete(space),
            "belief": spaces.Box(0.0, 1.0, (sum(self._widths),), dtype=np.float32)})
        self.action_space = spaces.Discrete(sum(sizes))
        self._draws: Draws | None = None
        self._draws_for: np.random.Generator | None = None
        self._events: Any = None
        self._decision: Decision | None = None
        self._ids: list[int] = [0] * len(nodes)  # each running game's id at its latest decision
        self._sent: list[int] = [-1] * len(nodes)  # each game's act at its latest decision
        self._context: list[int] = [0] * len(nodes)  # a running sub-game's context: (invoker's id, j)
        self._active: list[int] = []  # the games running, the root first
        self._last = ""

    # ------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        if self._draws is None or seed is not None or self._draws_for is not rng:
            self._draws, self._draws_for = Draws(rng), rng
        self.session.reset(self._draws)
        self._events, self._active, self._last = self.session.session(), [], ""
        self._advance(next(self._events))
        return self._observation(), self._info()

    def step(self, action):
        if self._events is None or self._decision is None:
            raise RuntimeError("call reset() before step(), and again after an episode ends")
        act = _action_of(action, int(self.action_space.n))
        node = self._decision.node
        env = self.session.envs[node]
        local = act - self.offsets[node]
        masked = not 0 <= local < len(env.game.system_acts) or not env.mask[local]
        if masked:
            if self.masked == "raise":
                allowed = ", ".join(f"{self.offsets[node] + a} {env.game.system_acts[a]}" for a in env.allowed())
                raise ValueError(f"act {act} is masked: the active game is {self.session.nodes[node].label}, "
                                 f"in form {env.game.form_names[env.form]}; allowed: {allowed}")
            turn = env.run.turn_reward
            reward = float(self.masked_reward) if self.masked_reward is not None else (
                float(turn(env.ctx)) if turn is not None else 0.0)
            env.turns += 1
            cut = node == 0 and env.turns >= env.max_turns
            if cut:
                env.done = env.truncated = True
                self._events = None
            self._last = f"{self.session.nodes[node].label}: act {act} is masked: the turn passes"
            info = self._info()
            info["masked"] = True
            return self._observation(), reward, False, cut, info
        self._sent[node] = local
        reward = self._advance(self._events.send(local))
        self._last = f"{self.session.nodes[node].label}: {env.game.system_acts[local]}   reward {reward:g}"
        info = self._info()
        info["masked"] = False
        root = self.session.root
        over = self._events is None
        return self._observation(), reward, bool(over and not root.truncated), bool(over and root.truncated), info

    def action_masks(self) -> np.ndarray:
        mask = np.zeros(self.action_space.n, dtype=np.int8)
        if self._decision is not None and self._events is not None:
            node = self._decision.node
            env = self.session.envs[node]
            mask[self.offsets[node]:self.offsets[node] + len(env.game.system_acts)] = env.mask
        return mask

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        node = self._decision.node if self._decision is not None else 0
        env = self.session.envs[node]
        return (self._last or "turn 0") + f"\n  now: {self.session.nodes[node].label}, form " \
            f"{env.game.form_names[env.form]} (state {env.state})\n"

    # ------------------------------------------------------------ internals
    def _advance(self, event) -> float:
        """Run the session's events to the next decision of any game (or its end); the rewards they bring."""
        reward = 0.0
        while True:
            if isinstance(event, Decision):
                self._decision = event
                self._ids[event.node] = self._id(event)
                return reward
            if isinstance(event, Start):
                self._active.append(event.node)
                if event.node:  # its context: its invoker's id and which of the invoker's acts invoking it
                    parent = self.session.nodes[event.node].parent
                    j = self.ranks[event.node][self._sent[parent]]
                    local = self._ids[parent] - self.bases[parent]
                    self._context[event.node] = local * len(self.ranks[event.node]) + j
            elif isinstance(event, Step):
                reward += event.own
            elif isinstance(event, End) and event.node:
                self._active.remove(event.node)
            try:
                event = self._events.send(None)
            except StopIteration:
                self._events = None
                return reward

    def _id(self, d: Decision) -> int:
        if d.node == 0:
            return d.state
        return self.bases[d.node] + self._context[d.node] * self.session.nodes[d.node].game.relational_states + d.state

    def _observation(self) -> dict[str, Any]:
        node = self._decision.node if self._decision is not None else 0
        out = np.zeros(sum(self._widths), dtype=np.float32)
        at = 0
        for i, (features, width) in enumerate(zip(self._features, self._widths)):
            if i in self._active:
                env = self.session.envs[i]
                k0 = at
                for tracker, slots, k in features:
                    posts = tracker.posteriors()
                    for s in range(slots):
                        if posts[s] is not None:
                            out[k0 + s * k:k0 + (s + 1) * k] = posts[s]
                    k0 += slots * k
                    out[k0] = tracker.score()
                    k0 += 1
                out[k0] = env.turns / env.max_turns
            at += width
        np.clip(out, 0.0, 1.0, out=out)
        return {"game": np.int64(node), "state": np.int64(self._ids[node]), "belief": out}

    def _info(self) -> dict[str, Any]:
        node = self._decision.node if self._decision is not None else 0
        env = self.session.envs[node]
        return {"action_mask": self.action_masks(), "game": self.session.nodes[node].label,
                "form": env.game.form_names[env.form], "turns": env.turns}


def make(game: str | os.PathLike | CompiledGame, hierarchy: str | None = None, **kwargs) -> gymnasium.Env:
    """The environment `gymnasium.make("rdsl/Dialogue-v0", ...)` makes: `FlatSessionGymEnv` for
    ``hierarchy="flat"``, else `DialogueGymEnv`."""
    if hierarchy == "flat":
        return FlatSessionGymEnv(game, **kwargs)
    return DialogueGymEnv(game, hierarchy=hierarchy, **kwargs)


make.metadata = DialogueGymEnv.metadata  # type: ignore[attr-defined]  # gymnasium.make reads the render modes


if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point="rdsl.envs:make")
