"""Training: many simulated dialogues, one agent, one seed; the policy, the curve and a summary."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import time
from array import array
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rdsl.compiler.game import CompiledGame, _atomic_write, _npz_bytes, file_hashes
from rdsl.errors import RdslUserError
from rdsl.runtime.agent import QAgent, Settings
from rdsl.runtime.draws import Draws
from rdsl.runtime.env import DialogueEnv, check_max_turns
from rdsl.runtime.evaluate import GameRuntimeError
from rdsl.semantics.check import LEARNING_SETTINGS

POLICY_FORMAT = "rdsl-policy"
POLICY_VERSION = 1
USAGE_FORMAT = "rdsl-usage"
USAGE_VERSION = 1
USAGE_FILE = "policy_usage.npz"
VISIT_BINS = 40  # histogram of visits per state: bin k holds the states visited 2**k to 2**(k+1) - 1 times


@dataclass
class Trace:
    """What the robot did at each of its turns, recorded during training (it changes no draw).

    Enough for the acts chosen per form over any last window, and for the visits per state.
    """

    states: np.ndarray  # int64 per robot turn: the state it acted in
    codes: np.ndarray  # int64 per robot turn: form * n_system_acts + act
    ends: np.ndarray  # int64 per traced dialogue: robot turns traced up to its end
    start: int = 0  # the first dialogue traced (later than 0 after resuming an old checkpoint without a trace)


@dataclass
class TrainResult:
    rewards: np.ndarray  # per dialogue done so far
    turns: np.ndarray  # per dialogue done so far
    agent: QAgent
    settings: Settings
    seed: int
    channels: str
    seconds: float
    streams: tuple[Draws, Draws] | None = None  # where the random streams stand, for a checkpoint
    trace: Trace | None = None  # the robot's turns, for the usage file (policy_usage.npz)
    goals: np.ndarray | None = None  # bool per dialogue done so far: it ended at the goal, not at the turn limit
    # a hierarchy's run (rdsl.runtime.hsmq): the dialogues are sessions, `turns` their primitive turns
    mode: str = ""  # "hsmq", "flat" or "fixed:NAME"; "" for a single game
    agents: dict[str, QAgent] | None = None  # the learning agents by label (the root's game name, else its path)
    agent_settings: dict[str, Settings] | None = None  # every node's settings, by label, in pre-order
    episodes: dict[str, int] | None = None  # every node's dialogues so far (a child's: its invocations)
    traces: dict[str, Trace] | None = None  # every node's turns, the sessions as its dialogues
    by_agent: dict[str, np.ndarray] | None = None  # every node's turns in each session
    agent_rewards: dict[str, float] | None = None  # every node's dialogues' rewards, summed over the run
    flat: Any = None  # the FlatAgent of a flat run

    @property
    def hierarchical(self) -> bool:
        return bool(self.mode)

    @property
    def complete(self) -> bool:
        return len(self.rewards) == self.settings.dialogues

    def window_means(self, window: int) -> tuple[float, float]:
        w = max(1, min(window, len(self.rewards)))
        return float(np.mean(self.rewards[:w])), float(np.mean(self.rewards[-w:]))


def streams(seed: int) -> tuple[Draws, Draws]:
    """Independent streams for the simulation and the agent, both from one seed."""
    env_seq, agent_seq = np.random.SeedSequence(seed).spawn(2)
    return Draws(np.random.default_rng(env_seq)), Draws(np.random.default_rng(agent_seq))


def train(game: CompiledGame, settings: Settings, seed: int = 0, channels: str = "joint",
          progress: Callable[[int], None] | None = None, resume: Checkpoint | None = None,
          should_stop: Callable[[], bool] | None = None, backend: str = "compiled", mode: str = "hsmq",
          baseline: str | None = None) -> TrainResult:
    """Train for `settings.dialogues` dialogues, or from a checkpoint on; `should_stop` is asked
    between dialogues (between chunks of them on the compiled backend), and a stopped run returns
    what a checkpoint needs to continue it exactly.

    `backend` "compiled" runs the game's numba kernel where it can (`rdsl.runtime.native`), else
    the interpreter; "interp" always the interpreter. Both give the same bytes for the same seed.

    A game that invokes sub-games trains every agent of its hierarchy over sessions (rdsl.runtime.hsmq):
    `mode` "hsmq" (an agent per game), "fixed" (the root follows `baseline`, else its first, while the
    children learn) or "flat" (one agent over every game's states in context); on the interpreter."""
    check_max_turns(game, settings.max_turns)  # a dialogue's work is bounded, so a signal waits a bounded time
    if game.children:
        return _train_hierarchy(game, settings, seed, channels, progress, resume, should_stop, mode, baseline,
                                backend)
    if mode != "hsmq" or baseline is not None:
        flag = f"--mode {mode}" if mode != "hsmq" else f"--baseline {baseline}"
        raise RdslUserError(f"{flag} is for a game that invokes sub-games; '{game.name}' invokes none")
    if backend == "compiled":
        from rdsl.runtime.native import kernel_for

        kernel, _ = kernel_for(game)
        if kernel is not None:
            with _seeded(seed):
                return kernel.train(settings, seed, channels, progress=progress, resume=resume,
                                    should_stop=should_stop)
    elif backend != "interp":
        raise ValueError(f"unknown backend {backend!r} (compiled or interp)")
    env = DialogueEnv(game, channels, max_turns=settings.max_turns, trace=False)
    agent = QAgent(game, settings)
    n = settings.dialogues
    rewards = np.zeros(n)
    turns = np.zeros(n, dtype=np.int64)
    goals = np.zeros(n, dtype=np.bool_)
    first = 0
    # the trace: plain appends, a few percent of a turn's time; it draws nothing, so it changes no result
    t_states, t_codes, t_ends, t_start = array("q"), array("q"), array("q"), 0
    if resume is None:
        env_rng, agent_rng = streams(seed)
    else:
        first = resume.done
        rewards[:first], turns[:first] = resume.rewards, resume.turns
        goals[:first] = resume.goals if resume.goals is not None else False
        agent.load_table(game, resume.states, resume.q)
        env_rng, agent_rng = resume.env_draws, resume.agent_draws
        if resume.trace is not None:
            t_states.extend(resume.trace.states.tolist())
            t_codes.extend(resume.trace.codes.tolist())
            t_ends.extend(resume.trace.ends.tolist())
            t_start = resume.trace.start
        else:
            t_start = first

    def trace() -> Trace:
        return Trace(np.frombuffer(t_states, dtype=np.int64).copy(), np.frombuffer(t_codes, dtype=np.int64).copy(),
                     np.frombuffer(t_ends, dtype=np.int64).copy(), t_start)

    start = time.perf_counter()
    with _seeded(seed):
        return _run(game, env, agent, settings, seed, channels, first, n, rewards, turns, goals, env_rng, agent_rng,
                    t_states, t_codes, t_ends, trace, progress, should_stop, start)


@contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """A run-time error of a training run (either backend) names the run's seed."""
    try:
        yield
    except GameRuntimeError as e:
        e.seed = seed
        raise


def _train_hierarchy(game, settings, seed, channels, progress, resume, should_stop, mode, baseline,
                     backend) -> TrainResult:
    """A hierarchy's run: on its kernel where it can (a fresh hsmq run), else on the interpreter; both give the
    same bytes."""
    from rdsl.runtime.hsmq import train_hierarchy

    if resume is not None:
        assert resume.hierarchy is not None  # load_checkpoint reads a hierarchy's as version 2
        mode, _, name = resume.hierarchy.mode.partition(":")
        baseline = name or None
    if baseline is not None and mode == "hsmq":
        mode = "fixed"
    if backend == "compiled" and resume is None:
        from rdsl.runtime.native import hierarchy_kernel_for

        kernel, _ = hierarchy_kernel_for(game, mode, baseline=baseline)
        if kernel is not None:
            with _seeded(seed):
                return kernel.train(settings, seed, channels, progress=progress, should_stop=should_stop, mode=mode,
                                    baseline=baseline)
    elif backend != "interp":
        raise ValueError(f"unknown backend {backend!r} (compiled or interp)")
    return train_hierarchy(game, settings, seed, channels, mode=mode, baseline=baseline, progress=progress,
                           should_stop=should_stop, resume=resume)


def _run(game, env, agent, settings, seed, channels, first, n, rewards, turns, goals, env_rng, agent_rng,
         t_states, t_codes, t_ends, trace, progress, should_stop, start) -> TrainResult:
    """The interpreter's dialogues `first` .. `n`-1; an error names the dialogue it happened in (from 1)."""
    n_acts = game.mask.shape[1]
    for ep in range(first, n):
        try:
            result = _dialogue(env, agent, ep, env_rng, agent_rng, t_states, t_codes, n_acts, should_stop)
        except GameRuntimeError as e:
            e.dialogue = ep + 1
            raise
        if result is None:
            return TrainResult(rewards[:ep], turns[:ep], agent, settings, seed, channels,
                               time.perf_counter() - start, (env_rng, agent_rng), trace(), goals[:ep])
        rewards[ep] = result
        turns[ep] = env.turns
        goals[ep] = not env.truncated
        t_ends.append(len(t_codes))
        if progress is not None:
            progress(ep + 1)
    return TrainResult(rewards, turns, agent, settings, seed, channels, time.perf_counter() - start,
                       (env_rng, agent_rng), trace(), goals)


def _dialogue(env, agent, ep, env_rng, agent_rng, t_states, t_codes, n_acts, should_stop) -> float | None:
    """One training dialogue: its total reward, or None when asked to stop before it."""
    if should_stop is not None and should_stop():
        return None
    state = env.reset(env_rng)
    agent.begin(ep)
    total, done = 0.0, False
    while not done:
        form = env.form
        act = agent.choose(state, form, agent_rng)
        t_states.append(state)
        t_codes.append(form * n_acts + act)
        nxt, r, done = env.step(act)
        agent.observe(state, form, act, r, nxt, env.form, done)
        state = nxt
        total += r
    return total


def evaluate(game: CompiledGame, agent: QAgent | None, dialogues: int, seed: int, channels: str = "joint",
             max_turns: int | None = None) -> np.ndarray:
    """Rewards of a fixed policy (greedy in `agent`, or uniformly random among allowed acts when None)."""
    env = DialogueEnv(game, channels, max_turns=max_turns, trace=False)
    env_rng, agent_rng = streams(seed)
    out = np.zeros(dialogues)
    for ep in range(dialogues):
        state = env.reset(env_rng)
        done, total = False, 0.0
        while not done:
            if agent is None:
                acts = env.allowed()
                act = int(acts[agent_rng.integers(len(acts))])
            else:
                act = agent.choose(state, env.form, agent_rng, explore=False)
            state, r, done = env.step(act)
            total += r
        out[ep] = total
    return out


# ------------------------------------------------------------------ files
def save_policy(path: Path, game: CompiledGame, result: TrainResult) -> None:
    if result.hierarchical:
        _atomic_write(path, _policy_v2(game, result))
        return
    states, table = result.agent.table(game)
    meta = {
        "format": POLICY_FORMAT, "version": POLICY_VERSION, "game": game.name, "source_hash": game.source_hash,
        "structure_hash": game.structure_hash, "settings": asdict(result.settings), "seed": result.seed,
        "channels": result.channels,
        "system_acts": list(game.system_acts), "relational_states": game.relational_states,
    }
    data = _npz_bytes(states=states, q=table, meta=np.array(json.dumps(meta, sort_keys=True)))
    _atomic_write(path, data)


POLICY_VERSION_HIERARCHY = 2


def _policy_v2(game: CompiledGame, result: TrainResult) -> bytes:
    """policy.npz of a hierarchy (format version 2): the root's `states` and `q`, then `PATH.states` and `PATH.q`
    for each child that learned, in pre-order; `meta.agents` lists every game of the tree (a flat run's one
    table is `flat.ids` and `flat.q`, its rows over the acts of the game each id is a state of)."""
    from rdsl.runtime.hierarchy import tree

    nodes, agents = tree(game), result.agents or {}
    settings, episodes = result.agent_settings or {}, result.episodes or {}
    arrays: dict[str, np.ndarray] = {}
    described = []
    for n in nodes:
        agent = agents.get(n.label)
        prefix = f"{n.path}." if n.path else ""
        if agent is not None:
            arrays[prefix + "states"], arrays[prefix + "q"] = agent.table(n.game)
        else:  # a baseline or the flat agent decided for it: an empty table
            arrays[prefix + "states"] = np.zeros(0, dtype=np.int64)
            arrays[prefix + "q"] = np.zeros((0, n.game.mask.shape[1]))
        described.append({"name": n.path, "label": n.label, "game": n.game.name, "source_hash": n.game.source_hash,
                          "structure_hash": n.game.structure_hash, "learned": agent is not None,
                          "settings": asdict(settings[n.label]) if n.label in settings else None,
                          "episodes": int(episodes.get(n.label, 0)),
                          "system_acts": list(n.game.system_acts), "relational_states": n.game.relational_states})
    if result.flat is not None:
        arrays["flat.ids"], arrays["flat.q"] = _flat_table(nodes, result.flat)
    meta = {
        "format": POLICY_FORMAT, "version": POLICY_VERSION_HIERARCHY, "game": game.name,
        "source_hash": game.source_hash, "structure_hash": game.structure_hash, "settings": asdict(result.settings),
        "seed": result.seed, "channels": result.channels, "mode": result.mode, "agents": described,
        "system_acts": list(game.system_acts), "relational_states": game.relational_states,
    }
    return _npz_bytes(**arrays, meta=np.array(json.dumps(meta, sort_keys=True)))


def _flat_table(nodes: list, flat) -> tuple[np.ndarray, np.ndarray]:
    """A FlatAgent's values: ids in order, and per id its row over the widest game's acts (NaN elsewhere)."""
    ids = np.array(sorted(flat.q), dtype=np.int64)
    width = max(n.game.mask.shape[1] for n in nodes)
    table = np.full((len(ids), width), np.nan)
    bases = flat.base[1:]
    for row, sid in enumerate(ids.tolist()):
        node = 0 if not bases or sid < bases[0] else max(i for i in range(1, len(nodes)) if flat.base[i] <= sid)
        state = sid if node == 0 else (sid - flat.base[node]) % nodes[node].game.relational_states
        form = int(nodes[node].game.space.forms_of(np.array([state]))[0])
        table[row, flat.allowed[node][form]] = flat.q[sid]
    return ids, table


class PolicyError(RdslUserError):
    """A policy file that cannot be used with this game; the message names the file."""


def _read_npz(path: Path, game: CompiledGame, kind: str, fmt: str, version: int, missing: str,
              foreign: str, same_structure: bool = False) -> tuple[dict, dict[str, np.ndarray]]:
    """An npz file of ours: its JSON meta and arrays, checked for format, version and game (the same
    text, or with `same_structure` the same text but for the simulator's numbers). Only the members
    its format names are read, each bounded by what the game can hold (checked before inflating)."""
    from rdsl.compiler.game import NpzError, read_npz

    try:
        meta = json.loads(str(read_npz(path, {"meta": META_BYTES})["meta"]))
    except FileNotFoundError:
        raise PolicyError(f"{path}: {missing}") from None
    except NpzError as e:
        raise PolicyError(f"{path}: not a readable {kind}: {e}") from None
    except (ValueError, RecursionError) as e:
        raise PolicyError(f"{path}: not a readable {kind} ({type(e).__name__})") from None
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise PolicyError(f"{path}: not an rdsl {kind}")
    if meta.get("version") != version:
        raise PolicyError(f"{path}: {kind} format version {meta.get('version')} is not {version}")
    same = meta.get("source_hash") == game.source_hash
    if not same and same_structure and game.structure_hash:
        same = meta.get("structure_hash") == game.structure_hash
    if not same:
        raise PolicyError(f"{path}: {foreign} ({meta.get('game')})")
    try:
        arrays = read_npz(path, _member_limits(game, meta), optional=OPTIONAL_MEMBERS)
    except NpzError as e:
        raise PolicyError(f"{path}: not a readable {kind}: {e}") from None
    arrays.pop("meta", None)
    return meta, arrays


META_BYTES = 16 << 20
MAX_DIALOGUES = LEARNING_SETTINGS["dialogues"][1]  # the language's own limits
MAX_TURNS = LEARNING_SETTINGS["max_turns"][1]
OPTIONAL_MEMBERS = ("trace_states", "trace_codes", "trace_ends", "goals")


def _member_limits(game: CompiledGame, meta: dict) -> dict[str, int]:
    """The most bytes each member of a policy or checkpoint of `game` may hold (a little over what the
    largest legal one holds: the .npy header included)."""
    header = 4096
    n_states, n_acts = game.relational_states, game.mask.shape[1]
    given = meta.get("settings")
    settings = given if isinstance(given, dict) else {}
    dialogues = settings.get("dialogues", 0)
    max_turns = settings.get("max_turns", 0)
    dialogues = dialogues if isinstance(dialogues, int) and 0 <= dialogues <= MAX_DIALOGUES else 0
    max_turns = max_turns if isinstance(max_turns, int) and 0 <= max_turns <= MAX_TURNS else 0
    turns = dialogues * max_turns
    limits = {"meta": META_BYTES, "states": header + 8 * n_states, "q": header + 8 * n_states * n_acts}
    if game.children:  # a hierarchy's policy: each agent's table, bounded by its own game
        from rdsl.runtime.hierarchy import tree

        for n in tree(game)[1:]:
            n_states, n_acts = n.game.relational_states, n.game.mask.shape[1]
            limits.update({f"{n.path}.states": header + 8 * n_states, f"{n.path}.q": header + 8 * n_states * n_acts})
    if meta.get("format") == CHECKPOINT_FORMAT:
        limits.update(rewards=header + 8 * dialogues, turns=header + 8 * dialogues, goals=header + dialogues,
                      trace_states=header + 8 * turns, trace_codes=header + 8 * turns,
                      trace_ends=header + 8 * dialogues)
        if game.children:  # every node's trace and turns per session; a child's turns at most its limit a turn
            from rdsl.runtime.hierarchy import tree

            limits["turns_per_session"] = header + 8 * dialogues
            for n in tree(game)[1:]:
                most = turns * n.game.program.max_turns
                limits.update({f"{n.path}.trace_states": header + 8 * most, f"{n.path}.trace_codes": header + 8 * most,
                               f"{n.path}.trace_ends": header + 8 * dialogues,
                               f"{n.path}.turns_per_session": header + 8 * dialogues})
    return limits


def _check_settings(raw) -> Settings:
    """A run's settings as a file holds them, every field checked as the language checks it."""
    fields = {f.name for f in dataclasses.fields(Settings)}
    if not isinstance(raw, dict) or set(raw) != fields:
        raise ValueError(f"settings must have exactly the fields {', '.join(sorted(fields))}")
    for name in ("dialogues", "max_turns"):
        v, top = raw[name], (MAX_DIALOGUES if name == "dialogues" else MAX_TURNS)
        if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= top:
            raise ValueError(f"{name} {v!r} is not a whole number from 1 to {top:,}")
    for name in fields - {"dialogues", "max_turns"}:
        v = raw[name]
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 <= v <= 1.0:  # False for NaN
            raise ValueError(f"{name} {v!r} is not a number in [0, 1]")
    return Settings(**raw)


def _check_table(game: CompiledGame, states: np.ndarray, q: np.ndarray) -> None:
    """A policy's values: distinct state ids of the game in order, a finite value for every allowed act."""
    if states.ndim != 1 or states.dtype.kind not in "iu":
        raise ValueError("states is not a vector of state ids")
    if q.shape != (len(states), game.mask.shape[1]) or q.dtype.kind != "f":
        raise ValueError(f"q has the shape {q.shape}, not {(len(states), game.mask.shape[1])}")
    if len(states) and (states.min() < 0 or states.max() >= game.relational_states or np.any(np.diff(states) <= 0)):
        raise ValueError("states are not distinct state ids of the game, in order")
    allowed = game.mask[game.space.forms_of(states)] if len(states) else np.zeros(q.shape, dtype=bool)
    if not np.isfinite(q[allowed]).all():
        raise ValueError("a value of an allowed act is not finite")


def _check_checkpoint(game: CompiledGame, meta: dict, arrays: dict) -> None:
    settings = _check_settings(meta["settings"])
    done, n = meta["done"], settings.dialogues
    if not isinstance(done, int) or not 0 <= done <= n:
        raise ValueError(f"done {done!r} is not a count of dialogues from 0 to {n:,}")
    if not isinstance(meta["seed"], int) or meta["seed"] < 0:
        raise ValueError(f"seed {meta['seed']!r} is not a whole number from 0")
    from rdsl.runtime.env import parse_channels

    parse_channels(game, str(meta["channels"]))
    window = meta.get("window")
    if window is not None and (not isinstance(window, int) or window < 1):
        raise ValueError(f"window {window!r} is not a whole number from 1")
    rewards, turns = arrays["rewards"], arrays["turns"]
    if rewards.shape != (done,) or turns.shape != (done,) or rewards.dtype.kind != "f" or turns.dtype.kind not in "iu":
        raise ValueError(f"rewards and turns do not hold one number for each of the {done:,} dialogues done")
    if not np.isfinite(rewards).all() or (done and (turns.min() < 1 or turns.max() > settings.max_turns)):
        raise ValueError("a reward is not finite, or a dialogue's turns lie outside 1 to max_turns")
    if "goals" in arrays and arrays["goals"].shape != (done,):
        raise ValueError("goals does not hold one flag per dialogue done")
    _check_table(game, arrays["states"], arrays["q"])
    traced = [k for k in ("trace_states", "trace_codes", "trace_ends") if k in arrays]
    if traced:
        if len(traced) != 3:
            raise ValueError("a trace needs its states, codes and ends")
        ts, tc, te = (arrays[k] for k in ("trace_states", "trace_codes", "trace_ends"))
        start = meta.get("trace_start", 0)
        if not isinstance(start, int) or not 0 <= start <= done or te.shape != (done - start,) or ts.shape != tc.shape:
            raise ValueError("the trace does not cover the dialogues it says")
        n_codes = game.mask.size
        if len(tc) and (tc.min() < 0 or tc.max() >= n_codes or ts.min() < 0 or ts.max() >= game.relational_states):
            raise ValueError("the trace names states or acts the game does not have")
        if len(te) and (np.any(np.diff(te) < 0) or te.min() < 0 or te.max() > len(tc)):
            raise ValueError("the trace's dialogue ends are out of order")
    for key in ("env_draws", "agent_draws"):
        Draws.from_state(meta[key])  # raises ValueError on anything but a stream it wrote


def load_policy(path: Path, game: CompiledGame, same_structure: bool = False) -> tuple[QAgent, dict]:
    """A policy of this game; with `same_structure`, also one of this game with other simulator numbers
    (channels' errors and confidences, the user's coherence and weights: rdsl.compiler.parameters)."""
    meta, arrays = _read_npz(path, game, "policy", POLICY_FORMAT, POLICY_VERSION, "no such policy file",
                             "trained on another game or another version of it; retrain it", same_structure)
    try:
        _check_table(game, arrays["states"], arrays["q"])
        agent = QAgent(game, _check_settings(meta["settings"]))
        agent.load_table(game, arrays["states"], arrays["q"])
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise PolicyError(f"{path}: damaged policy ({type(e).__name__}: {e})") from None
    return agent, meta


def load_policies(path: Path, game: CompiledGame) -> tuple[dict[str, QAgent], dict]:
    """Every learned agent of a hierarchy's policy (format version 2), by label (the root's game name, else its
    path), each checked against its own game; and the file's meta."""
    from rdsl.runtime.hierarchy import tree

    meta, arrays = _read_npz(path, game, "policy", POLICY_FORMAT, POLICY_VERSION_HIERARCHY, "no such policy file",
                             "trained on another game or another version of it; retrain it")
    agents: dict[str, QAgent] = {}
    try:
        described = {a["name"]: a for a in meta["agents"]}
        for n in tree(game):
            prefix = f"{n.path}." if n.path else ""
            if not described[n.path]["learned"]:
                continue
            if described[n.path]["source_hash"] != n.game.source_hash:
                raise ValueError(f"the agent '{n.label}' was trained on another version of {n.game.name}")
            states, q = arrays[prefix + "states"], arrays[prefix + "q"]
            _check_table(n.game, states, q)
            agent = QAgent(n.game, _check_settings(described[n.path]["settings"]))
            agent.load_table(n.game, states, q)
            agents[n.label] = agent
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise PolicyError(f"{path}: damaged policy ({type(e).__name__}: {e})") from None
    return agents, meta


def curve_csv(result: TrainResult) -> bytes:
    """dialogue,reward,turns per dialogue; a hierarchy's per session, then each agent's turns in it
    (`<agent>_turns`, the root's game name, then the sub-games' paths, in pre-order)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    by_agent = result.by_agent or {}
    w.writerow(["dialogue", "reward", "turns", *(f"{label}_turns" for label in by_agent)])
    columns = [v.tolist() for v in by_agent.values()]
    for i, (r, t) in enumerate(zip(result.rewards.tolist(), result.turns.tolist())):
        w.writerow([i + 1, repr(float(r)), int(t), *(int(c[i]) for c in columns)])
    return buf.getvalue().encode()


def summary(result: TrainResult, window: int, game: CompiledGame) -> dict:
    """A run's summary; its window is the one its means are over (no wider than the run)."""
    window = max(1, min(window, len(result.rewards)))
    first, last = result.window_means(window)
    total_turns = int(result.turns.sum())
    return {
        "game": game.name, "dialogues": len(result.rewards), "window": window, "seed": result.seed,
        "channels": result.channels, "first_mean": first, "last_mean": last, "turns": total_turns,
        "mean_turns": float(result.turns.mean()) if len(result.turns) else 0.0,
        "seconds": result.seconds, "turns_per_second": total_turns / result.seconds if result.seconds else None,
        "learned_states": len(result.agent.q), "settings": asdict(result.settings),
        **(_agents_summary(result) if result.hierarchical else {}),
    }


def _agents_summary(result: TrainResult) -> dict:
    """A hierarchy's run: its mode, and per agent (by label, in pre-order) its learned states, its dialogues
    (a child's: its invocations), and the mean reward and turns of one of its dialogues."""
    agents, episodes, rewards = result.agents or {}, result.episodes or {}, result.agent_rewards or {}
    out = {}
    for label, turns in (result.by_agent or {}).items():
        n = int(episodes.get(label, 0))
        agent = agents.get(label)
        out[label] = {"learned_states": len(agent.q) if agent is not None else 0, "episodes": n,
                      "mean_reward": rewards.get(label, 0.0) / n if n else 0.0,
                      "mean_turns": float(turns.sum()) / n if n else 0.0}
    flat = {"learned_states": len(result.flat.q)} if result.flat is not None else {}
    return {"mode": result.mode, "agents": out, **flat}


# ------------------------------------------------------------------ usage
def last_window_acts(trace: Trace, n_forms: int, n_acts: int, dialogues: int, window: int) -> tuple[np.ndarray, int]:
    """Counts [forms × system acts] of the acts chosen in the last `window` of `dialogues` dialogues,
    and the first dialogue counted (later than the window's start only when the trace starts later)."""
    w = max(1, min(window, dialogues))
    first = max(dialogues - w, trace.start)
    k = first - trace.start  # traced dialogues before the window
    lo = int(trace.ends[k - 1]) if k > 0 else 0
    counts = np.bincount(trace.codes[lo:], minlength=n_forms * n_acts)
    return counts.reshape(n_forms, n_acts).astype(np.int64), first


def visits(trace: Trace, n_forms: int, n_acts: int) -> dict[str, np.ndarray]:
    """Robot turns per form, distinct states per form, and the histogram of turns per state (log2 bins)."""
    _, index, counts = np.unique(trace.states, return_index=True, return_counts=True)
    forms = trace.codes[index] // n_acts  # a state id is in one form
    form_visits = np.bincount(forms, weights=counts, minlength=n_forms).astype(np.int64)
    form_states = np.bincount(forms, minlength=n_forms).astype(np.int64)
    bins = np.minimum(np.floor(np.log2(counts)).astype(np.int64), VISIT_BINS - 1)
    hist = np.bincount(bins, minlength=VISIT_BINS).astype(np.int64)
    return {"form_visits": form_visits, "form_states": form_states, "state_visits_hist": hist}


def reduce_trace(game: CompiledGame, trace: Trace) -> dict:
    """A trace made small to travel between processes before the window is known: the visits, and the
    acts' codes (in the smallest integer type) with the dialogues' ends."""
    n_forms, n_acts = game.mask.shape
    return {"codes": trace.codes.astype(np.min_scalar_type(n_forms * n_acts)), "ends": trace.ends,
            "start": trace.start, **visits(trace, n_forms, n_acts)}


def reduced_record(game: CompiledGame, reduced: dict, dialogues: int, window: int) -> dict:
    """usage_record of a reduced trace."""
    n_forms, n_acts = game.mask.shape
    trace = Trace(np.zeros(0, dtype=np.int64), reduced["codes"].astype(np.int64), reduced["ends"], reduced["start"])
    acts, first = last_window_acts(trace, n_forms, n_acts, dialogues, window)
    return {"acts": acts, "from_dialogue": first,
            **{k: reduced[k] for k in ("form_visits", "form_states", "state_visits_hist")}}


def usage_record(game: CompiledGame, trace: Trace, dialogues: int, window: int) -> dict:
    """One run's usage: the last window's acts per form, and where the run went."""
    n_forms, n_acts = game.mask.shape
    acts, first = last_window_acts(trace, n_forms, n_acts, dialogues, window)
    return {"acts": acts, "from_dialogue": first, **visits(trace, n_forms, n_acts)}


def usage_npz(game: CompiledGame, records: list[dict], runs: list[dict], window: int, dialogues: int) -> bytes:
    """policy_usage.npz: arrays with a leading runs axis, and a JSON `meta` naming the runs, forms and acts.

    acts [runs × forms × system acts]: acts chosen per form over the run's last window (exploration included);
    form_visits, form_states [runs × forms]: robot turns and distinct states per form over the whole run;
    state_visits_hist [runs × VISIT_BINS]: bin k counts the states visited 2**k to 2**(k+1) - 1 times.
    """
    meta = {
        "format": USAGE_FORMAT, "version": USAGE_VERSION, "game": game.name, "source_hash": game.source_hash,
        "window": max(1, min(window, dialogues)), "dialogues": dialogues, "forms": list(game.form_names),
        "system_acts": list(game.system_acts),
        "runs": [dict(r, from_dialogue=int(rec["from_dialogue"])) for r, rec in zip(runs, records)],
    }
    arrays = {k: np.stack([rec[k] for rec in records]) for k in ("acts", "form_visits", "form_states",
                                                                  "state_visits_hist")}
    return _npz_bytes(**arrays, mask=game.mask.astype(bool), meta=np.array(json.dumps(meta, sort_keys=True)))


def write_outputs(out: Path, game: CompiledGame, result: TrainResult, window: int) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    save_policy(out / "policy.npz", game, result)
    if result.trace is not None:
        n = len(result.rewards)
        record = usage_record(game, result.trace, n, window)
        _atomic_write(out / USAGE_FILE, usage_npz(game, [record], [{"seed": result.seed, "channels": result.channels}],
                                                  window, n))
    _atomic_write(out / "curve.csv", curve_csv(result))
    info = summary(result, window, game)
    doc = dict(info)
    doc.pop("seconds")  # summary.json stays byte-identical across runs of one seed
    doc.pop("turns_per_second")
    # written last, with the hashes of the others: a reader tells this run's set from a half-written one
    names = ["policy.npz", "curve.csv"] + ([USAGE_FILE] if result.trace is not None else [])
    doc["files"] = info["files"] = file_hashes(out, names)
    _atomic_write(out / "summary.json", (json.dumps(doc, indent=2, sort_keys=True, allow_nan=False) + "\n").encode())
    return info


# ------------------------------------------------------------ checkpoints
CHECKPOINT_FORMAT = "rdsl-checkpoint"
CHECKPOINT_VERSION = 1
CHECKPOINT_VERSION_HIERARCHY = 2


@dataclass
class Checkpoint:
    """A run stopped between dialogues: everything needed to continue it as if it never stopped."""

    done: int
    rewards: np.ndarray
    turns: np.ndarray
    states: np.ndarray
    q: np.ndarray
    env_draws: Draws
    agent_draws: Draws
    settings: Settings
    seed: int
    channels: str
    window: int | None = None  # the run's --window, so a resumed run writes the same summary
    trace: Trace | None = None  # the robot's turns so far (None in a checkpoint written before traces)
    goals: np.ndarray | None = None  # per dialogue so far: ended at the goal (None in an older checkpoint)
    hierarchy: HierarchyProgress | None = None  # a hierarchy's run (version 2): every agent's part


@dataclass
class HierarchyProgress:
    """Where every agent of a hierarchy's run stands, by label in pre-order (a checkpoint of version 2)."""

    mode: str  # "hsmq" or "fixed:NAME" (a flat run is not checkpointed)
    tables: dict[str, tuple[np.ndarray, np.ndarray]]  # the learning agents' (states, q)
    episodes: dict[str, int]
    traces: dict[str, Trace]
    by_agent: dict[str, np.ndarray]
    agent_rewards: dict[str, float]


def save_checkpoint(path: Path, game: CompiledGame, result: TrainResult, window: int | None = None) -> None:
    if result.hierarchical:
        _atomic_write(path, _checkpoint_v2(game, result, window))
        return
    states, table = result.agent.table(game)
    assert result.streams is not None  # train() and the kernel always say where their streams stand
    env_rng, agent_rng = result.streams
    meta = {
        "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "game": game.name,
        "source_hash": game.source_hash, "settings": asdict(result.settings), "seed": result.seed,
        "channels": result.channels, "done": len(result.rewards),
        "env_draws": env_rng.state(), "agent_draws": agent_rng.state(), "window": window,
    }
    trace = {}
    if result.trace is not None:
        meta["trace_start"] = result.trace.start
        trace = {"trace_states": result.trace.states, "trace_codes": result.trace.codes,
                 "trace_ends": result.trace.ends}
    if result.goals is not None:
        trace["goals"] = result.goals
    _atomic_write(path, _npz_bytes(rewards=result.rewards, turns=result.turns, states=states, q=table, **trace,
                                   meta=np.array(json.dumps(meta, sort_keys=True))))


def _checkpoint_v2(game: CompiledGame, result: TrainResult, window: int | None) -> bytes:
    """A hierarchy's checkpoint (format version 2): the sessions so far, both streams, and per node (the root's
    members unprefixed, a child's prefixed by its path) its table, trace and turns per session."""
    from rdsl.runtime.hierarchy import tree

    if result.flat is not None:
        raise RdslUserError("a flat run cannot be resumed: its one table is not checkpointed")
    assert result.streams is not None and result.traces is not None and result.by_agent is not None
    env_rng, agent_rng = result.streams
    arrays: dict[str, np.ndarray] = {"rewards": result.rewards, "turns": result.turns}
    if result.goals is not None:
        arrays["goals"] = result.goals
    agents, described = result.agents or {}, []
    for n in tree(game):
        prefix = f"{n.path}." if n.path else ""
        agent = agents.get(n.label)
        if agent is not None:
            arrays[prefix + "states"], arrays[prefix + "q"] = agent.table(n.game)
        else:
            arrays[prefix + "states"] = np.zeros(0, dtype=np.int64)
            arrays[prefix + "q"] = np.zeros((0, n.game.mask.shape[1]))
        trace = result.traces[n.label]
        arrays.update({prefix + "trace_states": trace.states, prefix + "trace_codes": trace.codes,
                       prefix + "trace_ends": trace.ends, prefix + "turns_per_session": result.by_agent[n.label]})
        described.append({"name": n.path, "label": n.label, "learned": agent is not None,
                          "episodes": int((result.episodes or {}).get(n.label, 0)),
                          "reward": float((result.agent_rewards or {}).get(n.label, 0.0))})
    meta = {
        "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION_HIERARCHY, "game": game.name,
        "source_hash": game.source_hash, "settings": asdict(result.settings), "seed": result.seed,
        "channels": result.channels, "done": len(result.rewards), "mode": result.mode, "agents": described,
        "env_draws": env_rng.state(), "agent_draws": agent_rng.state(), "window": window,
    }
    return _npz_bytes(**arrays, meta=np.array(json.dumps(meta, sort_keys=True)))


def _load_checkpoint_v2(path: Path, game: CompiledGame) -> Checkpoint:
    from rdsl.runtime.hierarchy import tree

    meta, arrays = _read_npz(path, game, "checkpoint", CHECKPOINT_FORMAT, CHECKPOINT_VERSION_HIERARCHY,
                             "no checkpoint here (a run leaves one when it is interrupted)",
                             "made for another game or another version of it")
    try:
        settings, done = _check_settings(meta["settings"]), meta["done"]
        if not isinstance(done, int) or not 0 <= done <= settings.dialogues:
            raise ValueError(f"done {done!r} is not a count of sessions from 0 to {settings.dialogues:,}")
        mode = str(meta["mode"])
        if mode != "hsmq" and not mode.startswith("fixed:"):
            raise ValueError(f"mode {mode!r} is not hsmq or fixed:NAME")
        described = {a["name"]: a for a in meta["agents"]}
        progress = HierarchyProgress(mode, {}, {}, {}, {}, {})
        for n in tree(game):
            prefix, about = (f"{n.path}." if n.path else ""), described[n.path]
            if about["learned"]:
                _check_table(n.game, arrays[prefix + "states"], arrays[prefix + "q"])
                progress.tables[n.label] = (arrays[prefix + "states"], arrays[prefix + "q"])
            progress.traces[n.label] = _checked_trace(n.game, arrays, prefix, done)
            progress.by_agent[n.label] = arrays[prefix + "turns_per_session"].astype(np.int64)
            progress.episodes[n.label] = int(about["episodes"])
            progress.agent_rewards[n.label] = float(about["reward"])
        rewards, turns, goals = arrays["rewards"], arrays["turns"], arrays["goals"].astype(bool)
        if any(a.shape != (done,) for a in (rewards, turns, goals, *progress.by_agent.values())):
            raise ValueError(f"the sessions' arrays do not hold one value for each of the {done:,} sessions done")
        return Checkpoint(done, rewards, turns, arrays["states"], arrays["q"], Draws.from_state(meta["env_draws"]),
                          Draws.from_state(meta["agent_draws"]), settings, int(meta["seed"]), str(meta["channels"]),
                          meta.get("window"), progress.traces[tree(game)[0].label], goals, progress)
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError, IndexError) as e:
        raise PolicyError(f"{path}: damaged checkpoint ({type(e).__name__}: {e})") from None


