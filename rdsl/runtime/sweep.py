"""`rdsl sweep`: every combination of learning settings × game numbers × condition × seed, on a process
pool or on Ray.

Each task is one training run, seeded by its own seed, with the game's learning settings and the
combination's values put over them. A `--set NAME=V1,V2,…` names a number of the game
(rdsl.compiler.parameters: a channel's error or confidence, the user's coherence or choose
weights, a constant); each combination of --set values is its own game, compiled once
(compile_with), and on the compiled backend its own kernel. The local runner is the process pool
of `rdsl experiment` (rdsl.runtime.experiment.run_local, which hands each task its variant); the
Ray runner runs the same task function (experiment.train_task) as Ray tasks. Outcomes are
gathered by task index, so the results depend neither on the runner, nor on the backend, nor on
the number of jobs.

Files in --out: runs.jsonl grows by one line per finished or failed task as it arrives;
results.json and results.csv are written at the end (results.json says whether the sweep is
complete and lists the failed tasks), and, when the conditions include joint and a single channel
and the grid has an axis, heatmap_joint_minus_C.png for each other condition C. Any results.json,
results.csv or heatmap left by an earlier run is removed first, so a sweep that dies half-way
leaves no file that passes for complete.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rdsl.compiler.game import CompiledGame, _atomic_write
from rdsl.errors import RdslUserError
from rdsl.runtime.agent import Settings
from rdsl.runtime.env import check_max_turns
from rdsl.runtime.experiment import (
    INTERRUPTED,
    Item,
    Outcome,
    ci95,
    describe,
    prepare,
    run_local,
    train_task,
    window_means,
)

EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2
# version 2: --set grids (the document's "sets" and "parameters", each row's and failure's "set") and the
# paired differences; version 1 is read as a sweep without --set
FORMAT, VERSION = "rdsl-sweep", 2
VERSIONS = (1, 2)
SETTINGS = tuple(f.name for f in dataclasses.fields(Settings))
INTEGER_SETTINGS = frozenset({"dialogues", "max_turns"})
HEATMAP = "heatmap_joint_minus_{}.png"


class SweepError(RdslUserError):
    """A sweep that cannot start; `code` is the exit status."""

    def __init__(self, message: str, code: int = EXIT_USAGE):
        super().__init__(message)
        self.code = code


# ------------------------------------------------------------------ the grid
def parse_grid(specs: list[str]) -> dict[str, list]:
    """{setting: values} from --grid NAME=V1,V2,… (repeatable), in the order given."""
    grid: dict[str, list] = {}
    for spec in specs:
        name, sep, values = spec.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or not name or not values.strip():
            raise SweepError(f"--grid {spec}: expected NAME=V1,V2,… (e.g. alpha=0.05,0.1,0.2)")
        if name not in SETTINGS:
            also = " (a number of the game, such as channel.speech.error, goes in --set)" if "." in name else ""
            raise SweepError(f"--grid {spec}: {name!r} is not a learning setting{also}; the settings are: "
                             + ", ".join(SETTINGS))
        if name in grid:
            raise SweepError(f"--grid {spec}: {name} is already in the grid; give all its values in one --grid")
        kind = int if name in INTEGER_SETTINGS else float
        parsed = []
        for text in values.split(","):
            try:
                v = kind(text.strip())
            except ValueError:
                what = "an integer" if kind is int else "a number"
                raise SweepError(f"--grid {spec}: {text.strip()!r} is not {what}") from None
            if kind is float and not np.isfinite(v):
                raise SweepError(f"--grid {spec}: {text.strip()!r} is not a finite number")
            if name in INTEGER_SETTINGS and v < 1:
                raise SweepError(f"--grid {spec}: {name} must be at least 1")
            if kind is float and not 0.0 <= v <= 1.0:  # rates, discounts and decays, as in the learning block
                raise SweepError(f"--grid {spec}: {name} must lie in [0, 1], not {text.strip()}")
            if v in parsed:
                raise SweepError(f"--grid {spec}: the value {text.strip()} is given twice")
            parsed.append(v)
        grid[name] = parsed
    return grid


def parse_sets(specs: list[str], params) -> tuple[dict[str, list[str]], dict[str, dict]]:
    """{parameter: value texts} from --set NAME=V1,V2,… (repeatable), in the order given, and what each
    parameter is; `params` are the game's (rdsl.compiler.parameters.parameters). A constant's bare name
    is its full name, const.NAME. Each value is checked for its kind here; whether it makes a right game
    (an error rate in [0, 1], …) only compiling the variant can say."""
    from rdsl.compiler.parameters import ParameterError, find, parse_value, split_values

    sets: dict[str, list[str]] = {}
    info: dict[str, dict] = {}
    for spec in specs:
        name, sep, values = spec.partition("=")
        name = name.strip()
        if not sep or not name or not values.strip():
            raise SweepError(f"--set {spec}: expected NAME=V1,V2,… (e.g. channel.speech.error=0.1,0.2)")
        try:
            p = find(params, name)
        except ParameterError as e:
            also = "; a learning setting goes in --grid" if name.replace("-", "_") in SETTINGS else ""
            raise SweepError(f"--set {spec}: {e}{also}") from None
        if not p.literal:
            raise SweepError(f"--set {spec}: {p.name} is written as an expression ({p.text}) at "
                             f"{p.span.file}:{p.span.line}:{p.span.column}: "
                             "only a number written as a number can be set")
        if p.name in sets:
            raise SweepError(f"--set {spec}: {p.name} is already in the grid; give all its values in one --set")
        texts, seen = [], []
        for text in split_values(values):
            if not text:
                raise SweepError(f"--set {spec}: an empty value")
            try:
                value = parse_value(p.kind, text)
            except ValueError as e:
                raise SweepError(f"--set {spec}: {e}") from None
            if value in seen:
                raise SweepError(f"--set {spec}: the value {text} is given twice")
            seen.append(value)
            texts.append(text)
        sets[p.name] = texts
        info[p.name] = {"kind": p.kind, "what": p.what, "declared": p.text}
    return sets, info


def combinations(grid: dict[str, list]) -> list[dict]:
    """Every combination of the grid's values, the last setting varying fastest; one empty
    combination (the game's own settings) for an empty grid."""
    names = list(grid)
    return [dict(zip(names, values)) for values in itertools.product(*(grid[n] for n in names))]


@dataclasses.dataclass(frozen=True)
class SweepTask:
    group: int  # the cell's index: its combination of settings and of --set values
    combination: tuple  # ((setting, value), …) in grid order
    condition: str
    seed: int
    variant: int = 0  # the index of its game: its combination of --set values
    values: tuple = ()  # ((parameter, value text), …) in --set order

    def where(self) -> dict:
        return {**dict(self.combination), **dict(self.values), "condition": self.condition, "seed": self.seed}


def make_tasks(combos: list[dict], conditions: tuple[str, ...], seeds: list[int],
               variants: list[dict] | None = None) -> list[SweepTask]:
    """Settings × --set values × condition × seed, the later varying faster; cell g is
    (settings combination g // len(variants), variant g % len(variants))."""
    variants = variants or [{}]
    return [SweepTask(g * len(variants) + v, tuple(combo.items()), c, s, v, tuple(values.items()))
            for g, combo in enumerate(combos) for v, values in enumerate(variants) for c in conditions for s in seeds]


def compile_variants(path: str, sets: dict[str, list[str]], options: dict, base: CompiledGame) -> list[CompiledGame]:
    """One compiled game per combination of --set values (the base game when there is no --set).
    A combination that makes the game wrong is a SweepError (a usage error) after its diagnostics."""
    from rdsl.compiler.compile import compile_with
    from rdsl.compiler.parameters import ParameterError
    from rdsl.diagnostics import RdslError, render

    games = []
    for values in combinations(sets):
        if not values:
            return [base]
        given = " ".join(f"--set {k}={v}" for k, v in values.items())
        try:
            games.append(compile_with(path, list(values.items()), **options)[0])
        except ParameterError as e:
            raise SweepError(f"{given}: {e}") from None
        except RdslError as e:
            for d in e.diagnostics:
                print(render(d, getattr(e, "sources", None)), file=sys.stderr)
            raise SweepError(f"{given}: with these values the game has errors (above)") from None
    return games


def prepare_all(games: list[CompiledGame], backend: str, jobs: int, say: Callable[[str], None] | None = None) -> None:
    """Before the runs: each variant's kernel compiled once (a process each, `jobs` at a time, when several
    are not in the cache yet: numba compiles on one core), then loaded here from the cache."""
    if backend != "compiled":
        return
    from rdsl.runtime.native import kernel_for

    cold = [g for g in games if (k := kernel_for(g)[0]) is not None and not k.cached]
    if say is not None and cold:
        say(f"compiling {len(cold)} variant{'s' if len(cold) != 1 else ''} of {games[0].name} for the compiled "
            "backend (once each: the kernels are cached)")
    if len(cold) > 1 and jobs > 1:
        import multiprocessing as mp
        import tempfile
        from concurrent.futures import ProcessPoolExecutor

        with tempfile.TemporaryDirectory() as tmp:
            dirs = []
            for i, g in enumerate(cold):
                dirs.append(str(Path(tmp) / str(i)))
                g.save(dirs[-1])
            pool = ProcessPoolExecutor(min(jobs, len(cold)), mp_context=mp.get_context("spawn"))
            try:
                list(pool.map(_warm_saved, dirs))
            except Exception:  # a worker that could not: its kernel is compiled here instead, below
                pass
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown()
    for g in games:
        prepare(g, backend)


def _warm_saved(folder: str) -> None:
    prepare(CompiledGame.load(folder), "compiled")


# ------------------------------------------------------------------ Ray
_RAY_GAMES: dict[str, CompiledGame] = {}


def _ray_train(files: dict, settings: Settings, condition: str, seed: int, backend: str = "compiled") -> Outcome:
    """The Ray task: the compiled game comes as its saved files (cached per worker process)."""
    import tempfile

    game = _RAY_GAMES.get(files["source_hash"])
    if game is None:
        with tempfile.TemporaryDirectory() as d:
            for name in ("game.json", "game.npz"):
                (Path(d) / name).write_bytes(files[name])
            game = _RAY_GAMES[files["source_hash"]] = CompiledGame.load(d)
    return train_task(game, settings, condition, seed, backend)


def _import_ray():
    try:
        import ray
    except ImportError:
        raise SweepError("--runner ray needs Ray, which is not installed here: pip install 'rdsl[ray]'",
                         EXIT_ERROR) from None
    return ray


def run_ray(game: CompiledGame | list[CompiledGame], items: list, address: str | None, jobs: int | None,
            on_outcome: Callable[[int, Outcome], None], backend: str = "compiled") -> list[Outcome]:
    """Every item as a Ray task on the cluster at `address`, or on a local Ray started (and stopped) here.
    `game` may be a list of games, each item naming its own by index (its fourth element)."""
    import logging
    import tempfile

    games = [game] if isinstance(game, CompiledGame) else list(game)
    ray = _import_ray()
    started = not ray.is_initialized()
    if started:
        try:
            if address:
                ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
            else:
                ray.init(num_cpus=jobs or os.cpu_count() or 1, include_dashboard=False,
                         logging_level=logging.WARNING, log_to_driver=False)
        except Exception as e:
            where = f"connect to the Ray cluster at {address}" if address else "start a local Ray"
            raise SweepError(f"cannot {where}: {type(e).__name__}: {e}", EXIT_ERROR) from None
    out: dict[int, Outcome] = {}
    try:
        refs = []
        for g in games:  # each variant travels once, as its saved files
            with tempfile.TemporaryDirectory() as tmp:
                g.save(tmp)
                files: dict[str, bytes | str] = {n: (Path(tmp) / n).read_bytes() for n in ("game.json", "game.npz")}
            files["source_hash"] = g.source_hash
            refs.append(ray.put(files))
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_train)
        pending = {remote.remote(refs[item[3] if len(item) > 3 else 0], *item[:3], backend): i
                   for i, item in enumerate(items)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for r in ready:
                i = pending.pop(r)
                try:
                    outcome = ray.get(r)
                except Exception as e:  # the task or its worker died outside train_task
                    first = str(e).strip().splitlines()[0] if str(e).strip() else ""
                    outcome = Outcome(error=f"the Ray task failed: {type(e).__name__}: {first}")
                out[i] = outcome
                on_outcome(i, outcome)
    finally:
        if started:
            ray.shutdown()
    return [out[i] for i in range(len(items))]


# ------------------------------------------------------------------ results
def task_line(index: int, task: SweepTask, outcome: Outcome, window: int) -> dict:
    line = {"task": index, "combination": dict(task.combination), "set": dict(task.values),
            "condition": task.condition, "seed": task.seed, "ok": outcome.ok}
    if outcome.ok:
        rewards, turns = _curves(outcome)
        first, last = window_means(rewards, window)
        line.update(first_mean=first, last_mean=last, mean_turns=float(np.mean(turns)),
                    seconds=round(outcome.seconds, 3))
    else:
        line["error"] = outcome.error
        if outcome.traceback:
            line["traceback"] = outcome.traceback
    return line


def _curves(outcome: Outcome) -> tuple[np.ndarray, np.ndarray]:
    """The rewards and turns of a finished task (an outcome that is ok has both)."""
    assert outcome.rewards is not None and outcome.turns is not None, outcome.error
    return outcome.rewards, outcome.turns


def analyse(tasks: list[SweepTask], outcomes: dict[int, Outcome], combos: list[dict], conditions: tuple[str, ...],
            seeds: list[int], window: int, dialogues: dict[int, int],
            variants: list[dict] | None = None) -> tuple[list[dict], list[dict]]:
    """Per cell (settings combination × --set values) × condition, in grid order: means and CIs over the
    finished seeds; and the failures."""
    variants = variants or [{}]
    by_group: dict[tuple[int, str], list[tuple[SweepTask, Outcome]]] = {}
    failures: list[dict] = []
    failed: dict[tuple[int, str], int] = {}
    for i, t in enumerate(tasks):
        o = outcomes.get(i)
        if o is None:
            continue
        if o.ok:
            by_group.setdefault((t.group, t.condition), []).append((t, o))
        else:
            failures.append({"combination": dict(t.combination), "set": dict(t.values), "condition": t.condition,
                             "seed": t.seed, "error": o.error})
            failed[(t.group, t.condition)] = failed.get((t.group, t.condition), 0) + 1
    rows = []
    for g, (combo, values) in enumerate(itertools.product(combos, variants)):
        w = max(1, min(window, dialogues[g]))
        for c in conditions:
            done = by_group.get((g, c), [])
            row: dict[str, Any] = {"combination": dict(combo), "set": dict(values), "condition": c,
                                   "seeds_done": len(done), "seeds_failed": failed.get((g, c), 0), "window": w}
            if done:
                curves_of = [_curves(o) for _, o in done]
                firsts = np.array([r[:w].mean() for r, _ in curves_of])
                lasts = np.array([r[-w:].mean() for r, _ in curves_of])
                fm, flo, fhi = ci95(firsts)
                lm, llo, lhi = ci95(lasts)
                n = dialogues[g] // w
                curves = np.array([r[: n * w].reshape(n, w).mean(axis=1) for r, _ in curves_of])
                row.update(first_mean=fm, first_ci95=[flo, fhi], last_mean=lm, last_ci95=[llo, lhi],
                           mean_turns=float(np.mean([turns.mean() for _, turns in curves_of])),
                           seeds=[{"seed": t.seed, "first_mean": float(first), "last_mean": float(last)}
                                  for (t, _), first, last in zip(done, firsts, lasts)],
                           curve=[float(x) for x in curves.mean(axis=0)])
            else:
                row.update(first_mean=None, first_ci95=None, last_mean=None, last_ci95=None, mean_turns=None,
                           seeds=[], curve=[])
            rows.append(row)
    # stable: ties in grid order
    ranked = sorted((r for r in rows if r["last_mean"] is not None), key=lambda r: -r["last_mean"])
    for k, r in enumerate(ranked, 1):
        r["rank"] = k
    for r in rows:
        r.setdefault("rank", None)
    return rows, failures


def cell_key(row: dict) -> tuple:
    """A row's cell: its settings and --set values, as a hashable key."""
    return tuple(row.get("combination", {}).items()) + tuple(row.get("set", {}).items())


def differences(rows: list[dict], conditions: list[str]) -> list[dict]:
    """Per cell, joint minus each other condition: the paired difference of the last-window means over the
    seeds both finished, its 95% CI, and whether the CI excludes zero (from two seeds on). Empty when the
    conditions do not include joint and another."""
    if "joint" not in conditions:
        return []
    others = [c for c in conditions if c != "joint"]
    by_cell: dict[tuple, dict[str, dict]] = {}
    for r in rows:
        by_cell.setdefault(cell_key(r), {})[r["condition"]] = r
    out = []
    for cell in by_cell.values():
        joint = cell.get("joint")
        for c in others:
            row: dict[str, Any] = {
                "combination": dict(joint["combination"]) if joint else {}, "set": dict((joint or {}).get("set", {})),
                "versus": c, "name": f"joint_minus_{c}", "mean": None, "ci95": None, "seeds": 0,
                "excludes_zero": False}
            other = cell.get(c)
            if joint is not None and other is not None:
                a = {x["seed"]: x["last_mean"] for x in joint["seeds"]}
                b = {x["seed"]: x["last_mean"] for x in other["seeds"]}
                common = [s for s in a if s in b]  # paired by seed: only seeds both finished
                if common:
                    m, lo, hi = ci95(np.array([a[s] for s in common]) - np.array([b[s] for s in common]))
                    row.update(mean=m, ci95=[lo, hi], seeds=len(common),
                               excludes_zero=len(common) >= 2 and (lo > 0 or hi < 0))
            out.append(row)
    return out


def axis_names(doc: dict) -> list[str]:
    """Every axis of the grid, learning settings first, then --set values, in the order given (results.json
    keeps it in "axes": its objects' keys are sorted)."""
    values = {**doc.get("grid", {}), **(doc.get("sets") or {})}
    names = doc.get("axes") or list(values)
    return [n for n in names if n in values]


def axes(doc: dict) -> list[tuple[str, list]]:
    """The grid's axes that vary (more than one value), in axis_names order, with their values."""
    values = {**doc.get("grid", {}), **(doc.get("sets") or {})}
    return [(n, list(values[n])) for n in axis_names(doc) if len(values[n]) > 1]


def shown(value) -> str:
    """A setting's or --set value as a table shows it."""
    return f"{value:g}" if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)


