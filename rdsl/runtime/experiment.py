"""The paper's experiment for any game: conditions × seeds, in parallel processes.

Each task (condition, seed) is independent and seeded by itself, and results are
gathered in task order, so the numbers are the same whatever the number of jobs.
"""

from __future__ import annotations

import csv
import io
import json
import math
import multiprocessing as mp
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rdsl.compiler.game import CompiledGame, _atomic_write, file_hashes
from rdsl.runtime.agent import Settings
from rdsl.runtime.train import USAGE_FILE, reduce_trace, reduced_record, train, usage_npz

CONDITIONS = ("joint", "speech", "gesture")
BETWEEN, WITHIN = ("last", "last"), ("last", "first")  # which windows a difference compares
# the conditions of a hierarchy that are not channel sets (docs/design/hierarchy.md, section 4.4): one flat
# agent over the whole session, and the root on a `baseline` while the children learn
FLAT, FIXED = "flat", "fixed"
BASELINE = "baseline:"  # a task's condition `baseline:NAME`: the `fixed` condition with its baseline named
SPEED_WINDOW, SPEED_SHARE = 100, 0.9  # the learning speed: a moving mean of 100 reaching 90% of the way


def default_conditions(game: CompiledGame) -> tuple[str, ...]:
    """Joint beliefs, then each channel alone (the arm game's joint, speech, gesture). For a game that invokes
    sub-games: joint, each of the root's channels alone (its beliefs without the games' `observe … after`
    results), flat, and fixed when the root declares a baseline (the companion's joint, gaze, flat, fixed)."""
    names = tuple(ch.name for ch in game.model.channels)
    if game.children:
        return ("joint", *names, FLAT, *((FIXED,) if game.program.baselines else ()))
    return ("joint", *names) if len(names) > 1 else ("joint",)


def condition_problem(game: CompiledGame, condition: str, baseline: str | None = None) -> str | None:
    """Why `condition` is not one of the game's conditions (None when it is): a channel set (the root's sources
    for a hierarchy: its channels and its sub-games), or, for a hierarchy, flat or fixed."""
    from rdsl.runtime.env import parse_channels

    if game.children and condition == FLAT:
        return None
    if game.children and condition == FIXED:
        names = [b.name for b in game.program.baselines]
        if not names:
            return (f"fixed: {game.name} declares no baseline (`baseline NAME {{ ACT when COND … }}` gives the "
                    "root's fixed policy)")
        if baseline is not None and baseline not in names:
            return f"--baseline {baseline}: {game.name} declares no such baseline (it has {', '.join(names)})"
        return None
    try:
        parse_channels(game, condition)
    except ValueError as e:
        extra = " or flat, fixed" if game.children else ""
        return f"{e}{extra}"
    return None


def task_condition(game: CompiledGame, condition: str, baseline: str | None = None) -> str:
    """What a task of `condition` is given to train: the condition itself (channels), or `baseline:NAME` for
    fixed (the first baseline unless `baseline` names one)."""
    if game.children and condition == FIXED:
        return BASELINE + (baseline or game.program.baselines[0].name)
    return condition


def train_options(game: CompiledGame, condition: str) -> dict[str, Any]:
    """A task's channels and, for a hierarchy, its mode, as `train` takes them: hsmq with the condition's
    channels; flat, or fixed with its baseline at the root, both with every source joint."""
    if not game.children:
        return {"channels": condition}
    if condition == FLAT:
        return {"channels": "joint", "mode": FLAT}
    if condition.startswith(BASELINE):
        return {"channels": "joint", "mode": FIXED, "baseline": condition[len(BASELINE):]}
    return {"channels": condition, "mode": "hsmq"}


def agent_states(game: CompiledGame, condition: str) -> dict[str, int]:
    """The relational states of each agent that learns in `condition`, by its name (the root's game name, then
    each sub-game's path): every agent of the hierarchy, the children alone under a baseline, one flat agent."""
    from rdsl.compiler.hierarchy import agents, flat_counts

    if game.children and condition == FLAT:
        return {FLAT: flat_counts(game)[0]}
    out = {(path or g.name): g.relational_states for path, g in agents(game)}
    if game.children and (condition == FIXED or condition.startswith(BASELINE)):
        del out[game.name]
    return out


