"""Training: many simulated dialogues, one agent, one seed; the policy, the curve and a summary."""

from __future__ import annotations

import csv
import io
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rdsl.compiler.game import CompiledGame, _atomic_write, _npz_bytes
from rdsl.runtime.agent import QAgent, Settings
from rdsl.runtime.draws import Draws
from rdsl.runtime.env import DialogueEnv

POLICY_FORMAT = "rdsl-policy"
POLICY_VERSION = 1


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
          progress: Callable[[int], None] | None = None, resume: "Checkpoint | None" = None,
          should_stop: Callable[[], bool] | None = None) -> TrainResult:
    """Train for `settings.dialogues` dialogues, or from a checkpoint on; `should_stop` is asked
    between dialogues, and a stopped run returns what a checkpoint needs to continue it exactly."""
    env = DialogueEnv(game, channels, max_turns=settings.max_turns, trace=False)
    agent = QAgent(game, settings)
    n = settings.dialogues
    rewards = np.zeros(n)
    turns = np.zeros(n, dtype=np.int64)
    first = 0
    if resume is None:
        env_rng, agent_rng = streams(seed)
    else:
        first = resume.done
        rewards[:first], turns[:first] = resume.rewards, resume.turns
        agent.load_table(game, resume.states, resume.q)
        env_rng, agent_rng = resume.env_draws, resume.agent_draws
    start = time.perf_counter()
    for ep in range(first, n):
        if should_stop is not None and should_stop():
            return TrainResult(rewards[:ep], turns[:ep], agent, settings, seed, channels,
                               time.perf_counter() - start, (env_rng, agent_rng))
        state = env.reset(env_rng)
        agent.begin(ep)
        total, done = 0.0, False
        while not done:
            form = env.form
            act = agent.choose(state, form, agent_rng)
            nxt, r, done = env.step(act)
            agent.observe(state, form, act, r, nxt, env.form, done)
            state = nxt
            total += r
        rewards[ep] = total
        turns[ep] = env.turns
        if progress is not None:
            progress(ep + 1)
    return TrainResult(rewards, turns, agent, settings, seed, channels, time.perf_counter() - start,
                       (env_rng, agent_rng))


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
    states, table = result.agent.table(game)
    meta = {
        "format": POLICY_FORMAT, "version": POLICY_VERSION, "game": game.name, "source_hash": game.source_hash,
        "settings": asdict(result.settings), "seed": result.seed, "channels": result.channels,
        "system_acts": list(game.system_acts), "relational_states": game.relational_states,
    }
    data = _npz_bytes(states=states, q=table, meta=np.array(json.dumps(meta, sort_keys=True)))
    _atomic_write(path, data)


class PolicyError(Exception):
    """A policy file that cannot be used with this game; the message names the file."""


def load_policy(path: Path, game: CompiledGame) -> tuple[QAgent, dict]:
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            states, table = np.array(z["states"]), np.array(z["q"])
    except FileNotFoundError:
        raise PolicyError(f"{path}: no such policy file") from None
    except Exception as e:
        raise PolicyError(f"{path}: not a readable policy ({e})") from None
    if meta.get("format") != POLICY_FORMAT:
        raise PolicyError(f"{path}: not an rdsl policy")
    if meta.get("version") != POLICY_VERSION:
        raise PolicyError(f"{path}: policy format version {meta.get('version')} is not {POLICY_VERSION}")
    if meta.get("source_hash") != game.source_hash:
        raise PolicyError(f"{path}: trained on another game or another version of it ({meta.get('game')}); retrain it")
    settings = Settings(**meta["settings"])
    agent = QAgent(game, settings)
    agent.load_table(game, states, table)
    return agent, meta


def curve_csv(result: TrainResult) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["dialogue", "reward", "turns"])
    for i, (r, t) in enumerate(zip(result.rewards.tolist(), result.turns.tolist())):
        w.writerow([i + 1, repr(float(r)), int(t)])
    return buf.getvalue().encode()


def summary(result: TrainResult, window: int, game: CompiledGame) -> dict:
    first, last = result.window_means(window)
    total_turns = int(result.turns.sum())
    return {
        "game": game.name, "dialogues": len(result.rewards), "window": window, "seed": result.seed,
        "channels": result.channels, "first_mean": first, "last_mean": last, "turns": total_turns,
        "mean_turns": float(result.turns.mean()) if len(result.turns) else 0.0,
        "seconds": result.seconds, "turns_per_second": total_turns / result.seconds if result.seconds else None,
        "learned_states": len(result.agent.q), "settings": asdict(result.settings),
    }


def write_outputs(out: Path, game: CompiledGame, result: TrainResult, window: int) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    save_policy(out / "policy.npz", game, result)
    _atomic_write(out / "curve.csv", curve_csv(result))
    info = summary(result, window, game)
    doc = dict(info)
    doc.pop("seconds")  # summary.json stays byte-identical across runs of one seed
    doc.pop("turns_per_second")
    _atomic_write(out / "summary.json", (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode())
    return info


# ------------------------------------------------------------ checkpoints
CHECKPOINT_FORMAT = "rdsl-checkpoint"
CHECKPOINT_VERSION = 1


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


def save_checkpoint(path: Path, game: CompiledGame, result: TrainResult, window: int | None = None) -> None:
    states, table = result.agent.table(game)
    env_rng, agent_rng = result.streams
    meta = {
        "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "game": game.name,
        "source_hash": game.source_hash, "settings": asdict(result.settings), "seed": result.seed,
        "channels": result.channels, "done": len(result.rewards),
        "env_draws": env_rng.state(), "agent_draws": agent_rng.state(), "window": window,
    }
    _atomic_write(path, _npz_bytes(rewards=result.rewards, turns=result.turns, states=states, q=table,
                                   meta=np.array(json.dumps(meta, sort_keys=True))))


def load_checkpoint(path: Path, game: CompiledGame) -> Checkpoint:
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: np.array(z[k]) for k in ("rewards", "turns", "states", "q")}
    except FileNotFoundError:
        raise PolicyError(f"{path}: no checkpoint here (a run leaves one when it is interrupted)") from None
    except Exception as e:
        raise PolicyError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise PolicyError(f"{path}: not an rdsl checkpoint")
    if meta.get("version") != CHECKPOINT_VERSION:
        raise PolicyError(f"{path}: checkpoint format version {meta.get('version')} is not {CHECKPOINT_VERSION}")
    if meta.get("source_hash") != game.source_hash:
        raise PolicyError(f"{path}: made for another game or another version of it ({meta.get('game')})")
    try:
        return Checkpoint(int(meta["done"]), arrays["rewards"], arrays["turns"], arrays["states"], arrays["q"],
                          Draws.from_state(meta["env_draws"]), Draws.from_state(meta["agent_draws"]),
                          Settings(**meta["settings"]), int(meta["seed"]), str(meta["channels"]), meta.get("window"))
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise PolicyError(f"{path}: damaged checkpoint ({type(e).__name__}: {e})") from None
