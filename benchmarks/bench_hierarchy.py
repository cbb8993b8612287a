"""A session of the companion game against one dialogue of the arm imitation game, on each backend.

Run: python benchmarks/bench_hierarchy.py [--sessions N] [--companion PATH] [--backends compiled,interp]

The target (issue 13, docs/design/hierarchy.md §5.2): training 10,000 sessions of the companion game takes
no more than 3x the time of 10,000 arm imitation dialogues on the same backend. For each backend this
compiles and warms the kernels (untimed), then trains the arm game (the file the companion invokes, as
alone) for N dialogues and the companion for N sessions, twice each in this process, and prints the best
seconds, the primitive turns, the µs per turn, the ratio against the target, and each agent's share of
the session's turns. Also the machine's load average at the start and at the end, since it is shared.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import Settings
from rdsl.runtime.train import train

ROOT = Path(__file__).resolve().parent.parent
TARGET = 3.0


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} cores"


def best_of(run, repeats: int = 2):
    """The best seconds of `repeats` runs, with the last run's result."""
    best, result = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        result = run()
        best = min(best, time.perf_counter() - t)
    return best, result


def trainer(game, backend: str):
    """The training call of this backend for a game alone or a hierarchy (the compiled one warmed here)."""
    if not game.children:
        if backend == "compiled":
            from rdsl.runtime.native import kernel_for

            kernel, why = kernel_for(game)
            if kernel is None:
                raise SystemExit(f"{game.name}: the compiled backend does not run it: {why}")
            kernel.warm()
        return lambda settings: train(game, settings, seed=0, backend=backend)
    if backend == "compiled":
        from rdsl.runtime.native import hierarchy_kernel_for

        kernel, why = hierarchy_kernel_for(game)
        if kernel is None:
            raise SystemExit(f"{game.name}: the compiled backend does not run it: {why}")
        kernel.train(Settings.from_game(game, dialogues=1), seed=0)  # compiled, or loaded from the cache
        return lambda settings: kernel.train(settings, seed=0)
    from rdsl.runtime.hsmq import train_hierarchy

    return lambda settings: train_hierarchy(game, settings, seed=0)


def bench(backend: str, companion, arm, n: int) -> float:
    arm_s, arm_r = best_of(lambda: trainer(arm, backend)(Settings.from_game(arm, dialogues=n)))
    run = trainer(companion, backend)
    com_s, com_r = best_of(lambda: run(Settings.from_game(companion, dialogues=n)))
    arm_turns, com_turns = int(arm_r.turns.sum()), int(com_r.turns.sum())
    ratio = com_s / arm_s
    print(f"{backend}:")
    print(f"   arm imitation, {n:,} dialogues: {arm_s:7.2f} s, {arm_turns:>9,} turns, "
          f"{arm_s / arm_turns * 1e6:6.2f} µs a turn, last 1,000 mean reward {arm_r.rewards[-1000:].mean():.2f}")
    print(f"   companion,     {n:,} sessions:  {com_s:7.2f} s, {com_turns:>9,} turns, "
          f"{com_s / com_turns * 1e6:6.2f} µs a turn, last 1,000 mean reward {com_r.rewards[-1000:].mean():.2f}")
    share = ", ".join(f"{label} {turns.sum() / com_turns:.0%}" for label, turns in com_r.by_agent.items())
    print(f"   a session: {com_turns / n:.1f} turns ({share} of them)")
    print(f"   ratio {ratio:.2f}× (target ≤ {TARGET:.0f}×): {'met' if ratio <= TARGET else 'NOT met'}")
    return ratio


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sessions", type=int, default=10_000, help="sessions, and arm dialogues (10,000)")
    ap.add_argument("--companion", type=Path, default=ROOT / "games" / "companion.rdl")
    ap.add_argument("--backends", default="compiled,interp")
    args = ap.parse_args()
    if not args.companion.exists():
        print(f"bench_hierarchy: {args.companion} does not exist yet (give --companion PATH)")
        return
    print(load())
    companion = compile_file(args.companion)[0]
    spec, arm = next((s, c) for s, c in zip(companion.model.subgames, companion.children) if s.name == "arm")
    print(f"companion: {args.companion}; arm imitation: {spec.path} (as alone)")
    for backend in args.backends.split(","):
        bench(backend, companion, arm, args.sessions)
    print(load())


if __name__ == "__main__":
    main()
