"""How long SIGTERM waits when every dialogue is as long as the work limits allow (issue 15, item 6).

Run: python benchmarks/bench_interrupt.py [--backend compiled|interp|both]

Both backends ask whether to stop between dialogues, and the checker bounds what one dialogue
may compute (rdsl.semantics.work: 100,000 statements a turn, 10,000,000 a dialogue). This
writes a game at those limits: every turn runs four nested loops over 12-long sequences
(22,652 statements) and every dialogue runs to its max_turns (441). It times one dialogue
(the peer: the longest a signal can wait), then starts `rdsl train` on it, sends SIGTERM
once training is under way, and times how long the process takes to exit with its checkpoint.
It prints the wait as a ratio of the dialogue's time (at most about 1 by construction).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import Settings
from rdsl.runtime.train import train

GAME = """game heavy "every dialogue at the work limits"
domain Digit = {d0, d1}
predicate Asked = {no, yes}
predicate Answer = {none, given}
l01 := Asked(no)
l02 := Asked(yes) ∧ Answer(none)
l03 := Asked(yes) ∧ Answer(given)
goal l03
system Ask() "What is it?"
system Wait() "Hm?"
system Again() "Sorry?"
user Hum() "Hm."
allow l01: Ask()
allow l02: Wait(), Again()
var seq: Digit[..12] = [d0, d1, d0, d1, d0, d1, d0, d1, d0, d1, d0, d1]
var n: 0 .. 10 = 0
on system Ask() { Asked := yes }
on system Wait() {
    for a in seq { for b in seq { for c in seq { for d in seq { n := 1 } } } }
}
on system Again() {
    for a in seq { for b in seq { for c in seq { for d in seq { n := 2 } } } }
}
user model {
    otherwise { say Hum() }
}
learning {
    max_turns MAX_TURNS
}
"""


def write_game(folder: Path) -> Path:
    path = folder / "heavy.rdl"
    path.write_text(GAME.replace("MAX_TURNS", "100"), encoding="utf-8")
    game = compile_file(path)[0]
    path.write_text(GAME.replace("MAX_TURNS", str(game.work.max_turns_within())), encoding="utf-8")
    return path


def one_dialogue(path: Path, backend: str) -> tuple[float, int, int]:
    game = compile_file(path)[0]
    settings = Settings.from_game(game, dialogues=1)
    train(game, settings, seed=0, backend=backend)  # the kernel's first call compiles it
    began = time.perf_counter()
    result = train(game, settings, seed=1, backend=backend)
    return time.perf_counter() - began, int(result.turns[0]), game.work.dialogue(settings.max_turns)


def signalled(path: Path, backend: str, folder: Path, after: float) -> tuple[float, int]:
    out = folder / f"run-{backend}"
    proc = subprocess.Popen([sys.executable, "-m", "rdsl.cli", "train", str(path), "--dialogues", "100000",
                             "--backend", backend, "--out", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    time.sleep(after)
    began = time.perf_counter()
    proc.send_signal(signal.SIGTERM)
    code = proc.wait(timeout=600)
    return time.perf_counter() - began, code


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--backend", choices=("compiled", "interp", "both"), default="both")
    args = ap.parse_args()
    backends = ("compiled", "interp") if args.backend == "both" else (args.backend,)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        path = write_game(folder)
        for backend in backends:
            seconds, turns, statements = one_dialogue(path, backend)
            # started after the process has imported and compiled (about 3 s), within a dialogue
            wait, code = signalled(path, backend, folder, after=max(6.0, 3 * seconds))
            checkpoint = (folder / f"run-{backend}" / "checkpoint.npz").exists()
            print(f"{backend:9} one dialogue at the limits: {turns} turns, up to {statements:,} statements, "
                  f"{seconds:.2f} s")
            print(f"{'':9} SIGTERM took effect in {wait:.2f} s "
                  f"(exit {code}, checkpoint {'written' if checkpoint else 'MISSING'})"
                  f"; ratio to one dialogue {wait / seconds:.2f}")


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    main()
