"""The compiled backend against the interpreter, on the same work, in one run.

Run: python benchmarks/bench_backends.py [--quick] [--skip-interp-experiment]

Prints, each with the interpreter (or the peer) measured in the same run beside it:
1. `rdsl train games/arm_imitation.rdl` (10,000 dialogues, joint), in-process seconds;
2. the cost of a turn in µs for every game in games/ (2,000 dialogues, joint);
3. the belief update of one arm turn (7 slots, speech and gesture): rdsl's batched star
   path against pyAgrum's LazyPropagation and pgmpy's VariableElimination, on the same
   evidence, checked to agree to 1e-12 (pyAgrum from `pip install 'rdsl[bench]'`);
4. the default experiment (3 conditions × 10 seeds × 10,000 dialogues) as `make demo` runs it,
   timed from outside: the interpreter, the compiled backend warm (kernel cached) and cold
   (empty caches: generation and numba compilation included), with the peak memory of the
   whole process tree;
5. how it grows: the compiled experiment for 1,000, 10,000 and 100,000 dialogues per run, and
   for a maximum sequence length of 3, 5 and 7 (the arm game with its sequence domain and
   `max_length` rewritten), with the cost per turn, which stays flat when growth is linear.
Also the machine's load average at the start and at the end, since it is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
import timeit
from pathlib import Path

import numpy as np

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import Settings
from rdsl.runtime.native import kernel_for
from rdsl.runtime.train import train

ROOT = Path(__file__).resolve().parent.parent
ARM = ROOT / "games" / "arm_imitation.rdl"


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} cores"


# ------------------------------------------------------------------ 1, 2: training in process
def train_seconds(game, backend: str, dialogues: int, condition: str = "joint") -> tuple[float, int]:
    settings = Settings.from_game(game, dialogues=dialogues)
    best, turns = float("inf"), 0
    for _ in range(2):
        t = time.perf_counter()
        r = train(game, settings, seed=0, channels=condition, backend=backend)
        best = min(best, time.perf_counter() - t)
        turns = int(r.turns.sum())
    return best, turns


def bench_train(dialogues: int) -> None:
    game = compile_file(ARM)[0]
    kernel, why = kernel_for(game)
    assert kernel is not None, why
    kernel.warm()
    ti, turns = train_seconds(game, "interp", dialogues)
    tc, _ = train_seconds(game, "compiled", dialogues)
    print(f"1. rdsl train, arm, {dialogues:,} dialogues ({turns:,} turns): interp {ti:.2f} s, compiled {tc:.2f} s "
          f"(warm): {ti / tc:.1f}× faster; {tc:.2f} of the 1 s target")


def bench_turns(dialogues: int) -> None:
    print(f"2. cost of a turn, {dialogues:,} dialogues, joint beliefs:")
    print(f"   {'game':22} {'interp µs':>10} {'compiled µs':>12} {'ratio':>7}")
    for path in sorted((ROOT / "games").glob("*.rdl")):
        game = compile_file(path)[0]
        kernel, why = kernel_for(game)
        if kernel is None:
            print(f"   {path.name:22} compiled backend: {why}")
            continue
        kernel.warm()
        ti, turns = train_seconds(game, "interp", dialogues)
        tc, _ = train_seconds(game, "compiled", dialogues)
        print(f"   {path.name:22} {ti / turns * 1e6:10.2f} {tc / turns * 1e6:12.3f} {ti / tc:6.1f}×")


# ------------------------------------------------------------------ 3: one arm turn's belief update
def bench_beliefs(repeat: int) -> None:
    from numba import njit

    from rdsl.runtime.beliefs import BeliefTracker
    from rdsl.runtime.native import support

    game = compile_file(ARM)[0]
    spec = game.model.beliefs[0]
    tracker = BeliefTracker(spec, frozenset(range(len(game.model.channels))))
    prior = np.array(tracker._prior)
    k = len(prior)
    rows = {name: np.array(r) for name, r in tracker._rows.items()}  # node -> [value, parent state]
    rng = np.random.default_rng(7)
    slots = np.repeat(np.arange(spec.slots), 2)
    nodes = ["Speech", "Gesture"] * spec.slots
    values = rng.integers(1, k, len(slots))
    confs = rng.beta(5, 2, len(slots))
    k_nodes = np.array([tracker.cards[n] for n in nodes])
    rows_per = np.stack([rows[n] for n in nodes])
    ev, has, out = np.ones((spec.slots, k)), np.zeros(spec.slots, dtype=np.bool_), np.zeros((spec.slots, k))

    @njit
    def update(n, prior, ev, has, out, slots, k_nodes, rows_per, values, confs, k):
        for _ in range(n):  # one turn's 14 recognitions entered, then the 7 posteriors
            has[:] = False
            support.star_messages(ev, has, slots, k_nodes, rows_per, values, confs, k)
            support.star_posteriors(prior, ev, has, k, out)

    args = (prior, ev, has, out, slots, k_nodes, rows_per, values, confs, k)
    update(1, *args)
    ours = min(timeit.repeat(lambda: update(1000, *args), number=1, repeat=repeat)) / 1000 * 1e6
    reference = _interpreter_posteriors(tracker, slots, nodes, values, confs)
    assert np.max(np.abs(out - reference)) <= 1e-12, "the batched path disagrees with the interpreter's"
    line = f"3. belief update of one arm turn ({spec.slots} slots × speech, gesture): compiled {ours:.2f} µs"
    vev = [(int(s), n, int(v), float(c)) for s, n, v, c in zip(slots, nodes, values, confs)]
    pg, pg_post = _pgmpy(spec, vev, repeat)
    assert np.max(np.abs(pg_post - out)) <= 1e-12, "pgmpy disagrees"
    line += f"; pgmpy VariableElimination {pg:.0f} µs ({pg / ours:,.0f}×, target ≥ 1,000×)"
    try:
        ag, ag_post = _pyagrum(spec, vev, repeat)
    except ImportError:
        line += "; pyAgrum not installed (pip install 'rdsl[bench]')"
    else:
        assert np.max(np.abs(ag_post - out)) <= 1e-12, f"pyAgrum disagrees by {np.max(np.abs(ag_post - out))}"
        line += f"; pyAgrum LazyPropagation {ag:.1f} µs ({ag / ours:,.1f}×, target ≥ 10×)"
    print(line + "; all three agree to 1e-12")


def _interpreter_posteriors(tracker, slots, nodes, values, confs) -> np.ndarray:
    tracker.reset()
    for s, n, v, c in zip(slots, nodes, values, confs):  # recognition order, as one turn enters them
        tracker._enter_star(n, [(int(s), int(v), float(c))])
    return np.stack(tracker.posteriors())


def _likelihood(k: int, v: int, c: float) -> list[float]:
    o = (1.0 - c) / (k - 1)
    return [c if x == v else o for x in range(k)]


def _pgmpy(spec, vev, repeat):
    import warnings

    from pgmpy.factors.discrete import TabularCPD
    from pgmpy.inference import VariableElimination

    from rdsl.compiler.networks import to_pgmpy
    from rdsl.runtime.beliefs import template_spec

    warnings.filterwarnings("ignore")
    net = template_spec(spec)
    states = {n.name: list(n.states) for n in net.nodes}
    per_slot = {}
    for s, n, v, c in vev:
        per_slot.setdefault(s, []).append(TabularCPD(n, len(states[n]), np.array(_likelihood(len(states[n]), v, c))
                                                     .reshape(-1, 1), state_names={n: states[n]}))
    model = to_pgmpy(net)

    def run():
        return [VariableElimination(model).query([spec.estimate], virtual_evidence=per_slot[s],
                                                 show_progress=False).values for s in sorted(per_slot)]
    post = np.array(run())
    best = min(timeit.repeat(run, number=1, repeat=repeat)) * 1e6
    return best, post


def _pyagrum(spec, vev, repeat):
    import pyagrum as gum

    from rdsl.runtime.beliefs import template_spec

    net = template_spec(spec)
    bn = gum.BayesNet(spec.name)
    for n in net.nodes:
        bn.add(gum.LabelizedVariable(n.name, n.name, list(n.states)))
    for n in net.nodes:
        for p in n.parents:
            bn.addArc(p, n.name)
    for n in net.nodes:
        cpt = np.asarray(n.cpt, dtype=float)  # [child state, parent combination]
        bn.cpt(n.name).fillWith(cpt.T.reshape(-1).tolist())
    per_slot: dict[int, dict] = {}
    for s, n, v, c in vev:
        per_slot.setdefault(s, {})[n] = _likelihood(bn.variable(n).domainSize(), v, c)
    engines = {s: gum.LazyPropagation(bn) for s in per_slot}
    for s, ev in per_slot.items():
        engines[s].setEvidence(ev)

    def run():
        out = []
        for s in sorted(per_slot):
            ie = engines[s]
            ie.updateEvidence(per_slot[s])
            ie.makeInference()
            out.append(ie.posterior(spec.estimate).toarray())
        return out
    post = np.array(run())
    best = min(timeit.repeat(run, number=1, repeat=repeat)) * 1e6
    return best, post


# ------------------------------------------------------------------ 4, 5: the experiment, from outside
def tree_rss(pid: int) -> int:
    """Resident bytes of a process and all its descendants, from /proc."""
    children: dict[int, list[int]] = {}
    rss = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text().rsplit(")", 1)[1].split()
            children.setdefault(int(stat[1]), []).append(int(d.name))
            rss[int(d.name)] = int(stat[21]) * os.sysconf("SC_PAGE_SIZE")
        except (OSError, IndexError, ValueError):
            continue
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        total += rss.get(p, 0)
        todo.extend(children.get(p, []))
    return total


def experiment(game: Path, backend: str, env: dict | None = None, *extra: str) -> tuple[float, int, int]:
    """(wall seconds, turns, peak resident bytes of the process tree) of one `rdsl experiment`."""
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "rdsl.cli", "experiment", str(game), "--out", out, "--json",
               "--backend", backend, *extra]
        t = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, **(env or {})})
        peak = [0]

        def watch():
            while proc.poll() is None:
                peak[0] = max(peak[0], tree_rss(proc.pid))
                time.sleep(0.1)
        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        stdout, stderr = proc.communicate()
        wall = time.perf_counter() - t
        watcher.join()
    if proc.returncode != 0:
        raise SystemExit(f"rdsl experiment failed ({proc.returncode}): {stderr[-2000:]}")
    result = json.loads(stdout)
    turns = int(sum(c["mean_turns"] * result["dialogues"] * result["seeds"] for c in result["conditions"].values()))
    return wall, turns, peak[0]


def bench_experiment(skip_interp: bool) -> None:
    print("4. the default experiment (3 × 10 seeds × 10,000 dialogues), process start to results written:")
    with tempfile.TemporaryDirectory() as cold:
        env = {"RDSL_CACHE": cold, "NUMBA_CACHE_DIR": str(Path(cold) / "numba")}
        wc, turns, mem_cold = experiment(ARM, "compiled", env)
    print(f"   compiled, cold (empty caches): {wc:.1f} s (target ≤ 30 s)")
    ww, turns, mem = experiment(ARM, "compiled")
    print(f"   compiled, warm: {ww:.1f} s for {turns:,} turns ({turns / ww:,.0f} turns/s; target ≤ 10 s); "
          f"peak memory {mem / 2**20:,.0f} MiB (target ≤ 1,024)")
    if not skip_interp:
        wi, _, mem_i = experiment(ARM, "interp")
        print(f"   interp: {wi:.1f} s ({turns / wi:,.0f} turns/s), peak memory {mem_i / 2**20:,.0f} MiB: "
              f"compiled warm is {wi / ww:.1f}× faster, cold {wi / wc:.1f}×")


def variant(length: int, folder: Path) -> Path:
    """The arm game with sequences of at most `length` movements."""
    text = ARM.read_text()
    text = re.sub(r"Movement\[\.\.7\]", f"Movement[..{length}]", text)
    text, n = re.subn(r"(param max_length: 3 \.\. 7 step 2 = )7", rf"\g<1>{length}", text)  # its default
    assert n == 1, "the arm game's length parameter is not where the benchmark expects it"
    path = folder / f"arm_{length}.rdl"
    path.write_text(text)
    return path


def bench_growth(quick: bool) -> None:
    print("5. growth, compiled backend (3 × 10 runs, warm; the first run of a new game compiles it, untimed):")
    sizes = (1_000, 10_000) if quick else (1_000, 10_000, 100_000)
    base = None
    for n in sizes:
        wall, turns, _ = experiment(ARM, "compiled", None, "--dialogues", str(n), "--window", str(min(1000, n)))
        per = wall / turns * 1e6
        base = base or per
        print(f"   {n:>7,} dialogues per run: {wall:6.1f} s, {turns:>12,} turns, {per:.3f} µs per turn "
              f"({per / base:.2f} of the first)")
    with tempfile.TemporaryDirectory() as d:
        for length in (3, 5, 7):
            path = variant(length, Path(d))
            experiment(path, "compiled", None, "--dialogues", "10", "--seeds", "1", "--window", "10")  # compile
            wall, turns, _ = experiment(path, "compiled")
            print(f"   sequences up to {length}: {wall:6.1f} s, {turns:>12,} turns, "
                  f"{wall / turns * 1e6:.3f} µs per turn")
    print("   linear growth shows as a flat cost per turn: the turn's work grows with the sequence, not with the run")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repeats, no 100,000-dialogue runs")
    ap.add_argument("--skip-interp-experiment", action="store_true",
                    help="skip the interpreter's 1.5-minute experiment")
    args = ap.parse_args()
    print(load())
    bench_train(10_000)
    bench_turns(2_000)
    bench_beliefs(3 if args.quick else 7)
    bench_experiment(args.skip_interp_experiment)
    bench_growth(args.quick)
    print(load())


if __name__ == "__main__":
    main()
