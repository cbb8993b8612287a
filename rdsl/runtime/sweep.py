"""`rdsl sweep`: every combination of learning settings × condition × seed, on a process pool or on Ray.

Each task is one training run, seeded by its own seed, with the game's learning settings
and the combination's values put over them. The local runner is the process pool of
`rdsl experiment` (rdsl.runtime.experiment.run_local); the Ray runner runs the same task
function (experiment.train_task) as Ray tasks. Outcomes are gathered by task index, so
the results depend neither on the runner, nor on the backend, nor on the number of jobs.

Files in --out: runs.jsonl grows by one line per finished or failed task as it arrives;
results.json and results.csv are written at the end (results.json says whether the sweep is
complete and lists the failed tasks). Any results.json or results.csv left by an earlier run
is removed first, so a sweep that dies half-way leaves no file that passes for complete.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import os
import sys
from pathlib import Path
from typing import Callable

import numpy as np

from rdsl.compiler.game import CompiledGame, _atomic_write
from rdsl.runtime.agent import Settings
from rdsl.runtime.experiment import Outcome, ci95, describe, prepare, run_local, train_task, window_means

EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2
FORMAT, VERSION = "rdsl-sweep", 1
SETTINGS = tuple(f.name for f in dataclasses.fields(Settings))
INTEGER_SETTINGS = frozenset({"dialogues", "max_turns"})


class SweepError(Exception):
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
            raise SweepError(f"--grid {spec}: {name!r} is not a learning setting; the settings are: "
                             + ", ".join(SETTINGS))
        if name in grid:
            raise SweepError(f"--grid {spec}: {name} is already in the grid; give all its values in one --grid")
        kind = int if name in INTEGER_SETTINGS else float
        parsed = []
        for text in values.split(","):
            try:
                v = kind(text.strip())
            except ValueError:
                raise SweepError(f"--grid {spec}: {text.strip()!r} is not {'an integer' if kind is int else 'a number'}") from None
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


def combinations(grid: dict[str, list]) -> list[dict]:
    """Every combination of the grid's values, the last setting varying fastest; one empty
    combination (the game's own settings) for an empty grid."""
    names = list(grid)
    return [dict(zip(names, values)) for values in itertools.product(*(grid[n] for n in names))]


@dataclasses.dataclass(frozen=True)
class SweepTask:
    group: int  # the combination's index
    combination: tuple  # ((setting, value), …) in grid order
    condition: str
    seed: int

    def where(self) -> dict:
        return {**dict(self.combination), "condition": self.condition, "seed": self.seed}


def make_tasks(combos: list[dict], conditions: tuple[str, ...], seeds: list[int]) -> list[SweepTask]:
    return [SweepTask(g, tuple(combo.items()), c, s) for g, combo in enumerate(combos) for c in conditions for s in seeds]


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


def run_ray(game: CompiledGame, items: list[tuple[Settings, str, int]], address: str | None, jobs: int | None,
            on_outcome: Callable[[int, Outcome], None], backend: str = "compiled") -> list[Outcome]:
    """Every item as a Ray task on the cluster at `address`, or on a local Ray started (and stopped) here."""
    import logging
    import tempfile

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
        with tempfile.TemporaryDirectory() as tmp:
            game.save(tmp)
            files = {n: (Path(tmp) / n).read_bytes() for n in ("game.json", "game.npz")}
        files["source_hash"] = game.source_hash
        ref = ray.put(files)
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_train)
        pending = {remote.remote(ref, *item, backend): i for i, item in enumerate(items)}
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
    line = {"task": index, "combination": dict(task.combination), "condition": task.condition, "seed": task.seed,
            "ok": outcome.ok}
    if outcome.ok:
        first, last = window_means(outcome.rewards, window)
        line.update(first_mean=first, last_mean=last, mean_turns=float(np.mean(outcome.turns)),
                    seconds=round(outcome.seconds, 3))
    else:
        line["error"] = outcome.error
        if outcome.traceback:
            line["traceback"] = outcome.traceback
    return line