def _checked_trace(game: CompiledGame, arrays: dict, prefix: str, done: int) -> Trace:
    ts, tc, te = (arrays[prefix + k].astype(np.int64) for k in ("trace_states", "trace_codes", "trace_ends"))
    if te.shape != (done,) or ts.shape != tc.shape or (len(te) and (np.any(np.diff(te) < 0) or te[-1] != len(tc))):
        raise ValueError("a trace does not cover the sessions it says")
    if len(tc) and (tc.min() < 0 or tc.max() >= game.mask.size or ts.min() < 0 or ts.max() >= game.relational_states):
        raise ValueError("a trace names states or acts its game does not have")
    return Trace(ts, tc, te, 0)


def load_checkpoint(path: Path, game: CompiledGame) -> Checkpoint:
    if game.children:
        return _load_checkpoint_v2(path, game)
    meta, arrays = _read_npz(path, game, "checkpoint", CHECKPOINT_FORMAT, CHECKPOINT_VERSION,
                             "no checkpoint here (a run leaves one when it is interrupted)",
                             "made for another game or another version of it")
    try:
        _check_checkpoint(game, meta, arrays)
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as e:
        raise PolicyError(f"{path}: damaged checkpoint ({type(e).__name__}: {e})") from None
    traced = {k: arrays[k] for k in ("trace_states", "trace_codes", "trace_ends") if k in arrays}
    try:
        trace = None
        if len(traced) == 3:
            trace = Trace(traced["trace_states"].astype(np.int64), traced["trace_codes"].astype(np.int64),
                          traced["trace_ends"].astype(np.int64), int(meta.get("trace_start", 0)))
        return Checkpoint(int(meta["done"]), arrays["rewards"], arrays["turns"], arrays["states"], arrays["q"],
                          Draws.from_state(meta["env_draws"]), Draws.from_state(meta["agent_draws"]),
                          Settings(**meta["settings"]), int(meta["seed"]), str(meta["channels"]), meta.get("window"),
                          trace, arrays["goals"].astype(bool) if "goals" in arrays else None)
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise PolicyError(f"{path}: damaged checkpoint ({type(e).__name__}: {e})") from None