def not_run(game: CompiledGame, conditions: tuple[str, ...], budget: int) -> dict[str, dict]:
    """The conditions that are not tasks, each with why: a flat agent whose states are over the budget."""
    if FLAT not in conditions or not game.children:
        return {}
    from rdsl.compiler.hierarchy import contexts, flat_relational

    states = agent_states(game, FLAT)[FLAT]
    if states <= budget:
        return {}
    repeats = sorted(((n * flat_relational(game.children[c]), c, n) for c, n in contexts(game).items()), reverse=True)
    why = f"{states:,} relational states, over the budget of {budget:,} (--max-states)"
    if repeats:
        _, c, n = repeats[0]
        child = game.children[c]
        why += (f": the {game.model.subgames[c].name} game's {flat_relational(child):,} states repeat for each "
                f"of the {n:,} (state, act) contexts of {game.name} that invoke it")
    return {FLAT: {"states": states, "budget": budget, "why": why}}


@dataclass(frozen=True)
class Task:
    condition: str
    seed: int


@dataclass
class Outcome:
    """What one training task gives back: its curve, or the error that stopped it."""

    rewards: np.ndarray | None = None
    turns: np.ndarray | None = None
    seconds: float = 0.0
    error: str | None = None  # one line: what went wrong (no paths, so it is the same on every machine)
    traceback: str | None = None  # for errors that are not the game's: where, for a bug report
    usage: dict | None = None  # the run's trace, reduced (train.reduce_trace), for policy_usage.npz
    agents: dict | None = None  # a hierarchy's: per agent, its learned states, turns and dialogues (`agent_facts`)
    agent_usage: dict | None = None  # a hierarchy's: each sub-game's reduced trace, by label

    @property
    def ok(self) -> bool:
        return self.error is None


# Set when a run of this process is interrupted: the learners of this process (threads, or the one
# in-process run) stop at their next dialogue boundary. Worker processes are terminated instead.
STOP = threading.Event()
INTERRUPTED = "interrupted before it finished"


class Interrupted(Exception):
    """Ctrl-C or SIGTERM during `run`: the tasks that finished, as `run` returns them."""

    def __init__(self, raw: dict, failures: list[dict]):
        super().__init__("interrupted")
        self.raw, self.failures = raw, failures


class RunData(tuple):
    """A finished task's (rewards, turns, seconds): a plain 3-tuple to whoever reads it.

    `usage` carries its reduced trace for policy_usage.npz (the last window is only known later),
    and `game` the game its codes index.
    """

    usage: dict | None = None
    game: CompiledGame | None = None
    agents: dict | None = None
    agent_usage: dict | None = None

    @classmethod
    def of(cls, outcome: Outcome, game: CompiledGame) -> RunData:
        d = cls((outcome.rewards, outcome.turns, outcome.seconds))
        d.usage, d.game, d.agents, d.agent_usage = outcome.usage, game, outcome.agents, outcome.agent_usage
        return d


def agent_facts(result) -> dict | None:
    """A hierarchy's run, per agent (by label, in pre-order): the states it gave values, its primitive turns in
    all and its dialogues (a sub-game's: its invocations); the flat agent as one, `flat`. None for a game."""
    if not getattr(result, "mode", ""):
        return None
    if result.flat is not None:
        return {FLAT: {"learned_states": len(result.flat.q), "turns": int(result.turns.sum()),
                       "episodes": len(result.rewards)}}
    agents, episodes, rewards = result.agents or {}, result.episodes or {}, result.agent_rewards or {}
    return {label: {"learned_states": len(agents[label].q) if label in agents else 0, "turns": int(turns.sum()),
                    "episodes": int(episodes.get(label, 0)), "reward": float(rewards.get(label, 0.0))}
            for label, turns in (result.by_agent or {}).items()}


def train_task(game: CompiledGame, settings: Settings, condition: str, seed: int,
               backend: str = "compiled") -> Outcome:
    """The one task function of every runner (local pool, Ray): never raises for a failed run."""
    from rdsl.runtime.evaluate import GameRuntimeError

    try:
        result = train(game, settings, seed=seed, backend=backend, should_stop=STOP.is_set,
                       **train_options(game, condition))
        if not result.complete:
            return Outcome(error=INTERRUPTED)
    except GameRuntimeError as e:
        return Outcome(error=f"the game did something impossible at run time: {e}")
    except Exception as e:  # any other failure of this run: reported with its settings, the others go on
        import traceback

        return Outcome(error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc())
    assert result.trace is not None  # train() and the kernel always hand back the run's trace
    return Outcome(result.rewards, result.turns, result.seconds, usage=reduce_trace(game, result.trace),
                   agents=agent_facts(result), agent_usage=_sub_game_usage(game, result))


def _sub_game_usage(game: CompiledGame, result) -> dict | None:
    """Each sub-game's turns of a hierarchy's run, reduced as the root's are (its sessions as its dialogues)."""
    if not game.children or not getattr(result, "traces", None):
        return None
    from rdsl.compiler.hierarchy import agents

    games = {path: g for path, g in agents(game) if path}
    return {label: reduce_trace(games[label], trace) for label, trace in result.traces.items() if label in games}


