"""`rdsl evaluate` against training the same number of dialogues (issue 12's speed target).

Run: python benchmarks/bench_evaluate.py [--game FILE] [--backend compiled|interp] [--jobs N].
Trains three policies (joint, speech-only and gesture-only beliefs), then times, in this
process and on the same backend:

- the peer: training the three policies again, 10,000 dialogues each on one thread: the same
  number of dialogues (3 × 10 seeds × 1,000), in the same belief conditions;
- the evaluation of the three policies × 10 seeds × 1,000 dialogues, on 1 and on --jobs threads;

and prints each evaluation's time as a ratio of the peer's (target: at most 1.0).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import Settings
from rdsl.runtime.evaluation import Contender, evaluate
from rdsl.runtime.train import train

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--game", default=str(ROOT / "games" / "arm_imitation.rdl"))
    ap.add_argument("--backend", choices=("compiled", "interp"), default="compiled")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--dialogues", type=int, default=1000)
    args = ap.parse_args()
    game, _, _ = compile_file(args.game)
    base = Settings.from_game(game)
    contenders = []
    for channels in ("joint", "speech", "gesture"):
        r = train(game, base, seed=0, channels=channels, backend=args.backend)
        contenders.append(Contender(channels, r.agent, channels))
    n = len(contenders) * args.seeds * args.dialogues
    seeds = list(range(args.seeds))
    # warm: the kernel is compiled (or loaded) before anything is timed
    evaluate([({}, game)], game, contenders[:1], [0], 10, base.max_turns, args.backend)

    t = time.perf_counter()
    peer_turns = 0
    for c in contenders:
        r = train(game, Settings.from_game(game, dialogues=n // len(contenders)), seed=1, channels=c.channels,
                  backend=args.backend)
        peer_turns += int(r.turns.sum())
    peer_s = time.perf_counter() - t
    print(f"peer: training the 3 policies, {n:,} dialogues ({peer_turns:,} turns) in {peer_s:.2f} s on 1 thread, "
          f"{args.backend} backend")
    for jobs in sorted({1, args.jobs}):
        t = time.perf_counter()
        cells = evaluate([({}, game)], game, contenders, seeds, args.dialogues, base.max_turns, args.backend, jobs)
        s = time.perf_counter() - t
        res = cells[0]["results"]
        means = ", ".join(f"{k} {v['reward']['mean']:.1f}" for k, v in res.items())
        turns = sum(v["turns"]["mean"] for v in res.values()) * args.seeds * args.dialogues
        print(f"evaluate: {len(contenders)} policies × {args.seeds} seeds × {args.dialogues:,} dialogues "
              f"({turns:,.0f} turns) on {jobs} thread{'s' if jobs > 1 else ''}: {s:.2f} s, {s / peer_s:.2f} of the "
              f"peer (mean reward: {means})")


if __name__ == "__main__":
    main()
