"""Belief-update speed: rdsl's compiled inference against pgmpy's VariableElimination.

Run:  python benchmarks/bench_beliefs.py [--repeat 5]

For the one-slot network of Fig. 3 (hidden Move, Speech and Gesture channels) and a
7-slot chain of it, draws random recognition results, turns them into virtual evidence on
every observed node, and times one posterior query of a Move node:

* pgmpy: ``VariableElimination.query(..., virtual_evidence=[TabularCPD ...])``.  pgmpy's
  query adds the virtual-evidence nodes to the inference object's model in place, so two
  timings are shown: a fresh ``VariableElimination`` per update (correct use) and one
  reused instance (query cost only; the fairer, lower number, used for the ratio).
* rdsl: ``CompiledNetwork.posterior`` (plan compiled on first use, then cached).

Both are checked to agree to 1e-9.  Times are best-of ``--repeat`` timeit runs, in
microseconds per update.
"""

from __future__ import annotations

import argparse
import timeit
import warnings

import numpy as np

from rdsl.compiler.networks import (
    CompiledNetwork,
    NetworkSpec,
    NodeSpec,
    chain,
    confusion_cpt,
    to_pgmpy,
    virtual_evidence,
)

MOVES = ("Nothing", "LeftArmUp", "LeftArmDown", "RightArmUp", "RightArmDown")


def slot_network() -> NetworkSpec:
    return NetworkSpec(
        "slot",
        (
            NodeSpec("Move", MOVES, (), np.full((5, 1), 0.2)),
            NodeSpec("Speech", MOVES, ("Move",), confusion_cpt(5, 0.8)),
            NodeSpec("Gesture", MOVES, ("Move",), confusion_cpt(5, 0.7)),
        ),
    )


def chain_network(n: int) -> NetworkSpec:
    trans = np.full((5, 5), 0.8 / 4)
    np.fill_diagonal(trans, 0.2)
    return chain(slot_network(), n, {"Move": "Move"}, {"Move": trans})


def random_evidence(spec: NetworkSpec, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        node.name: virtual_evidence(5, int(rng.integers(5)), float(rng.beta(5, 2)))
        for node in spec.nodes
        if node.name.startswith(("Speech", "Gesture"))
    }