# A work item: (settings, condition, seed), or (settings, condition, seed, k) to run on the k-th of several
# games (a sweep's --set variants). Items are run in any order; outcomes are handed back by index.
Item = tuple[Settings, str, int] | tuple[Settings, str, int, int]
_WORKER: dict = {}


def _init_worker(game_dir: str | list[str], backend: str = "compiled", marks: str | None = None) -> None:
    """A pool worker: the game saved in `game_dir`, or each of several games (loaded when first used).
    Each task it starts leaves a file in `marks`, so that the parent knows which tasks a dead worker held."""
    _WORKER["dirs"] = [game_dir] if isinstance(game_dir, str) else list(game_dir)
    _WORKER["games"] = {}
    _WORKER["backend"] = backend
    _WORKER["marks"] = marks


def _worker_game(k: int) -> CompiledGame:
    game = _WORKER["games"].get(k)
    if game is None:
        game = _WORKER["games"][k] = CompiledGame.load(_WORKER["dirs"][k])
    return game


def _unpack(item: Item) -> tuple[int, Settings, str, int]:
    """(game index, settings, condition, seed) of an item."""
    return (item[3] if len(item) > 3 else 0), item[0], item[1], item[2]


def _run_item(indexed: tuple[int, Item]) -> tuple[int, Outcome]:
    i, item = indexed
    if _WORKER.get("marks"):
        (Path(_WORKER["marks"]) / str(i)).write_text(str(os.getpid()))
    k, settings, condition, seed = _unpack(item)
    return i, train_task(_worker_game(k), settings, condition, seed, _WORKER["backend"])


def prepare(game: CompiledGame, backend: str) -> str | None:
    """Before a run's workers start: compile the game's kernel once (each worker then loads it from
    the cache). Returns why the interpreter runs instead, when it does."""
    if backend != "compiled":
        return None
    kernel, why = _kernel_of(game)
    if kernel is not None and not kernel.cached:
        kernel.warm()
    return why


def _kernel_of(game: CompiledGame):
    """(the kernel that trains the game, None) or (None, why the interpreter does): a hierarchy's kernel trains
    its hsmq and fixed conditions (its flat agent runs on the interpreter)."""
    from rdsl.runtime.native import hierarchy_kernel_for, kernel_for

    return hierarchy_kernel_for(game) if game.children else kernel_for(game)