def analyse(tasks: list[SweepTask], outcomes: dict[int, Outcome], combos: list[dict], conditions: tuple[str, ...],
            seeds: list[int], window: int, dialogues: dict[int, int]) -> tuple[list[dict], list[dict]]:
    """Per combination × condition, in grid order: means and CIs over the finished seeds; and the failures."""
    by_group: dict[tuple[int, str], list[tuple[SweepTask, Outcome]]] = {}
    failures = []
    for i, t in enumerate(tasks):
        o = outcomes.get(i)
        if o is None:
            continue
        if o.ok:
            by_group.setdefault((t.group, t.condition), []).append((t, o))
        else:
            failures.append({**{"combination": dict(t.combination)}, "condition": t.condition, "seed": t.seed,
                             "error": o.error})
    rows = []
    for g, combo in enumerate(combos):
        w = max(1, min(window, dialogues[g]))
        for c in conditions:
            done = by_group.get((g, c), [])
            row = {"combination": dict(combo), "condition": c, "seeds_done": len(done),
                   "seeds_failed": sum(1 for f in failures if f["combination"] == combo and f["condition"] == c),
                   "window": w}
            if done:
                firsts = np.array([o.rewards[:w].mean() for _, o in done])
                lasts = np.array([o.rewards[-w:].mean() for _, o in done])
                fm, flo, fhi = ci95(firsts)
                lm, llo, lhi = ci95(lasts)
                n = dialogues[g] // w
                curves = np.array([o.rewards[: n * w].reshape(n, w).mean(axis=1) for _, o in done])
                row.update(first_mean=fm, first_ci95=[flo, fhi], last_mean=lm, last_ci95=[llo, lhi],
                           mean_turns=float(np.mean([o.turns.mean() for _, o in done])),
                           seeds=[{"seed": t.seed, "first_mean": float(f), "last_mean": float(l)}
                                  for (t, _), f, l in zip(done, firsts, lasts)],
                           curve=[float(x) for x in curves.mean(axis=0)])
            else:
                row.update(first_mean=None, first_ci95=None, last_mean=None, last_ci95=None, mean_turns=None,
                           seeds=[], curve=[])
            rows.append(row)
    ranked = sorted((r for r in rows if r["last_mean"] is not None), key=lambda r: -r["last_mean"])  # stable: ties in grid order
    for k, r in enumerate(ranked, 1):
        r["rank"] = k
    for r in rows:
        r.setdefault("rank", None)
    return rows, failures


def results_csv(doc: dict) -> bytes:
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    names = list(doc["grid"])
    wr.writerow(["rank", *names, "condition", "seeds_done", "seeds_failed", "first_mean", "first_low", "first_high",
                 "last_mean", "last_low", "last_high", "mean_turns"])

    def num(x):
        return "" if x is None else repr(x)

    for r in doc["results"]:
        first, last = r["first_ci95"] or [None, None], r["last_ci95"] or [None, None]
        wr.writerow([num(r["rank"]), *(num(r["combination"][n]) for n in names), r["condition"], r["seeds_done"],
                     r["seeds_failed"], num(r["first_mean"]), num(first[0]), num(first[1]), num(r["last_mean"]),
                     num(last[0]), num(last[1]), num(r["mean_turns"])])
    return buf.getvalue().encode()