def cell_value(row: dict, name: str):
    """A row's (or a difference's, or a failure's) value on one axis: a setting, or a --set value."""
    return row["combination"][name] if name in row.get("combination", {}) else row.get("set", {}).get(name)


def results_csv(doc: dict) -> bytes:
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    names = [n for n in axis_names(doc) if n in doc["grid"]]
    sets = [n for n in axis_names(doc) if n not in doc["grid"]]
    wr.writerow(["rank", *names, *sets, "condition", "seeds_done", "seeds_failed", "first_mean", "first_low",
                 "first_high", "last_mean", "last_low", "last_high", "mean_turns"])

    def num(x):
        return "" if x is None else repr(x)

    for r in doc["results"]:
        first, last = r["first_ci95"] or [None, None], r["last_ci95"] or [None, None]
        wr.writerow([num(r["rank"]), *(num(r["combination"][n]) for n in names), *(r["set"][n] for n in sets),
                     r["condition"], r["seeds_done"], r["seeds_failed"], num(r["first_mean"]), num(first[0]),
                     num(first[1]), num(r["last_mean"]), num(last[0]), num(last[1]), num(r["mean_turns"])])
    return buf.getvalue().encode()


def table_text(doc: dict) -> str:
    names = axis_names(doc)
    rows = sorted(doc["results"], key=lambda r: (r["rank"] is None, r["rank"] or 0))
    header = ["#", *names, "beliefs", "seeds", "first window", "last window", "turns"]

    def ci(m, c):
        return "failed" if m is None else f"{m:7.2f} [{c[0]:6.2f}, {c[1]:6.2f}]"

    body = []
    for r in rows:
        seeds = f"{r['seeds_done']}" + (f" ({r['seeds_failed']} failed)" if r["seeds_failed"] else "")
        body.append([str(r["rank"] or "-"), *(shown(cell_value(r, n)) for n in names), r["condition"], seeds,
                     ci(r["first_mean"], r["first_ci95"]), ci(r["last_mean"], r["last_ci95"]),
                     "" if r["mean_turns"] is None else f"{r['mean_turns']:.1f}"])
    widths = [max(len(x) for x in col) for col in zip(header, *body)]
    left = {1 + len(names)}  # the condition column

    def fmt(cells):
        return "  ".join(c.ljust(w) if i in left else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    dialogues = f"{doc['dialogues']:,}" if doc["dialogues"] is not None else "the grid's"
    lines = [f"{dialogues} training dialogues, {doc['seeds']} seeds, window {doc['window']:,}; "
             "mean [95% CI] over seeds, best last window first",
             fmt(header), *map(fmt, body)]
    if not doc["complete"]:
        lines.append(f"INCOMPLETE: {doc['finished']} of {doc['tasks']} tasks finished, {len(doc['failures'])} failed")
    return "\n".join(lines)


# ------------------------------------------------------------------ heatmaps
MAX_PANELS = 16


def heatmap_grid(doc: dict, value: Callable[[tuple], tuple | None]):
    """A heatmap's layout over the grid's varying axes (at least one): (row axis, column axis, panels), each
    panel (title, matrix of value(cell) for the cell's values on the axes); the axes after the first two make
    one panel per combination of their values. None when that would be more than MAX_PANELS panels."""
    ax = axes(doc)
    rows_ax = ax[0]
    cols_ax = ax[1] if len(ax) > 1 else ("", [None])
    rest = ax[2:]
    panels = list(itertools.product(*(v for _, v in rest)))
    if len(panels) > MAX_PANELS:
        return None
    out = []
    for fixed in panels:
        title = ", ".join(f"{n} = {shown(v)}" for (n, _), v in zip(rest, fixed))
        matrix = [[value((a,) + ((b,) if len(ax) > 1 else ()) + fixed) for b in cols_ax[1]] for a in rows_ax[1]]
        out.append((title, matrix))
    return rows_ax, cols_ax, out


def heatmap_png(doc: dict, versus: str) -> bytes | None:
    """The heatmap of joint minus `versus` over the grid's varying axes: the paired difference of the
    last-window means in each cell, with its 95% CI; a cell whose CI excludes zero is boxed. None when
    the grid has no varying axis, or too many panels."""
    ax = axes(doc)
    if not ax:
        return None
    diffs = {}
    for d in doc.get("differences") or differences(doc["results"], doc["conditions"]):
        if d["versus"] == versus and d["mean"] is not None:
            diffs[tuple(cell_value(d, n) for n, _ in ax)] = (d["mean"], d["ci95"], bool(d["excludes_zero"]))
    grid = heatmap_grid(doc, diffs.get)
    if grid is None:
        return None
    seeds = doc["seeds"]
    title = (f"{doc.get('game', '')}: joint − {versus}, last-window mean reward, paired by seed\n"
             f"{seeds} seed{'s' if seeds != 1 else ''}, window {doc['window']:,}")
    return _draw(grid, title, f"joint − {versus} (reward)", diverging=True,
                 note="boxed, in bold: the 95% CI of the difference excludes zero")


def means_png(doc: dict) -> bytes | None:
    """One panel per condition: the last-window mean reward of each cell, on one colour scale. None unless
    the grid has one or two varying axes."""
    ax = axes(doc)
    if not ax or len(ax) > 2:
        return None
    panels, layout = [], None
    for c in doc["conditions"]:
        cells = {tuple(cell_value(r, n) for n, _ in ax): (r["last_mean"], r["last_ci95"], False)
                 for r in doc["results"] if r["condition"] == c and r["last_mean"] is not None}
        rows_ax, cols_ax, one = heatmap_grid(doc, cells.get)  # one or two axes: one panel
        layout = (rows_ax, cols_ax)
        panels.append((f"beliefs from {c}", one[0][1]))
    if layout is None:
        return None
    return _draw((*layout, panels),
                 f"{doc.get('game', '')}: last-window mean reward\n{doc['seeds']} seeds, window {doc['window']:,}",
                 "mean reward", diverging=False, note="")


def _draw(grid, title: str, label: str, diverging: bool, note: str) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.colors as mcolors
    import matplotlib.patches as mpatches
    import matplotlib.pyplot as plt

    (rname, rvals), (cname, cvals), panels = grid

    def plain(text: str) -> str:  # what the grid's names and values say, never matplotlib's mathtext
        return str(text).replace("$", r"\$")

    values = [v[0] for _, m in panels for line in m for v in line if v is not None]
    norm: mcolors.Normalize
    if diverging:
        top = max([abs(v) for v in values] + [0.0]) or 1.0  # all zero (or none): a scale of ±1
        norm, cmap = mcolors.TwoSlopeNorm(0.0, -top, top), plt.get_cmap("RdBu").copy()
    else:
        lo, hi = (min(values), max(values)) if values else (0.0, 1.0)
        norm, cmap = mcolors.Normalize(lo, hi if hi > lo else lo + 1e-9), plt.get_cmap("viridis").copy()
    cmap = cmap.with_extremes(bad="#e6e6e6")
    n = len(panels)
    per_row = min(n, 3)
    nrows = (n + per_row - 1) // per_row
    cw, ch = 1.25 * len(cvals) + 1.6, 0.85 * len(rvals) + 1.4
    fig, axs = plt.subplots(nrows, per_row, figsize=(max(5.5, cw * per_row + 1.2), ch * nrows + 0.9), dpi=120,
                            squeeze=False, layout="constrained")
    im = None
    for k, (ptitle, matrix) in enumerate(panels):
        a = axs[k // per_row][k % per_row]
        data = np.array([[np.nan if v is None else v[0] for v in line] for line in matrix], dtype=float)
        im = a.imshow(np.ma.masked_invalid(data), cmap=cmap, norm=norm, aspect="auto", interpolation="nearest")
        for i, line in enumerate(matrix):
            for j, v in enumerate(line):
                if v is None:
                    a.text(j, i, "—", ha="center", va="center", fontsize=8, color="0.4")
                    continue
                mean, ci, marked = v
                rgba = cmap(norm(mean))
                dark = (0.299 * rgba[0] + 0.587 * rgba[1] + 0.114 * rgba[2]) < 0.5
                text = f"{mean:+.1f}" if diverging else f"{mean:.1f}"
                if ci is not None and ci[0] != ci[1]:
                    text += f"\n[{ci[0]:+.1f}, {ci[1]:+.1f}]" if diverging else f"\n[{ci[0]:.1f}, {ci[1]:.1f}]"
                a.text(j, i, text, ha="center", va="center", fontsize=7, color="white" if dark else "black",
                       fontweight="bold" if marked else "normal")
                if marked:
                    a.add_patch(mpatches.Rectangle((j - 0.47, i - 0.47), 0.94, 0.94, fill=False, lw=2.2,
                                                   edgecolor="black"))
        a.set_xticks(range(len(cvals)), [plain(shown(v)) if v is not None else "" for v in cvals], fontsize=8)
        a.set_yticks(range(len(rvals)), [plain(shown(v)) if v is not None else "" for v in rvals], fontsize=8)
        a.set_xlabel(plain(cname), fontsize=8)
        a.set_ylabel(plain(rname), fontsize=8)
        if ptitle:
            a.set_title(plain(ptitle), fontsize=9)
    for k in range(n, nrows * per_row):
        axs[k // per_row][k % per_row].axis("off")
    assert im is not None  # a grid has at least one panel
    cb = fig.colorbar(im, ax=axs.ravel().tolist(), fraction=0.04, pad=0.03)
    cb.set_label(plain(label), fontsize=8)
    fig.suptitle(plain(title) + (f"; {note}" if note else ""), fontsize=9)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def heatmaps(doc: dict) -> dict[str, bytes]:
    """{file name: PNG} of the joint − C heatmaps a sweep folder gets."""
    if "joint" not in doc["conditions"]:
        return {}
    out = {}
    for c in doc["conditions"]:
        if c != "joint":
            png = heatmap_png(doc, c)
            if png is not None:
                out[HEATMAP.format(c)] = png
    return out


# ------------------------------------------------------------------ the command
def run(args) -> int:
    try:
        return _run(args)
    except SweepError as e:
        print(f"rdsl: {e}", file=sys.stderr)
        return e.code


def _run(args) -> int:
    from rdsl.runtime.command import channels_ok, game_of, hierarchy_refusal, progress

    grid = parse_grid(args.grid)
    if args.dialogues is not None and "dialogues" in grid:
        raise SweepError("--dialogues and --grid dialogues=… together: give one")
    for flag, value in (("--seeds", args.seeds), ("--window", args.window), ("--jobs", args.jobs),
                        ("--dialogues", args.dialogues)):
        if value is not None and value < 1:
            raise SweepError(f"{flag} must be at least 1")
    if args.backend in ("local", "ray"):  # the old spelling of --runner
        if args.runner not in (None, args.backend):
            raise SweepError(f"--backend {args.backend} and --runner {args.runner}: --backend local|ray is the old "
                             "spelling of --runner; give one")
        args.runner, args.backend = args.backend, "compiled"
    args.runner = args.runner or "local"
    if args.address and args.runner != "ray":
        raise SweepError("--address is for --runner ray")
    if args.runner == "ray":
        _import_ray()  # before compiling: a missing extra is the first thing to say
    game = game_of(args)
    if game is None:
        return EXIT_ERROR
    refused = hierarchy_refusal(game, "rdsl sweep")
    if refused:
        raise SweepError(refused)
    sets: dict[str, list[str]] = {}
    parameters: dict[str, dict] = {}
    options = {"budget": getattr(args, "max_states", None), "unbind": tuple(getattr(args, "unbind", ()) or ()),
               "import_path": tuple(getattr(args, "import_path", ()) or ())}
    if getattr(args, "sets", None):
        from rdsl.compiler.parameters import parameters as game_parameters
        from rdsl.syntax.parser import load_program

        program = load_program(args.file, None, tuple(getattr(args, "import_path", ()) or ()))
        sets, parameters = parse_sets(args.sets, game_parameters(program.items, program.sources.texts))
    if options["budget"] is None:
        del options["budget"]
    if args.conditions is None:
        from rdsl.runtime.experiment import default_conditions

        conditions = default_conditions(game)
    else:
        conditions = tuple(c.strip() for c in args.conditions.split(",") if c.strip())
    if not conditions:
        raise SweepError("--conditions: give at least one")
    for c in conditions:
        if not channels_ok(game, c, "--conditions"):
            return EXIT_USAGE
    games = compile_variants(args.file, sets, options, game)
    variants = combinations(sets)
    combos = combinations(grid)
    seeds = list(range(args.seeds))
    tasks = make_tasks(combos, conditions, seeds, variants)
    base = Settings.from_game(game, dialogues=args.dialogues)
    # each cell's settings: its variant's learning block (the same as the game's unless a constant feeds it),
    # with --dialogues and the combination's values over it
    settings = [dataclasses.replace(Settings.from_game(games[v], dialogues=args.dialogues), **combo)
                for combo in combos for v in range(len(variants))]
    for k, s in enumerate(settings):  # a grid of max_turns is refused before any run starts (a usage error)
        check_max_turns(games[k % len(variants)], s.max_turns)
    items: list[Item] = [(settings[t.group], t.condition, t.seed, t.variant) for t in tasks]
    dialogues = {g: s.dialogues for g, s in enumerate(settings)}

    out = Path(args.out or "out/sweep")
    try:
        out.mkdir(parents=True, exist_ok=True)
        for stale in ("results.json", "results.csv", *(p.name for p in out.glob(HEATMAP.format("*")))):
            (out / stale).unlink(missing_ok=True)
        log = open(out / "runs.jsonl", "w", encoding="utf-8")  # noqa: SIM115  # closed by `with log` below
    except OSError as e:
        raise SweepError(f"cannot write {out}: {e}", EXIT_ERROR) from None
    jobs = args.jobs or os.cpu_count() or 1
    quiet = args.json or not sys.stderr.isatty()  # a note for a person waiting, as the progress bar is
    outcomes: dict[int, Outcome] = {}
    interrupted = False
    with log, progress(len(tasks), "runs", not args.json) as advance:
        def arrived(i: int, outcome: Outcome) -> None:
            if outcome.error == INTERRUPTED:  # stopped by Ctrl-C or SIGTERM: not a result, nor a failure
                return
            outcomes[i] = outcome
            log.write(json.dumps(task_line(i, tasks[i], outcome, args.window), sort_keys=True) + "\n")
            log.flush()
            if not outcome.ok:
                print("rdsl: failed: " + describe(outcome.error or "", **tasks[i].where()), file=sys.stderr)
            advance()

        import signal

        caught: list[int] = []

        def terminate(signum, frame):  # SIGTERM as Ctrl-C: what finished is kept and written
            caught.append(signum)
            raise KeyboardInterrupt
        previous = signal.signal(signal.SIGTERM, terminate)
        try:
            if args.runner == "ray":
                run_ray(games, items, args.address, args.jobs, arrived, args.backend)
            else:
                # the pool gets the longest tasks first; order changes nothing but the time
                order = sorted(range(len(tasks)), key=lambda i: (-dialogues[tasks[i].group],
                                                                 -conditions.index(tasks[i].condition)))
                say = None if quiet else lambda m: print(f"rdsl: {m}", file=sys.stderr)
                prepare_all(games, args.backend, jobs, say)
                run_local(games, items, jobs, order=order, on_outcome=arrived, backend=args.backend)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            signal.signal(signal.SIGTERM, previous)

    rows, failures = analyse(tasks, outcomes, combos, conditions, seeds, args.window, dialogues, variants)
    finished = sum(1 for o in outcomes.values() if o.ok)
    doc = {
        "format": FORMAT, "version": VERSION, "game": game.name,
        "dialogues": base.dialogues if "dialogues" not in grid else None,
        "window": max(1, min(args.window, min(dialogues.values()))),
        "seeds": len(seeds), "seed_list": seeds, "conditions": list(conditions), "grid": grid,
        "sets": sets, "parameters": parameters, "axes": [*grid, *sets],
        "settings": dataclasses.asdict(base), "tasks": len(tasks), "finished": finished,
        "complete": finished == len(tasks), "failures": failures, "results": rows,
        "differences": differences(rows, list(conditions)),
    }
    if interrupted:
        doc["interrupted"] = True
    written = [out / "runs.jsonl", out / "results.json", out / "results.csv"]
    try:
        _atomic_write(out / "results.json", (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode())
        _atomic_write(out / "results.csv", results_csv(doc))
        for name, png in heatmaps(doc).items():
            _atomic_write(out / name, png)
            written.append(out / name)
    except OSError as e:
        print(f"rdsl: cannot write {out}: {e}", file=sys.stderr)
        return EXIT_ERROR
    if args.json:
        print(json.dumps(doc, indent=2, sort_keys=True))
    else:
        print(table_text(doc))
        print("wrote " + ", ".join(map(str, written)))
    if interrupted:
        print(f"rdsl: interrupted after {len(outcomes)} of {len(tasks)} tasks; results.json says \"complete\": false",
              file=sys.stderr)
        return 128 + (caught[0] if caught else signal.SIGINT)
    if failures:
        print(f"rdsl: {len(failures)} of {len(tasks)} tasks failed (above, and in results.json, which says "
              f"\"complete\": false); the {finished} finished are in {out}", file=sys.stderr)
        return EXIT_ERROR
    return EXIT_OK