def _preload_plotting() -> None:
    """matplotlib's import (about a second), in a thread while the workers train."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot


def run_local(game: CompiledGame | list[CompiledGame], items: list[Item], jobs: int = 1, workdir: Path | None = None,
              on_outcome: Callable[[int, Outcome], None] | None = None, order: list[int] | None = None,
              backend: str = "compiled") -> list[Outcome]:
    """Run every item in a spawn process pool (or in this process when jobs <= 1); outcomes in item order.

    `game` may be a list of games, each item naming its own by index (its fourth element).
    Workers load the compiled games saved to a temporary folder: no recompilation, no pickled
    objects of ours. A task that raises becomes a failed Outcome. When a worker process dies, the
    finished tasks are kept, those that had not started run in a new pool, and each that had started
    runs again alone: it fails only if its worker dies again.
    """
    import tempfile

    games = [game] if isinstance(game, CompiledGame) else list(game)
    order = list(range(len(items))) if order is None else order
    out: dict[int, Outcome] = {}
    STOP.clear()  # an earlier interrupted run of this process must not stop this one

    def done(i: int, outcome: Outcome) -> None:
        out[i] = outcome
        if on_outcome is not None:
            on_outcome(i, outcome)

    if jobs <= 1:
        for i in order:
            k, settings, condition, seed = _unpack(items[i])
            done(i, train_task(games[k], settings, condition, seed, backend))
        return [out[i] for i in range(len(items))]
    flat = any(games[_unpack(it)[0]].children and it[1] == FLAT for it in items)  # the interpreter's, always
    if backend == "compiled" and not flat and all(kernel_runs(g) for g in games):
        return _run_threads(games, items, jobs, order, done, out)
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        dirs = []
        for k, g in enumerate(games):
            dirs.append(str(Path(tmp) / str(k)) if len(games) > 1 else tmp)
            g.save(dirs[-1])
        marks = Path(tmp) / "started"
        marks.mkdir()
        passes = _Passes(items, (dirs if len(games) > 1 else tmp, backend, str(marks)), marks, done)
        pending = list(order)
        while pending:
            held, unstarted = passes.run(pending, jobs)
            if not held and unstarted == pending:  # workers that die before they start anything
                for i in unstarted:
                    done(i, Outcome(error="the worker processes died before they could start it"))
                break
            for i in held:  # alone, one at a time: a task whose worker dies again is the one that killed it
                again, not_begun = passes.run([i], 1)
                if again:
                    done(i, Outcome(error=WORKER_DIED))
                unstarted += not_begun
            pending = unstarted
    return [out[i] for i in range(len(items))]


WORKER_DIED = "the worker process running it died, and again when it ran alone (killed, or out of memory)"


class _Passes:
    """Pools of spawned workers over a run's items: each pass runs some items in a fresh pool. When a worker
    dies (the OOM killer, a kill -9), the pool is lost: a pass then says which of its items had started
    and not finished, and which had not started, so that only the former are suspects."""

    def __init__(self, items: list[Item], initargs: tuple, marks: Path, done: Callable[[int, Outcome], None]):
        self.items, self.initargs, self.marks, self.done = items, initargs, marks, done

    def run(self, indices: list[int], jobs: int) -> tuple[list[int], list[int]]:
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool

        for i in indices:
            (self.marks / str(i)).unlink(missing_ok=True)
        pool = ProcessPoolExecutor(min(jobs, len(indices)), mp_context=mp.get_context("spawn"),
                                   initializer=_init_worker, initargs=self.initargs)
        finished, broken = set(), False
        try:
            futures = {pool.submit(_run_item, (i, self.items[i])): i for i in indices}
            for f in as_completed(futures):
                try:
                    _, outcome = f.result()
                except BrokenProcessPool:
                    broken = True
                    continue
                except Exception as e:  # an outcome that could not come back
                    outcome = Outcome(error=f"{type(e).__name__}: {e}")
                finished.add(futures[f])
                self.done(futures[f], outcome)
        except BaseException:  # Ctrl-C, SIGTERM: no worker may go on computing for nobody
            for process in list(getattr(pool, "_processes", {}).values()):
                process.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown()
        if not broken:
            return [], []
        rest = [i for i in indices if i not in finished]
        held = [i for i in rest if (self.marks / str(i)).exists()]
        return held, [i for i in rest if i not in held]


def kernel_runs(game: CompiledGame) -> bool:
    return _kernel_of(game)[0] is not None


def _run_threads(games: list[CompiledGame], items: list[Item], jobs: int, order: list[int], done,
                 out: dict) -> list[Outcome]:
    """The compiled backend's learners side by side in threads of this process: the kernel releases
    the GIL, so they use every core without starting a process (and numba) per worker."""
    from concurrent.futures import ThreadPoolExecutor, as_completed

    def task(item: Item) -> Outcome:
        k, settings, condition, seed = _unpack(item)
        return train_task(games[k], settings, condition, seed, "compiled")

    with ThreadPoolExecutor(min(jobs, max(1, len(items)))) as pool:
        futures = {pool.submit(task, items[i]): i for i in order}
        try:
            for f in as_completed(futures):
                done(futures[f], f.result())  # train_task never raises for a failed run
        except BaseException:  # the running learners stop at their next dialogue, the others never start
            STOP.set()
            for f in futures:
                f.cancel()
            raise
    return [out[i] for i in range(len(items))]


def describe(error: str, **settings) -> str:
    """A failed task in one line, with the settings that name it."""
    where = ", ".join(f"{k} {v}" for k, v in settings.items())
    return f"{where}: {error}"


def run(game: CompiledGame, settings: Settings, seeds: list[int], conditions: tuple[str, ...] = CONDITIONS,
        jobs: int = 1, workdir: Path | None = None,
        progress: Callable[[Task], None] | None = None, backend: str = "compiled",
        baseline: str | None = None) -> tuple[dict, list[dict]]:
    """Train every (condition, seed). Returns the finished tasks' (rewards, turns, seconds) in task
    order and the failed ones as {"condition", "seed", "error"}, also in task order. A hierarchy's `fixed`
    runs `baseline` at its root (default: its first)."""
    tasks = [Task(c, s) for c in conditions for s in seeds]
    items: list[Item] = [(settings, task_condition(game, t.condition, baseline), t.seed) for t in tasks]
    # later conditions (single channels) make longer dialogues: start them first to pack the pool
    order = sorted(range(len(tasks)), key=lambda i: -conditions.index(tasks[i].condition))

    prepare(game, backend)
    threading.Thread(target=_preload_plotting, daemon=True).start()
    finished: dict[int, Outcome] = {}

    def arrived(i: int, outcome: Outcome) -> None:
        finished[i] = outcome
        if progress:
            progress(tasks[i])

    STOP.clear()
    try:
        run_local(game, items, jobs, workdir, order=order, on_outcome=arrived, backend=backend)
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM as the command line turns it into one: keep what finished
        STOP.set()
        raw, failures = _gathered(game, tasks, finished)
        raise Interrupted(raw, failures) from None
    finally:
        STOP.clear()
    return _gathered(game, tasks, finished)


def _gathered(game: CompiledGame, tasks: list[Task], finished: dict[int, Outcome]) -> tuple[dict, list[dict]]:
    """The finished tasks' data and the failed ones, in task order; tasks that never ended are in neither."""
    done = [(t, finished[i]) for i, t in enumerate(tasks) if i in finished and finished[i].error != INTERRUPTED]
    raw = {t: RunData.of(o, game) for t, o in done if o.ok}
    failures = [{"condition": t.condition, "seed": t.seed, "error": o.error} for t, o in done if not o.ok]
    return raw, failures


