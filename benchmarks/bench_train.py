"""Training speed: `rdsl train` on the arm game, and the default experiment's cost.

Run: python benchmarks/bench_train.py [--dialogues N] [--no-experiment]. Prints seconds
and turns per second for the environment alone under a random policy (the peer: what
simulation costs without learning) and for training in each belief condition, with
their share of the 10 s target; then the default experiment's cost projected from those
runs on this machine's cores, and the real `rdsl experiment` (3 conditions × 10 seeds,
in its own process, as `make demo` runs it) timed against the projection and the
2-minute target.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import Settings
from rdsl.runtime.train import evaluate, train

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dialogues", type=int, default=10_000)
    ap.add_argument("--game", default=str(ROOT / "games" / "arm_imitation.rdl"))
    ap.add_argument("--no-experiment", action="store_true", help="skip timing the real default experiment")
    args = ap.parse_args()
    game, _, _ = compile_file(args.game)
    settings = Settings.from_game(game, dialogues=args.dialogues)

    t = time.perf_counter()
    rewards = evaluate(game, None, 2000, seed=0)
    peer = time.perf_counter() - t
    print(f"environment alone, random policy: 2,000 dialogues in {peer:.2f} s "
          f"(mean reward {rewards.mean():.1f})")

    print(f"{'condition':10} {'seconds':>8} {'turns':>9} {'turns/s':>9} {'of 10 s':>8} {'last mean':>10}")
    total = 0.0
    for condition in ("joint", "speech", "gesture"):
        r = train(game, settings, seed=0, channels=condition)
        turns = int(r.turns.sum())
        total += r.seconds
        print(f"{condition:10} {r.seconds:8.2f} {turns:9,} {turns / r.seconds:9,.0f} {r.seconds / 10:8.2f} "
              f"{np.mean(r.rewards[-1000:]):10.2f}")
    cores = os.cpu_count() or 1
    projected = total * 10 / cores
    print(f"default experiment (3 × 10 seeds) projected on {cores} cores: {projected:.0f} s "
          f"({projected / 120:.2f} of the 2-minute target)")
    if not args.no_experiment:
        experiment(args.game, projected)


def experiment(game: str, projected: float) -> None:
    """The real default experiment, timed from outside: process start to results written."""
    rdsl = [sys.executable, "-m", "rdsl.cli"]
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        run = subprocess.run([*rdsl, "experiment", game, "--out", out, "--json"], capture_output=True, text=True)
        wall = time.perf_counter() - t
    if run.returncode != 0:
        raise SystemExit(f"rdsl experiment failed ({run.returncode}): {run.stderr[-2000:]}")
    result = json.loads(run.stdout)
    turns = sum(c["mean_turns"] * result["dialogues"] * result["seeds"] for c in result["conditions"].values())
    print(f"default experiment, measured: {wall:.0f} s wall for {turns:,.0f} turns ({turns / wall:,.0f} turns/s); "
          f"{wall / projected:.2f} of the projection, {wall / 120:.2f} of the 2-minute target")


if __name__ == "__main__":
    main()
