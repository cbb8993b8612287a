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
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rdsl.compiler.game import CompiledGame, _atomic_write
from rdsl.runtime.agent import Settings
from rdsl.runtime.train import train

# Section 4.3 of the paper, in the same units as our rewards (points out of 100).
PAPER = {"joint_minus_speech": 10.0, "joint_minus_gesture": 13.0, "joint_last_minus_first": 9.4}
CONDITIONS = ("joint", "speech", "gesture")


@dataclass(frozen=True)
class Task:
    condition: str
    seed: int


_WORKER: dict = {}


def _init_worker(game_dir: str, settings: Settings) -> None:
    _WORKER["game"] = CompiledGame.load(game_dir)
    _WORKER["settings"] = settings


def _run_task(task: Task) -> tuple[Task, np.ndarray, np.ndarray, float]:
    result = train(_WORKER["game"], _WORKER["settings"], seed=task.seed, channels=task.condition)
    return task, result.rewards, result.turns, result.seconds


def run(game: CompiledGame, settings: Settings, seeds: list[int], conditions: tuple[str, ...] = CONDITIONS,
        jobs: int = 1, workdir: Path | None = None, progress: Callable[[Task], None] | None = None) -> dict:
    """Train every (condition, seed); returns rewards and turns per task, in task order."""
    import tempfile

    tasks = [Task(c, s) for c in conditions for s in seeds]
    out: dict[Task, tuple] = {}
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        game.save(tmp)  # workers load the compiled game: no recompilation, no pickled objects of ours
        if jobs <= 1:
            _init_worker(tmp, settings)
            for t in tasks:
                r = _run_task(t)
                out[t] = r[1:]
                if progress:
                    progress(t)
        else:
            ctx = mp.get_context("spawn")
            # later conditions (single channels) make longer dialogues: start them first to pack the pool
            order = sorted(tasks, key=lambda t: -conditions.index(t.condition))
            with ctx.Pool(jobs, initializer=_init_worker, initargs=(tmp, settings)) as pool:
                for t, rewards, turns, seconds in pool.imap_unordered(_run_task, order):
                    out[t] = (rewards, turns, seconds)
                    if progress:
                        progress(t)
    return {t: out[t] for t in tasks}


def ci95(values: np.ndarray) -> tuple[float, float, float]:
    """Mean and the 95% confidence interval of the mean (Student's t) over seeds."""
    values = np.asarray(values, dtype=float)
    m = float(values.mean())
    if len(values) < 2:
        return m, m, m
    from scipy.stats import t

    half = float(t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / math.sqrt(len(values)))
    return m, m - half, m + half


def analyse(raw: dict, window: int, dialogues: int, seeds: list[int], conditions: tuple[str, ...]) -> dict:
    w = max(1, min(window, dialogues))
    per: dict[str, dict] = {}
    for c in conditions:
        firsts = np.array([raw[Task(c, s)][0][:w].mean() for s in seeds])
        lasts = np.array([raw[Task(c, s)][0][-w:].mean() for s in seeds])
        turns = np.array([raw[Task(c, s)][1].mean() for s in seeds])
        fm, flo, fhi = ci95(firsts)
        lm, llo, lhi = ci95(lasts)
        per[c] = {
            "first_mean": fm, "first_ci95": [flo, fhi], "last_mean": lm, "last_ci95": [llo, lhi],
            "mean_turns": float(turns.mean()),
            "seeds": [{"seed": s, "first_mean": float(f), "last_mean": float(l)} for s, f, l in zip(seeds, firsts, lasts)],
        }
    diffs = {}

    def paired(name, a, b):
        m, lo, hi = ci95(np.array(a) - np.array(b))
        diffs[name] = {"mean": m, "ci95": [lo, hi], "paper": PAPER.get(name)}

    if {"joint", "speech"} <= set(conditions):
        paired("joint_minus_speech", [x["last_mean"] for x in per["joint"]["seeds"]], [x["last_mean"] for x in per["speech"]["seeds"]])
    if {"joint", "gesture"} <= set(conditions):
        paired("joint_minus_gesture", [x["last_mean"] for x in per["joint"]["seeds"]], [x["last_mean"] for x in per["gesture"]["seeds"]])
    if "joint" in conditions:
        paired("joint_last_minus_first", [x["last_mean"] for x in per["joint"]["seeds"]], [x["first_mean"] for x in per["joint"]["seeds"]])
    return {"dialogues": dialogues, "seeds": len(seeds), "seed_list": seeds, "window": w,
            "conditions": per, "differences": diffs}


def results_csv(results: dict) -> bytes:
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(["condition", "seed", "first_mean", "last_mean"])
    for c, info in results["conditions"].items():
        for s in info["seeds"]:
            wr.writerow([c, s["seed"], repr(s["first_mean"]), repr(s["last_mean"])])
    return buf.getvalue().encode()


def plot_curves(raw: dict, results: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = results["window"]
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for c in results["conditions"]:
        curves = np.array([raw[Task(c, s)][0] for s in results["seed_list"]])
        n = curves.shape[1] // w
        if n == 0:
            continue
        windows = curves[:, : n * w].reshape(len(curves), n, w).mean(axis=2)
        x = (np.arange(n) + 1) * w
        stats = [ci95(windows[:, i]) for i in range(n)]
        mean = np.array([s[0] for s in stats])
        ax.plot(x, mean, marker="o", ms=3, label=c)
        ax.fill_between(x, [s[1] for s in stats], [s[2] for s in stats], alpha=0.2)
    ax.set_xlabel("training dialogues")
    ax.set_ylabel(f"average reward (window of {w})")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(title="beliefs from")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    _atomic_write(path, buf.getvalue())


def write_outputs(out: Path, raw: dict, results: dict, title: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "results.json", out / "results.csv", out / "learning_curves.png"]
    _atomic_write(paths[0], (json.dumps(results, indent=2, sort_keys=True) + "\n").encode())
    _atomic_write(paths[1], results_csv(results))
    plot_curves(raw, results, paths[2], title)
    return paths


def table_text(results: dict) -> str:
    lines = [
        f"{results['dialogues']:,} training dialogues, {results['seeds']} seeds, window {results['window']:,}; "
        "mean [95% CI] over seeds",
        f"{'beliefs':10} {'first window':>24} {'last window':>24} {'turns':>7}",
    ]
    for c, r in results["conditions"].items():
        first = f"{r['first_mean']:7.2f} [{r['first_ci95'][0]:6.2f}, {r['first_ci95'][1]:6.2f}]"
        last = f"{r['last_mean']:7.2f} [{r['last_ci95'][0]:6.2f}, {r['last_ci95'][1]:6.2f}]"
        lines.append(f"{c:10} {first:>24} {last:>24} {r['mean_turns']:7.1f}")
    if results["differences"]:
        lines.append("")
        lines.append(f"{'difference':28} {'ours':>24} {'paper':>7}")
        names = {"joint_minus_speech": "joint − speech (last)", "joint_minus_gesture": "joint − gesture (last)",
                 "joint_last_minus_first": "joint: last − first"}
        for k, d in results["differences"].items():
            ours = f"{d['mean']:+7.2f} [{d['ci95'][0]:+6.2f}, {d['ci95'][1]:+6.2f}]"
            paper = f"{d['paper']:+.1f}" if d["paper"] is not None else ""
            lines.append(f"{names.get(k, k):28} {ours:>24} {paper:>7}")
    return "\n".join(lines)