def ci95(values: np.ndarray) -> tuple[float, float, float]:
    """Mean and the 95% confidence interval of the mean (Student's t) over seeds."""
    values = np.asarray(values, dtype=float)
    m = float(values.mean())
    if len(values) < 2:
        return m, m, m
    from scipy.special import stdtrit  # what scipy.stats.t.ppf computes, without importing scipy.stats (1 s)

    half = float(stdtrit(len(values) - 1, 0.975) * values.std(ddof=1) / math.sqrt(len(values)))
    return m, m - half, m + half


def window_means(rewards: np.ndarray, window: int) -> tuple[float, float]:
    """Mean reward of the first and of the last `window` dialogues of one run."""
    w = max(1, min(window, len(rewards)))
    return float(rewards[:w].mean()), float(rewards[-w:].mean())


def learning_speed(rewards: np.ndarray, window: int, moving: int = SPEED_WINDOW, share: float = SPEED_SHARE) -> int:
    """The dialogues (sessions) of one run until its moving mean of `moving` first reaches `share` of the way
    from its first window's mean to its last's (docs/design/hierarchy.md, R8): the first d whose mean of
    dialogues d − moving + 1 … d is at least first + share · (last − first), or at most it when the run ended
    lower than it began. "90% of the final reward" would mean nothing for negative rewards; this does. The
    windows are the experiment's (`window`), the moving mean is cut to the run when it is shorter."""
    rewards = np.asarray(rewards, dtype=float)
    first, last = window_means(rewards, window)
    k = max(1, min(moving, len(rewards)))
    sums = np.cumsum(np.concatenate(([0.0], rewards)))
    means = (sums[k:] - sums[:-k]) / k  # means[i]: dialogues i+1 … i+k
    target = first + share * (last - first)
    # a tolerance of rounding: a run whose moving mean is the target to the last bits has reached it
    slack = 1e-9 * max(1.0, abs(first), abs(last))
    reached = means >= target - slack if last >= first else means <= target + slack
    hits = np.flatnonzero(reached)
    return int(hits[0] + k) if len(hits) else len(rewards)