def best_us(fn, number: int, repeat: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def bench(spec: NetworkSpec, query: str, repeat: int, seed: int) -> dict[str, float]:
    from pgmpy.factors.discrete import TabularCPD
    from pgmpy.inference import VariableElimination

    rng = np.random.default_rng(seed)
    lik = random_evidence(spec, rng)
    model = to_pgmpy(spec)
    vev = [TabularCPD(nm, 5, v.reshape(-1, 1), state_names={nm: list(MOVES)}) for nm, v in lik.items()]

    def pgmpy_fresh():
        return VariableElimination(model).query([query], virtual_evidence=vev, show_progress=False).values

    reused = VariableElimination(model)

    def pgmpy_reused():
        return reused.query([query], virtual_evidence=vev, show_progress=False).values

    net = CompiledNetwork.from_spec(spec)

    def ours():
        return net.posterior(query, lik)

    ref = pgmpy_fresh()
    for name, fn in (("pgmpy (reused instance)", pgmpy_reused), ("rdsl", ours)):
        got = fn()
        err = float(np.max(np.abs(got - ref)))
        if err > 1e-9:
            raise SystemExit(f"{spec.name}: {name} disagrees with pgmpy by {err:.3g}")
    compile_us = best_us(lambda: net._compile((query,), tuple(sorted(lik, key=net.index.__getitem__))), 10, repeat)
    slow = max(5, int(2e5 / max(1, len(spec.nodes)) ** 2))
    return {
        "nodes": len(spec.nodes),
        "evidence": len(lik),
        "pgmpy_fresh": best_us(pgmpy_fresh, max(3, slow // 50), repeat),
        "pgmpy_reused": best_us(pgmpy_reused, max(3, slow // 50), repeat),
        "ours": best_us(ours, slow * 5, repeat),
        "compile": compile_us,
        "steps": len(net._plans[((query,), frozenset(lik))].steps),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    warnings.simplefilter("ignore")  # pgmpy's deprecation and CPD-replacement warnings

    cases = [
        ("slot (3 nodes)", slot_network(), "Move"),
        ("7-slot chain (21 nodes), middle", chain_network(7), "Move[3]"),
        ("7-slot chain (21 nodes), last", chain_network(7), "Move[6]"),
    ]
    rows = [(label, bench(spec, q, args.repeat, args.seed)) for label, spec, q in cases]

    header = ("network", "evidence", "pgmpy VE fresh µs", "pgmpy VE reused µs", "rdsl µs", "speed-up", "einsum steps",
              "compile µs")
    table = [
        (
            label,
            str(r["evidence"]),
            f"{r['pgmpy_fresh']:.0f}",
            f"{r['pgmpy_reused']:.0f}",
            f"{r['ours']:.2f}",
            f"{r['pgmpy_reused'] / r['ours']:.0f}x",
            str(r["steps"]),
            f"{r['compile']:.0f}",
        )
        for label, r in rows
    ]
    try:
        from rich.console import Console
        from rich.table import Table

        t = Table(title=f"Posterior of one Move node per belief update (best of {args.repeat:d}; agree to 1e-9)")
        for h in header:
            t.add_column(h, justify="left" if h == "network" else "right")
        for row in table:
            t.add_row(*row)
        Console(width=160).print(t)
    except ImportError:
        widths = [max(len(h), *(len(row[i]) for row in table)) for i, h in enumerate(header)]
        print("  ".join(h.ljust(w) for h, w in zip(header, widths)))
        for row in table:
            print("  ".join(c.ljust(w) for c, w in zip(row, widths)))
    print("speed-up = pgmpy VE (reused instance) / rdsl")
    tracker_vs_pgmpy(args.repeat, args.seed)


def tracker_vs_pgmpy(repeat: int, seed: int) -> None:
    """The runtime's whole update: one user turn of 7 movements on both channels, all 7 slot posteriors."""
    from pathlib import Path

    from pgmpy.factors.discrete import TabularCPD
    from pgmpy.inference import VariableElimination

    from rdsl.compiler.compile import compile_file
    from rdsl.runtime.beliefs import BeliefTracker, template_spec

    game, _, _ = compile_file(Path(__file__).resolve().parent.parent / "games" / "arm_imitation.rdl")
    spec = game.model.beliefs[0]
    moves = [i for i, a in enumerate(game.model.user_acts) if a.name == "Move"]
    rng = np.random.default_rng(seed)
    obs = [(slot, ch, int(rng.choice(moves)), float(rng.beta(5, 2))) for slot in range(7) for ch in (0, 1)]
    tracker = BeliefTracker(spec, frozenset({0, 1}))

    def ours():
        tracker.reset()
        tracker.observe_many(obs)
        return tracker.posteriors()

    model = to_pgmpy(template_spec(spec))
    ve = VariableElimination(model)
    routes = tracker.routes
    states = list(spec.nodes[0].states)

    def pgmpy_all():
        out = []
        for slot in range(7):
            vev = []
            for s_, ch, act, conf in obs:
                if s_ == slot:
                    node, value = routes[ch][act]
                    vev.append(TabularCPD(node, 5, virtual_evidence(5, value, conf).reshape(-1, 1),
                                          state_names={node: states}))
            out.append(ve.query(["Move"], virtual_evidence=vev, show_progress=False).values)
        return out

    ref, got = pgmpy_all(), ours()
    err = max(float(np.max(np.abs(a - b))) for a, b in zip(ref, got))
    if err > 1e-9:
        raise SystemExit(f"runtime tracker disagrees with pgmpy by {err:.3g}")
    p_us = best_us(pgmpy_all, 3, repeat)
    o_us = best_us(ours, 2000, repeat)
    print(f"runtime belief update, 7 slots × 2 channels (arm game): pgmpy VE {p_us:.0f} µs, "
          f"rdsl BeliefTracker {o_us:.1f} µs, speed-up {p_us / o_us:.0f}x (agree to {err:.1e})")


if __name__ == "__main__":
    main()
