"""How long `rdsl compile games/arm_imitation.rdl` takes and how much memory it peaks at.

Run: python benchmarks/bench_compile.py [FILE]. Each figure is the best of several runs
of the real command in a fresh process, printed beside its peer measured in the same
run (a bare interpreter start, and the numpy+lark imports every compile pays) and
beside the targets (1 s, 300 MB).

Then the growth of the form analysis (issue 15, item 11): `rdsl check` of generated games
of 100, 1,000 and 10,000 forms, in two shapes: forms over distinct values of one
predicate (each its own states), and a chain of aliases `f1 := f0`, `f2 := f1`, … (all
alike: each shadows the next and every pair ties). Each is printed as a ratio of the 100-form
time, beside the ratio of forms.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GAME = sys.argv[1] if len(sys.argv) > 1 else str(ROOT / "games" / "arm_imitation.rdl")
REPEATS = 5


def run(argv: list[str], ok: tuple[int, ...] = (0,)) -> tuple[float, float]:
    """Best wall time (s) and peak RSS (MB) of a command over REPEATS fresh processes."""
    best_t, best_m = float("inf"), float("inf")
    for _ in range(REPEATS):
        t = time.perf_counter()
        pid = os.fork()
        if pid == 0:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            os.execv(argv[0], argv)
        _, status, usage = os.wait4(pid, 0)
        elapsed = time.perf_counter() - t
        if os.waitstatus_to_exitcode(status) not in ok:
            raise SystemExit(f"{' '.join(argv)} failed")
        best_t, best_m = min(best_t, elapsed), min(best_m, usage.ru_maxrss / 1024)
    return best_t, best_m


def stages() -> list[tuple[str, float]]:
    from rdsl.compiler.compile import compile_program
    from rdsl.syntax.parser import load_program

    t0 = time.perf_counter()
    program = load_program(GAME)
    t1 = time.perf_counter()
    compile_program(program)
    t2 = time.perf_counter()
    return [("parse + imports", t1 - t0), ("check + state space + masks", t2 - t1)]


def forms_game(n: int, shape: str) -> str:
    """A game of n forms: over distinct values of P ("distinct"), or a chain of n aliases ("chain")."""
    values = ", ".join(f"v{i}" for i in range(n))
    lines = [f"game forms{n}", f"predicate P = {{{values}}}", "predicate Q = {a, b}"]
    if shape == "distinct":
        lines += [f"f{i} := P(v{i})" for i in range(n)]
        allowed = ", ".join(f"f{i}" for i in range(n))
    else:
        lines += ["f0 := Q(a)"] + [f"f{i} := f{i - 1}" for i in range(1, n)]
        allowed = "f0"
    lines += ["g := Q(b)", "goal g", "system Go()", f"allow {allowed}: Go()", "on system Go() { Q := b }"]
    return "\n".join(lines) + "\n"


def growth() -> None:
    import tempfile

    py = sys.executable
    print("form analysis: rdsl check of n generated forms (a chain's ties are errors: exit 1)")
    print(f"{'shape':10} {'forms':>7} {'seconds':>8} {'peak MB':>8} {'× 100 forms':>12} {'forms ×':>8}")
    with tempfile.TemporaryDirectory() as d:
        for shape in ("distinct", "chain"):
            first = None
            for n in (100, 1000, 10_000):
                path = Path(d) / f"{shape}{n}.rdl"
                path.write_text(forms_game(n, shape))
                t, m = run([py, "-m", "rdsl.cli", "check", str(path)], ok=(0, 1))
                first = first or t
                print(f"{shape:10} {n:7,} {t:8.3f} {m:8.1f} {t / first:12.2f} {n / 100:8.0f}")


def main() -> None:
    py = sys.executable
    rows = [
        ("python -c pass", run([py, "-c", "pass"])),
        ("import numpy, lark, jinja2", run([py, "-c", "import numpy, lark, jinja2"])),
        ("rdsl --help", run([py, "-m", "rdsl.cli", "--help"])),
        ("rdsl compile", run([py, "-m", "rdsl.cli", "compile", GAME])),
        ("rdsl compile --json", run([py, "-m", "rdsl.cli", "compile", GAME, "--json"])),
    ]
    base_t = rows[1][1][0]
    print(f"{GAME}, best of {REPEATS} fresh processes")
    print(f"{'command':32} {'seconds':>8} {'peak MB':>8} {'× imports':>10} {'of 1 s':>7} {'of 300 MB':>10}")
    for name, (t, m) in rows:
        print(f"{name:32} {t:8.3f} {m:8.1f} {t / base_t:10.2f} {t / 1.0:7.2f} {m / 300:10.2f}")
    print("in-process stages (warm imports):")
    for name, t in stages():
        print(f"  {name:30} {t * 1000:8.1f} ms")
    growth()


if __name__ == "__main__":
    main()