def window_warning(window: int, dialogues: int) -> str | None:
    """Why the first and the last window cannot show the change learning makes, when they cannot: a window as
    long as the run is cut to it (both windows are then every dialogue: `last − first` is 0 by construction),
    and two windows longer than half the run overlap (their shared dialogues count in both)."""
    fits = max(1, dialogues // 2)
    if window >= dialogues:
        return (f"the window of {window:,} dialogues is cut to the {dialogues:,} trained: the first and the last "
                f"window are then the same dialogues, and 'last − first' is 0 by construction; give --window "
                f"{fits:,} or less")
    if 2 * window > dialogues:
        return (f"the first and the last window of {window:,} dialogues overlap in the {dialogues:,} trained "
                f"(they share {2 * window - dialogues:,}), so 'last − first' understates the change; give "
                f"--window {fits:,} or less")
    return None


def references_for(game: CompiledGame, conditions: tuple[str, ...]) -> list[dict]:
    """The game's `reference` declarations as `analyse` takes them: each with its name, its source and
    the figures whose two conditions are among these (named as the experiment names them; a figure
    of a condition that is not run is left out)."""
    from rdsl.runtime.env import parse_channels
    from rdsl.semantics.references import condition_name

    # a hierarchy's root: its sub-games are sources after its channels, as parse_channels numbers them
    channels = (*(c.name for c in game.model.channels), *(g.name for g in game.model.subgames))
    named: dict[str, str] = {}  # canonical name -> the first condition of the run that is it
    for c in conditions:
        if game.children and c in (FLAT, FIXED):  # not channel sets
            named.setdefault(c, c)
            continue
        try:
            named.setdefault(condition_name({channels[i] for i in parse_channels(game, c)}, channels), c)
        except ValueError:  # not a condition of this game: nothing to compare it with
            continue
    out = []
    for ref in game.references:
        figures = [{"conditions": [named[f.minuend], named[f.subtrahend]], "windows": list(f.windows),
                    "figure": f.figure, "note": f.note}
                   for f in ref.figures if f.minuend in named and f.subtrahend in named]
        out.append({"name": ref.name, "source": ref.source, "figures": figures})
    return out


def difference_key(a: str, b: str, windows) -> str:
    """`joint_minus_speech` (last windows), `joint_last_minus_first`."""
    return f"{a}_last_minus_first" if tuple(windows) == WITHIN else f"{a}_minus_{b}"


def analyse(raw: dict, window: int, dialogues: int, seeds: list[int], conditions: tuple[str, ...],
            failures: list[dict] | None = None, references: list[dict] | None = None,
            states: dict[str, dict[str, int]] | None = None, skipped: dict[str, dict] | None = None) -> dict:
    """Means and CIs over the seeds that finished. A condition with no finished seed is left out
    of `conditions`; `complete` is False whenever a task failed, and `failures` lists them. Each condition
    has its learning speed (`learning_speed`, per seed and its mean and CI) and, given `states` (per condition,
    each learning agent's relational states: `agent_states`), their sum and each agent's. `skipped` are the
    conditions that were not run (`not_run`), kept under `not_run` with why.

    The differences are joint less each other condition and joint's last window less its first, and
    any other pair a reference (`references_for`) gives a figure for; each carries the figures of the
    references that give one (`references`: name, source, figure, note), none when none does."""
    w = max(1, min(window, dialogues))
    failures = list(failures or [])
    per: dict[str, dict] = {}
    for c in conditions:
        done = [s for s in seeds if Task(c, s) in raw]
        if not done:
            continue
        firsts = np.array([raw[Task(c, s)][0][:w].mean() for s in done])
        lasts = np.array([raw[Task(c, s)][0][-w:].mean() for s in done])
        turns = np.array([raw[Task(c, s)][1].mean() for s in done])
        speeds = [learning_speed(raw[Task(c, s)][0], w) for s in done]
        fm, flo, fhi = ci95(firsts)
        lm, llo, lhi = ci95(lasts)
        sm, slo, shi = ci95(np.array(speeds, dtype=float))
        slo, shi = max(slo, 1.0), min(shi, float(dialogues))  # a speed is a count of the run's dialogues
        per[c] = {
            "first_mean": fm, "first_ci95": [flo, fhi], "last_mean": lm, "last_ci95": [llo, lhi],
            "mean_turns": float(turns.mean()), "learning_speed": {"mean": sm, "ci95": [slo, shi]},
            "seeds": [{"seed": s, "first_mean": float(first), "last_mean": float(last), "learning_speed": speed}
                      for s, first, last, speed in zip(done, firsts, lasts, speeds)],
        }
        if states is not None and c in states:
            per[c]["states"] = sum(states[c].values())
            per[c]["agent_states"] = dict(states[c])
        facts = [f for f in (getattr(raw[Task(c, s)], "agents", None) for s in done) if f is not None]
        if facts and len(facts) == len(done):
            per[c]["agents"] = _agents_mean(facts, dialogues)
    diffs: dict[str, dict] = {}

    def paired(a: str, b: str, windows=BETWEEN) -> str | None:
        name = difference_key(a, b, windows)
        if name in diffs or a not in per or b not in per:
            return name if name in diffs else None
        xa = {x["seed"]: x[f"{windows[0]}_mean"] for x in per[a]["seeds"]}
        xb = {x["seed"]: x[f"{windows[1]}_mean"] for x in per[b]["seeds"]}
        common = [s for s in seeds if s in xa and s in xb]  # paired by seed: only seeds both finished
        if not common:
            return None
        m, lo, hi = ci95(np.array([xa[s] for s in common]) - np.array([xb[s] for s in common]))
        diffs[name] = {"mean": m, "ci95": [lo, hi], "conditions": [a, b], "windows": list(windows), "references": []}
        return name

    if "joint" in conditions:
        for c in conditions:
            if c != "joint":
                paired("joint", c)
        paired("joint", "joint", WITHIN)
    for ref in references or ():
        for f in ref["figures"]:
            a, b = f["conditions"]
            name = paired(a, b, tuple(f["windows"]))
            if name is not None:
                diffs[name]["references"].append({"name": ref["name"], "source": ref["source"],
                                                  "figure": f["figure"], "note": f["note"]})
    warning = window_warning(window, dialogues)
    return {"dialogues": dialogues, "seeds": len(seeds), "seed_list": seeds, "window": w,
            "warnings": [warning] if warning else [], "conditions": per, "condition_list": list(conditions),
            "differences": diffs,
            "references": [{"name": r["name"], "source": r["source"]} for r in references or ()],
            "not_run": dict(skipped or {}), "complete": not failures, "failures": failures}


def _agents_mean(facts: list[dict], dialogues: int) -> dict:
    """Per agent, the means over seeds of its learned states, and of its turns and dialogues per session."""
    out = {}
    for label in facts[0]:
        rows = [f[label] for f in facts]
        out[label] = {"learned_states": float(np.mean([r["learned_states"] for r in rows])),
                      "turns_per_session": float(np.mean([r["turns"] for r in rows])) / max(1, dialogues),
                      "dialogues_per_session": float(np.mean([r["episodes"] for r in rows])) / max(1, dialogues)}
        if all("reward" in r for r in rows):  # the mean reward of one of its dialogues over the whole run
            out[label]["reward_per_dialogue"] = float(np.mean([r["reward"] / max(1, r["episodes"]) for r in rows]))
    return out


def results_csv(results: dict) -> bytes:
    """One row per (condition, seed) in task order; a failed task's row has empty means."""
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(["condition", "seed", "first_mean", "last_mean", "learning_speed"])
    failed = {(f["condition"], f["seed"]) for f in results.get("failures", ())}
    conditions = (results.get("condition_list")
                  or [*results["conditions"], *(f["condition"] for f in results.get("failures", ()))])
    for c in dict.fromkeys(conditions):
        info = {s["seed"]: s for s in results["conditions"].get(c, {}).get("seeds", ())}
        for seed in results["seed_list"]:
            if seed in info:
                wr.writerow([c, seed, repr(info[seed]["first_mean"]), repr(info[seed]["last_mean"]),
                             info[seed].get("learning_speed", "")])
            elif (c, seed) in failed:
                wr.writerow([c, seed, "", "", ""])
    return buf.getvalue().encode()


def plot_curves(raw: dict, results: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = results["window"]
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for c in results["conditions"]:
        curves = np.array([raw[Task(c, s["seed"])][0] for s in results["conditions"][c]["seeds"]])
        n = curves.shape[1] // w
        if n == 0:
            continue
        windows = curves[:, : n * w].reshape(len(curves), n, w).mean(axis=2)
        x = (np.arange(n) + 1) * w
        stats = [ci95(windows[:, i]) for i in range(n)]
        mean = np.array([s[0] for s in stats])
        ax.plot(x, mean, marker="o", ms=3, label=c)
        ax.fill_between(x, [s[1] for s in stats], [s[2] for s in stats], alpha=0.2)
    ax.set_xlabel("training sessions" if results.get("hierarchy") else "training dialogues")
    ax.set_ylabel(f"average reward (window of {w})")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # an interrupted run may have no curve yet
        ax.legend(title="condition" if results.get("hierarchy") else "beliefs from")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    _atomic_write(path, buf.getvalue())


def usage_file(raw: dict, results: dict) -> bytes | None:
    """policy_usage.npz for every finished (condition, seed), in task order; None when the runs carry no usage."""
    tasks = [Task(c, s["seed"]) for c, info in results["conditions"].items() for s in info["seeds"]]
    data = [raw[t] for t in tasks]
    if not data or any(getattr(d, "usage", None) is None or getattr(d, "game", None) is None for d in data):
        return None
    game = data[0].game
    records = [reduced_record(game, d.usage, results["dialogues"], results["window"]) for d in data]
    runs = [{"condition": t.condition, "seed": t.seed, "channels": t.condition} for t in tasks]
    return usage_npz(game, records, runs, results["window"], results["dialogues"])


def agent_usage_files(raw: dict, results: dict) -> dict[str, bytes]:
    """A hierarchy's `policy_usage.<agent>.npz` for each sub-game: its acts per form over the last window of
    sessions and its visits, for every finished (condition, seed) in task order, as policy_usage.npz is the root's."""
    from rdsl.compiler.hierarchy import agents

    tasks = [Task(c, s["seed"]) for c, info in results["conditions"].items() for s in info["seeds"]]
    data = [raw[t] for t in tasks]
    if not data or any(getattr(d, "agent_usage", None) is None for d in data) or data[0].game is None:
        return {}
    games = {path: g for path, g in agents(data[0].game) if path}
    runs = [{"condition": t.condition, "seed": t.seed, "channels": t.condition} for t in tasks]
    out = {}
    for label, g in games.items():
        records = [reduced_record(g, d.agent_usage[label], results["dialogues"], results["window"]) for d in data]
        out[label] = usage_npz(g, records, runs, results["window"], results["dialogues"])
    return out


def write_outputs(out: Path, raw: dict, results: dict, title: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "results.json", out / "results.csv", out / "learning_curves.png"]
    _atomic_write(paths[1], results_csv(results))
    plot_curves(raw, results, paths[2], title)
    usage = usage_file(raw, results)
    if usage is not None:
        paths.append(out / USAGE_FILE)
        _atomic_write(paths[-1], usage)
    for label, data in agent_usage_files(raw, results).items():
        paths.append(out / USAGE_FILE.replace(".npz", f".{label}.npz"))
        _atomic_write(paths[-1], data)
    # results.json last, with the hashes of the others: a reader tells this run's set from a half-written one
    results["files"] = file_hashes(out, [p.name for p in paths[1:]])  # in the caller's results too: --json prints them
    _atomic_write(paths[0], (json.dumps(results, indent=2, sort_keys=True, allow_nan=False) + "\n").encode())
    return paths


def speed_text(speed: dict) -> str:
    """A learning speed as the table prints it: `1,234 [1,100, 1,368]`."""
    return f"{speed['mean']:,.0f} [{speed['ci95'][0]:,.0f}, {speed['ci95'][1]:,.0f}]"


def table_text(results: dict) -> str:
    unit = "sessions" if results.get("hierarchy") else "dialogues"
    speed = f"{unit} to 90%"
    lines = [
        f"{results['dialogues']:,} training {unit}, {results['seeds']} seeds, window {results['window']:,}; "
        "mean [95% CI] over seeds",
        f"{'beliefs':10} {'first window':>24} {'last window':>24} {'turns':>7} {speed:>24} {'states':>13}",
    ]
    for c, r in results["conditions"].items():
        first = f"{r['first_mean']:7.2f} [{r['first_ci95'][0]:6.2f}, {r['first_ci95'][1]:6.2f}]"
        last = f"{r['last_mean']:7.2f} [{r['last_ci95'][0]:6.2f}, {r['last_ci95'][1]:6.2f}]"
        states = f"{r['states']:,}" if "states" in r else ""
        lines.append(f"{c:10} {first:>24} {last:>24} {r['mean_turns']:7.1f} {speed_text(r['learning_speed']):>24} "
                     f"{states:>13}".rstrip())
    for c, why in results.get("not_run", {}).items():
        lines.append(f"{c:10} not run: {why['why']}; --max-states {why['states']:,} would run it")
    agents = [(c, label, a) for c, r in results["conditions"].items() for label, a in (r.get("agents") or {}).items()]
    if agents:
        lines += ["", f"{'agents':10} {'agent':12} {'learned states':>15} {'turns a session':>16} "
                      f"{'dialogues a session':>20} {'reward a dialogue':>18}"]
        lines += [f"{c:10} {label:12} {a['learned_states']:15,.1f} {a['turns_per_session']:16.2f} "
                  f"{a['dialogues_per_session']:20.2f} "
                  + (f"{a['reward_per_dialogue']:18.2f}" if "reward_per_dialogue" in a else "")
                  for c, label, a in agents]
    if not results.get("complete", True):
        failed = results["failures"]
        lines.append(f"INCOMPLETE: {len(failed)} run{'s' if len(failed) != 1 else ''} failed "
                     f"({', '.join(sorted({f['condition'] for f in failed}))}); "
                     "the means are over the seeds that finished")
    if results["differences"]:
        lines += ["", *difference_lines(results)]
    return "\n".join(lines)


def difference_label(key: str, d: dict) -> str:
    """`joint − speech (last)`, `joint: last − first`."""
    if "conditions" not in d:
        return key
    a, b = d["conditions"]
    return f"{a}: last − first" if tuple(d["windows"]) == WITHIN else f"{a} − {b} (last)"


def figure_text(x: float) -> str:
    """A published figure as it is given: +10, +9.4, -1.25."""
    return f"{x:+g}"


def difference_lines(results: dict) -> list[str]:
    """The differences, a column per reference that gives a figure for one of them, and each such
    reference's source beneath."""
    diffs = results["differences"]
    given = {r["name"] for d in diffs.values() for r in d.get("references", ())}
    columns = [r for r in results.get("references", ()) if r["name"] in given]
    labels = {k: difference_label(k, d) for k, d in diffs.items()}
    width = max([28] + [len(x) for x in labels.values()])
    widths = [max(7, len(r["name"])) for r in columns]
    lines = [f"{'difference':{width}} {'ours':>24}" + "".join(f" {r['name']:>{n}}" for r, n in zip(columns, widths))]
    for k, d in diffs.items():
        ours = f"{d['mean']:+7.2f} [{d['ci95'][0]:+6.2f}, {d['ci95'][1]:+6.2f}]"
        figures = {r["name"]: figure_text(r["figure"]) for r in d.get("references", ())}
        cells = "".join(f" {figures.get(r['name'], ''):>{n}}" for r, n in zip(columns, widths))
        lines.append(f"{labels[k]:{width}} {ours:>24}{cells}".rstrip())
    lines += [f"{r['name']}: {r['source']}" for r in columns]
    return lines