def table_text(doc: dict) -> str:
    names = list(doc["grid"])
    rows = sorted(doc["results"], key=lambda r: (r["rank"] is None, r["rank"] or 0))
    header = ["#", *names, "beliefs", "seeds", "first window", "last window", "turns"]

    def ci(m, c):
        return "failed" if m is None else f"{m:7.2f} [{c[0]:6.2f}, {c[1]:6.2f}]"

    body = []
    for r in rows:
        seeds = f"{r['seeds_done']}" + (f" ({r['seeds_failed']} failed)" if r["seeds_failed"] else "")
        body.append([str(r["rank"] or "-"), *(f"{r['combination'][n]:g}" for n in names), r["condition"], seeds,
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


# ------------------------------------------------------------------ the command
def run(args) -> int:
    from rdsl import cli

    try:
        return _run(args, cli)
    except SweepError as e:
        print(f"rdsl: {e}", file=sys.stderr)
        return e.code


def _run(args, cli) -> int:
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
    game = cli._game(args)
    if game is None:
        return EXIT_ERROR
    if args.conditions is None:
        from rdsl.runtime.experiment import default_conditions

        conditions = default_conditions(game)
    else:
        conditions = tuple(c.strip() for c in args.conditions.split(",") if c.strip())
    if not conditions:
        raise SweepError("--conditions: give at least one")
    for c in conditions:
        if not cli._check_channels(game, c, "--conditions"):
            return EXIT_USAGE
    base = Settings.from_game(game, dialogues=args.dialogues)
    combos = combinations(grid)
    seeds = list(range(args.seeds))
    tasks = make_tasks(combos, conditions, seeds)
    settings = [dataclasses.replace(base, **combo) for combo in combos]
    items = [(settings[t.group], t.condition, t.seed) for t in tasks]
    dialogues = {g: s.dialogues for g, s in enumerate(settings)}

    out = Path(args.out or "out/sweep")
    try:
        out.mkdir(parents=True, exist_ok=True)
        for stale in ("results.json", "results.csv"):
            (out / stale).unlink(missing_ok=True)
        log = open(out / "runs.jsonl", "w", encoding="utf-8")
    except OSError as e:
        raise SweepError(f"cannot write {out}: {e}", EXIT_ERROR) from None
    outcomes: dict[int, Outcome] = {}
    interrupted = False
    with log, cli._bar(len(tasks), "runs", not args.json) as advance:
        def arrived(i: int, outcome: Outcome) -> None:
            outcomes[i] = outcome
            log.write(json.dumps(task_line(i, tasks[i], outcome, args.window), sort_keys=True) + "\n")
            log.flush()
            if not outcome.ok:
                print("rdsl: failed: " + describe(outcome.error, **tasks[i].where()), file=sys.stderr)
            advance()

        try:
            if args.runner == "ray":
                run_ray(game, items, args.address, args.jobs, arrived, args.backend)
            else:
                # the pool gets the longest tasks first; order changes nothing but the time
                order = sorted(range(len(tasks)), key=lambda i: (-dialogues[tasks[i].group],
                                                                 -conditions.index(tasks[i].condition)))
                prepare(game, args.backend)
                run_local(game, items, args.jobs or os.cpu_count() or 1, order=order, on_outcome=arrived,
                          backend=args.backend)
        except KeyboardInterrupt:
            interrupted = True

    rows, failures = analyse(tasks, outcomes, combos, conditions, seeds, args.window, dialogues)
    finished = sum(1 for o in outcomes.values() if o.ok)
    doc = {
        "format": FORMAT, "version": VERSION, "game": game.name,
        "dialogues": base.dialogues if "dialogues" not in grid else None,
        "window": max(1, min(args.window, min(dialogues.values()))),
        "seeds": len(seeds), "seed_list": seeds, "conditions": list(conditions), "grid": grid,
        "settings": dataclasses.asdict(base), "tasks": len(tasks), "finished": finished,
        "complete": finished == len(tasks), "failures": failures, "results": rows,
    }
    if interrupted:
        doc["interrupted"] = True
    try:
        _atomic_write(out / "results.json", (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode())
        _atomic_write(out / "results.csv", results_csv(doc))
    except OSError as e:
        print(f"rdsl: cannot write {out}: {e}", file=sys.stderr)
        return EXIT_ERROR
    if args.json:
        print(json.dumps(doc, indent=2, sort_keys=True))
    else:
        print(table_text(doc))
        print(f"wrote {out / 'runs.jsonl'}, {out / 'results.json'}, {out / 'results.csv'}")
    if interrupted:
        print(f"rdsl: interrupted after {len(outcomes)} of {len(tasks)} tasks; results.json says \"complete\": false",
              file=sys.stderr)
        return 130
    if failures:
        print(f"rdsl: {len(failures)} of {len(tasks)} tasks failed (above, and in results.json, which says "
              f"\"complete\": false); the {finished} finished are in {out}", file=sys.stderr)
        return EXIT_ERROR
    return EXIT_OK
