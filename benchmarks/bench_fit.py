"""`rdsl fit`: the coverage of its 95% intervals over repeated seeds, and its speed on 10,000 logs.

Run: python benchmarks/bench_fit.py [--reps 20] [--dialogues 500] [--speed 10000] [--jobs 2] [--seed-base S]

Coverage: the loop of tests/test_fit.py, repeated. Each repetition simulates `--dialogues` dialogues
(random policy, seeds of its own) from a copy of the arm game with speech error 0.35, gesture
confidence right Beta(4, 3) and coherence 0.8, fits the shipped games/arm_imitation.rdl to them and
records, for every simulator number, whether its 95% interval holds the true one. Prints each number's
coverage rate (with a Clopper-Pearson interval for the rate itself), the mean width of its interval,
and how often all of them cover at once.

Speed: 10,000 simulated dialogues of the shipped game are written as logs (not timed), then fitted:
the reading and fitting of the 10,000 files, in this process (as `rdsl fit` runs them, in as many
processes as the machine has cores, and in one), and the whole command in a process of its own
(Python's start, the imports and compiling the game included). The target is 5 s. Nothing is
asserted: the figures are printed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from rdsl.compiler.compile import compile_file, compile_with
from rdsl.compiler.parameters import parameters
from rdsl.runtime import dialogue_log as L
from rdsl.runtime import fit as F
from rdsl.runtime.simulate import dialogue_log

ROOT = Path(__file__).resolve().parent.parent
ARM = ROOT / "games" / "arm_imitation.rdl"
CHANGED = [("channel.speech.error", "0.35"), ("channel.gesture.confidence.right", "Beta(4, 3)"),
           ("user.coherence", "0.8")]


def write_logs(game, folder: Path, n: int, start: int) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        name = f"{i + 1:06d}"
        writer = L.LogWriter(folder / f"{name}.jsonl", sync=False)
        for record in dialogue_log(game, None, start + i, "joint", None, name):
            writer.write(record)
        writer.close()


def truths(game, program) -> dict[str, float]:
    """Every simulator number as one scalar per name (a distribution's parameters as NAME.a, NAME.b)."""
    out = {"user.coherence": float(game.program.user.coherence)}
    for ch in game.program.channels:
        out[f"channel.{ch.name}.error"] = float(ch.error)
        for side, dist in (("right", ch.right), ("wrong", ch.wrong)):
            for label, v in zip("ab", dist.params):
                out[f"channel.{ch.name}.confidence.{side}.{label}"] = float(v)
    for p in parameters(program.items, program.sources.texts):
        if p.name.startswith("user.choose."):
            out[p.name] = float(p.value)
    return out


def scalars(result: F.Result) -> dict[str, tuple[float, float, float]]:
    out = {}
    for e in result.estimates:
        if e.kind == "distribution":
            for label, v, (lo, hi) in zip("ab", e.value[1], e.interval):
                out[f"{e.name}.{label}"] = (v, lo, hi)
        else:
            out[e.name] = (e.value, *e.interval)
    return out


def repetition(args: tuple[int, int, int]) -> dict[str, tuple[float, float, float]]:
    rep, n, base = args
    changed = compile_with(ARM, CHANGED)[0]
    game, _, program = compile_file(ARM)
    with tempfile.TemporaryDirectory() as tmp:
        write_logs(changed, Path(tmp), n, start=base + rep * n)
        result = F.fit(game, program, F.log_paths([tmp]), jobs=1)
    return scalars(result)


def coverage(reps: int, n: int, jobs: int, base: int) -> None:
    changed, _, changed_program = compile_with(ARM, CHANGED)
    truth = truths(changed, changed_program)
    started = time.perf_counter()
    with ProcessPoolExecutor(jobs) as pool:
        results = list(pool.map(repetition, [(r, n, base) for r in range(reps)]))
    seconds = time.perf_counter() - started
    print(f"coverage of the 95% intervals: {reps} repetitions × {n:,} arm dialogues (speech error 0.35, "
          f"gesture right Beta(4, 3), coherence 0.8; seeds from {base:,}), fitted with the shipped game; "
          f"{seconds:.0f} s on {jobs} process(es)")
    print(f"{'number':36} {'true':>6} {'covered':>8} {'rate':>6}  {'rate 95% CI':>13} {'mean estimate':>14} "
          f"{'mean width':>11}")
    every = np.ones(reps, bool)
    for name, t in truth.items():
        hits = np.array([name in r and r[name][1] <= t <= r[name][2] for r in results])
        every &= hits
        k = int(hits.sum())
        lo, hi = F.clopper_pearson(k, reps)
        mean = np.mean([r[name][0] for r in results if name in r]) if any(name in r for r in results) else float("nan")
        width = np.mean([r[name][2] - r[name][1] for r in results if name in r]) if any(name in r for r in results) \
            else float("nan")
        print(f"{name:36} {t:6.3g} {k:>4}/{reps:<3} {k / reps:6.2f}  {lo:5.2f} – {hi:5.2f} {mean:14.4g} {width:11.4g}")
    k = int(every.sum())
    print(f"all {len(truth)} numbers covered at once in {k} of {reps} repetitions ({k / reps:.2f}; "
          f"{0.95 ** len(truth):.2f} if they were independent and each covered 95%)")


def speed(n: int, logs: str | None) -> None:
    game, _, program = compile_file(ARM)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(logs) if logs else Path(tmp)
        if not logs:
            started = time.perf_counter()
            write_logs(game, folder, n, start=0)
            print(f"\nspeed: {n:,} arm dialogues simulated and logged in {time.perf_counter() - started:.1f} s "
                  "(not counted)")
        paths = F.log_paths([str(folder)])
        size = sum(p.stat().st_size for p in paths)
        for label, jobs in (("default (processes: one per core)", None), ("one process", 1)):
            started = time.perf_counter()
            result = F.fit(game, program, paths, jobs=jobs)
            seconds = time.perf_counter() - started
            print(f"rdsl fit, reading and fitting {len(paths):,} logs ({size / 1e6:.0f} MB, {result.turns:,} turns), "
                  f"{label}: {seconds:.2f} s (target 5 s)")
        env = dict(os.environ)
        started = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "rdsl.cli", "fit", str(ARM), str(folder), "--json"],
                           cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - started
        print(f"the whole command, `rdsl fit games/arm_imitation.rdl LOGS --json` (start, imports, compile "
              f"included): {wall:.2f} s wall, exit {r.returncode}")
        print(F.table_text(result))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20, help="repetitions of the loop (default 20)")
    ap.add_argument("--dialogues", type=int, default=500, help="dialogues per repetition (default 500)")
    ap.add_argument("--speed", type=int, default=10_000, help="dialogues for the speed run (default 10,000; 0: none)")
    ap.add_argument("--logs", help="a folder of logs to time instead of simulating them")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes for the repetitions")
    ap.add_argument("--seed-base", type=int, default=1_000_000, help="the first repetition's first seed")
    args = ap.parse_args()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"machine: {cores} core(s); load average {os.getloadavg()[0]:.2f} at the start")
    if args.reps:
        coverage(args.reps, args.dialogues, args.jobs, args.seed_base)
    if args.speed:
        speed(args.speed, args.logs)


if __name__ == "__main__":
    main()
