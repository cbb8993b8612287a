"""`rdsl evaluate`: fixed policies, and chance, on the same simulated dialogues (docs/runtime.md).

A policy is evaluated by the training loop with learning and exploration off: alpha 0 and
epsilon 0, so it always takes its greedy act (the first best, and the first allowed act in a
state it never valued). The random policy is the same loop with epsilon 1: uniform among the
allowed acts. Both backends run that loop, so an evaluation gives the same bytes on either.

Every policy meets the same simulated users: run k of every policy starts from the evaluation
streams of seed k (`eval_streams`, kept apart from the training streams of seed k), so two
policies' dialogues go alike until they act differently, and the differences are paired by seed.
Means and 95% intervals are over seeds (Student's t), as in `rdsl experiment`.

`--set NAME=VALUE` evaluates on the game with that number changed (rdsl.compiler.parameters);
a list of values makes one cell per value (every combination of several lists): a robustness
table, and a plot of it. A policy applies to a changed game when the game's states and acts are
unchanged, which holds for every simulator number; a constant that changes them is refused.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rdsl.compiler.game import CompiledGame, _atomic_write, file_hashes
from rdsl.errors import RdslUserError
from rdsl.runtime.agent import QAgent, Settings
from rdsl.runtime.env import check_max_turns
from rdsl.runtime.evaluate import GameRuntimeError
from rdsl.runtime.experiment import ci95

FORMAT, VERSION = "rdsl-evaluation", 1
EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2
EVAL_KEY = 0x6576616C  # "eval": the evaluation streams of seed k are not the training streams of seed k
MEASURES = ("reward", "goal_rate", "turns")


class EvaluationError(RdslUserError):
    """An evaluation that cannot start; `code` is the exit status."""

    def __init__(self, message: str, code: int = EXIT_USAGE):
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class Contender:
    label: str
    agent: QAgent | None  # None: uniformly random among the allowed acts
    channels: str  # the channels that feed its beliefs
    policy: str | None = None  # the file it came from
    trained: dict | None = None  # how it was trained: seed, channels, dialogues
    # a hierarchy's agents: each game's values by label (the root's game name, else its path) from a policy of
    # version 2; a game without values there chooses at random
    tables: dict[str, tuple[np.ndarray, np.ndarray]] | None = None
    baseline: str | None = None  # the root follows this `baseline` (any game may declare one)


@dataclass(frozen=True)
class Run:
    rewards: np.ndarray
    turns: np.ndarray
    goals: np.ndarray
    seconds: float

    def means(self) -> dict[str, float]:
        return {"reward": float(self.rewards.mean()), "goal_rate": float(self.goals.mean()),
                "turns": float(self.turns.mean())}


def eval_streams(seed: int):
    from rdsl.runtime.draws import Draws

    env_seq, agent_seq = np.random.SeedSequence([seed, EVAL_KEY]).spawn(2)
    return Draws(np.random.default_rng(env_seq)), Draws(np.random.default_rng(agent_seq))


def fixed_settings(dialogues: int, max_turns: int, random: bool) -> Settings:
    return Settings(dialogues=dialogues, max_turns=max_turns, alpha=0.0, alpha_decay=1.0, alpha_min=0.0,
                    gamma=0.99, epsilon=1.0 if random else 0.0, epsilon_decay=1.0, epsilon_min=0.0)


def run_fixed(game: CompiledGame, base: CompiledGame, who: Contender, seed: int, dialogues: int, max_turns: int,
              backend: str = "compiled", table: tuple[np.ndarray, np.ndarray] | None = None) -> Run:
    """`dialogues` dialogues of one fixed policy on `game` (a policy of `base`, whose states are the same);
    `table` is its values as `QAgent.table(base)` gives them, when the caller has them already."""
    from rdsl.runtime.train import Checkpoint, train

    settings = fixed_settings(dialogues, max_turns, who.agent is None)
    if who.agent is not None:
        states, q = table if table is not None else who.agent.table(base)
    else:
        states, q = np.zeros(0, dtype=np.int64), np.zeros((0, game.mask.shape[1]))
    env_draws, agent_draws = eval_streams(seed)
    if backend == "compiled":
        from rdsl.runtime.native import kernel_for

        kernel, _ = kernel_for(game)
        if kernel is not None:
            try:
                rewards, turns, goals, seconds = kernel.run_fixed(states, q, settings, (env_draws, agent_draws),
                                                                  who.channels)
            except GameRuntimeError as e:
                e.seed = seed
                raise
            return Run(rewards, turns, goals, seconds)
    start = Checkpoint(0, np.zeros(0), np.zeros(0, dtype=np.int64), states, q, env_draws, agent_draws, settings,
                       seed, who.channels, None, None, np.zeros(0, dtype=bool))
    result = train(game, settings, seed=seed, channels=who.channels, resume=start, backend="interp")
    assert result.goals is not None  # train() records every dialogue's goal flag (None only in old checkpoints)
    return Run(result.rewards, result.turns, result.goals, result.seconds)


def run_sessions(game: CompiledGame, who: Contender, seed: int, sessions: int, max_turns: int) -> Run:
    """`sessions` sessions of a hierarchy (or dialogues of a game, for a baseline) with every agent fixed: greedy
    where `who.tables` has its values, uniformly random elsewhere, the root on `who.baseline` when it names one
    (docs/design/hierarchy.md, section 4.5); from the evaluation streams of `seed`, on the interpreter."""
    from rdsl.runtime.hierarchy import HierarchyEnv
    from rdsl.runtime.hsmq import Agents, BaselineAgent, run_session

    henv = HierarchyEnv(game, who.channels, trace=False, max_turns=max_turns)
    tables = who.tables or {}
    learners: list = []
    for i, node in enumerate(henv.nodes):
        limit = max_turns if i == 0 else Settings.from_game(node.game).max_turns
        agent = QAgent(node.game, fixed_settings(sessions, limit, node.label not in tables))
        if node.label in tables:
            agent.load_table(node.game, *tables[node.label])
        learners.append(agent)
    if who.baseline is not None:
        learners[0] = BaselineAgent(henv.root, who.baseline)
    env_draws, agent_draws = eval_streams(seed)
    controls = Agents(learners, agent_draws)
    henv.reset(env_draws)
    rewards, turns = np.zeros(sessions), np.zeros(sessions, dtype=np.int64)
    goals = np.zeros(sessions, dtype=np.bool_)
    started = time.perf_counter()
    for k in range(sessions):
        try:
            result = run_session(henv, controls)
        except GameRuntimeError as e:
            e.dialogue, e.seed = k + 1, seed
            raise
        rewards[k], turns[k], goals[k] = result.total, result.steps, not henv.root.truncated
    return Run(rewards, turns, goals, time.perf_counter() - started)


def policy_tables(path: Path, game: CompiledGame) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], dict]:
    """A hierarchy's policy.npz (version 2, `train.load_policies`, which checks every agent against its game):
    each learned agent's (states, q) by label, and the file's meta."""
    from rdsl.runtime.hierarchy import tree
    from rdsl.runtime.train import load_policies

    agents, meta = load_policies(path, game)
    games = {n.label: n.game for n in tree(game)}
    return {label: agent.table(games[label]) for label, agent in agents.items()}, meta


# ------------------------------------------------------------------ analysis
def summarise(runs: dict[tuple[str, int], Run], contenders: list[Contender], seeds: list[int]) -> dict:
    """Per contender: each measure's mean and 95% CI over seeds; per pair: the paired differences."""
    results: dict[str, dict[str, Any]] = {}  # per contender: each measure's interval, and its seeds' rows
    per_seed: dict[str, list[dict[str, float]]] = {}
    for c in contenders:
        rows = [runs[(c.label, s)].means() for s in seeds]
        per_seed[c.label] = rows
        results[c.label] = {m: _ci(np.array([r[m] for r in rows])) for m in MEASURES}
        rate = results[c.label]["goal_rate"]  # a rate's interval stays within [0, 1]
        rate["ci95"] = [max(0.0, rate["ci95"][0]), min(1.0, rate["ci95"][1])]
        results[c.label]["seeds"] = [{"seed": s, **r} for s, r in zip(seeds, rows)]
    differences = {}
    for a, b in itertools.combinations(contenders, 2):
        differences[f"{a.label} - {b.label}"] = {
            m: _ci(np.array([x[m] for x in per_seed[a.label]]) - np.array([x[m] for x in per_seed[b.label]]))
            for m in MEASURES}
    return {"results": results, "differences": differences}


def _ci(values: np.ndarray) -> dict:
    m, lo, hi = ci95(values)
    return {"mean": m, "ci95": [lo, hi]}


# ------------------------------------------------------------------ variants
def parse_sets(specs: list[str]) -> list[tuple[str, list[str]]]:
    from rdsl.compiler.parameters import split_values

    out: list[tuple[str, list[str]]] = []
    for spec in specs:
        name, sep, values = spec.partition("=")
        name = name.strip()
        if not sep or not name or not values.strip():
            raise EvaluationError(f"--set {spec}: expected NAME=VALUE or NAME=V1,V2,… "
                                  "(e.g. channel.speech.error=0.4)")
        if any(n == name for n, _ in out):
            raise EvaluationError(f"--set {spec}: {name} is set twice; give all its values in one --set")
        parsed = split_values(values)
        if any(not v for v in parsed):
            raise EvaluationError(f"--set {spec}: an empty value")
        if len(set(parsed)) != len(parsed):
            raise EvaluationError(f"--set {spec}: a value is given twice")
        out.append((name, parsed))
    return out


def cells_of(sets: list[tuple[str, list[str]]]) -> list[dict[str, str]]:
    """Every combination of the --set values, the first --set varying slowest."""
    names = [n for n, _ in sets]
    return [dict(zip(names, combo)) for combo in itertools.product(*(v for _, v in sets))] or [{}]


def same_states(a: CompiledGame, b: CompiledGame) -> bool:
    """Whether a policy of `a` means the same in `b`: the same state ids, forms and acts."""
    if a.structure_hash and a.structure_hash == b.structure_hash:
        return True
    return (a.system_acts == b.system_acts and a.form_names == b.form_names
            and a.mask.shape == b.mask.shape and bool(np.array_equal(a.mask, b.mask))
            and [(f.label, f.domain) for f in a.model.fields] == [(f.label, f.domain) for f in b.model.fields])


# ------------------------------------------------------------------ the whole evaluation
def evaluate(games: list[tuple[dict[str, str], CompiledGame]], base: CompiledGame, contenders: list[Contender],
             seeds: list[int], dialogues: int, max_turns: int, backend: str = "compiled", jobs: int = 1,
             progress: Callable[[], None] | None = None) -> list[dict]:
    """One cell per (values, game): every contender × seed run on it, then summarised."""
    tasks = [(k, c, s) for k in range(len(games)) for c in contenders for s in seeds]
    runs: dict[tuple[int, str, int], Run] = {}
    tables = {c.label: c.agent.table(base) for c in contenders if c.agent is not None and c.tables is None}

    def one(task) -> Run:
        k, c, s = task
        if games[k][1].children or c.baseline is not None:  # sessions, or a game's baseline: the interpreter
            return run_sessions(games[k][1], c, s, dialogues, max_turns)
        return run_fixed(games[k][1], base, c, s, dialogues, max_turns, backend, tables.get(c.label))

    threaded = (jobs > 1 and backend == "compiled" and all(_kernel_runs(g) for _, g in games)
                and all(c.baseline is None for c in contenders))
    if threaded:  # the kernel releases the GIL: its runs share the cores as threads
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(min(jobs, len(tasks))) as pool:
            for task, run in zip(tasks, pool.map(one, tasks)):
                runs[(task[0], task[1].label, task[2])] = run
                if progress:
                    progress()
    else:
        for task in tasks:
            runs[(task[0], task[1].label, task[2])] = one(task)
            if progress:
                progress()
    cells = []
    for k, (values, _) in enumerate(games):
        mine = {(label, s): r for (j, label, s), r in runs.items() if j == k}
        cells.append({"values": values, **summarise(mine, contenders, seeds)})  # no times: the same bytes per seed
    return cells


def _kernel_runs(game: CompiledGame) -> bool:
    from rdsl.runtime.native import kernel_for

    return kernel_for(game)[0] is not None


# ------------------------------------------------------------------ files
def document(game: CompiledGame, contenders: list[Contender], sets, cells: list[dict], seeds: list[int],
             dialogues: int, max_turns: int) -> dict:
    return {
        "format": FORMAT, "version": VERSION, "game": game.name, "source_hash": game.source_hash,
        "dialogues": dialogues, "max_turns": max_turns, "seeds": len(seeds), "seed_list": seeds,
        "contenders": [{"label": c.label, "policy": c.policy, "channels": c.channels, "trained": c.trained,
                        **({"baseline": c.baseline} if c.baseline is not None else {})} for c in contenders],
        "set": {name: values for name, values in sets}, "cells": cells,
    }


def results_csv(doc: dict) -> bytes:
    """One row per (cell, contender, seed)."""
    names = list(doc["set"])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*names, "policy", "channels", "seed", "mean_reward", "goal_rate", "mean_turns"])
    channels = {c["label"]: c["channels"] for c in doc["contenders"]}
    for cell in doc["cells"]:
        for label, res in cell["results"].items():
            for row in res["seeds"]:
                w.writerow([*(cell["values"][n] for n in names), label, channels[label], row["seed"],
                            repr(row["reward"]), repr(row["goal_rate"]), repr(row["turns"])])
    return buf.getvalue().encode()


def plot(doc: dict, path: Path) -> bool:
    """robustness.png: each policy's mean reward (95% CI) against the first --set with several values."""
    varied = [n for n, v in doc["set"].items() if len(v) > 1]
    if not varied:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x_name, others = varied[0], varied[1:]
    xs = doc["set"][x_name]
    numeric = all(_is_number(v) for v in xs)
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    for combo in itertools.product(*(doc["set"][n] for n in others)):
        fixed = dict(zip(others, combo))
        cells = [c for c in doc["cells"] if all(c["values"][n] == v for n, v in fixed.items())]
        for con in doc["contenders"]:
            label = con["label"]
            mean = [c["results"][label]["reward"]["mean"] for c in cells]
            lo = [c["results"][label]["reward"]["ci95"][0] for c in cells]
            hi = [c["results"][label]["reward"]["ci95"][1] for c in cells]
            x = [float(v) for v in xs] if numeric else list(range(len(xs)))
            name = label + "".join(f", {n} = {v}" for n, v in fixed.items())
            line, = ax.plot(x, mean, marker="o", label=name)
            ax.fill_between(x, lo, hi, alpha=0.18, color=line.get_color())
    if not numeric:
        ax.set_xticks(range(len(xs)), xs)
    ax.set_xlabel(x_name)
    ax.set_ylabel(f"mean reward per dialogue (95% CI over {doc['seeds']} seeds)")
    ax.set_title(f"{doc['game']}: {doc['dialogues']:,} dialogues per policy and seed", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    _atomic_write(path, buf.getvalue())
    return True


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def write_outputs(out: Path, doc: dict) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    (out / "robustness.png").unlink(missing_ok=True)  # an earlier evaluation's plot must not pass for this one's
    _atomic_write(out / "evaluation.csv", results_csv(doc))
    paths = [out / "evaluation.json", out / "evaluation.csv"]
    if plot(doc, out / "robustness.png"):
        paths.append(out / "robustness.png")
    # evaluation.json last, with the hashes of the others: a reader tells one evaluation's set from a mix
    doc["files"] = file_hashes(out, [p.name for p in paths[1:]])  # in the caller's doc too: --json prints it
    text = json.dumps(doc, indent=2, sort_keys=True, allow_nan=False)
    _atomic_write(out / "evaluation.json", (text + "\n").encode())
    return paths


# ------------------------------------------------------------------ text
def _fmt(x: dict, digits: int = 1, signed: bool = False) -> str:
    m, (lo, hi) = x["mean"], x["ci95"]
    s = "+" if signed else ""
    return f"{m:{s}.{digits}f} [{lo:{s}.{digits}f}, {hi:{s}.{digits}f}]"


def table_text(doc: dict) -> str:
    lines = []
    n_con = len(doc["contenders"])
    lines.append(f"{doc['game']}: {n_con} polic{'ies' if n_con != 1 else 'y'} × {doc['seeds']} seeds × "
                 f"{doc['dialogues']:,} dialogues, no learning, no exploration (95% CIs over seeds)")
    width = max(len(c["label"]) for c in doc["contenders"])
    width = max(width, *(len(k) for cell in doc["cells"] for k in cell["differences"]), 6)
    for cell in doc["cells"]:
        if cell["values"]:
            lines.append("")
            lines.append(", ".join(f"{k} = {v}" for k, v in cell["values"].items()))
        lines.append(f"  {'policy':{width}}  {'beliefs':10} {'mean reward':24} {'goal rate':20} turns")
        chans = {c["label"]: c["channels"] for c in doc["contenders"]}
        for label, res in cell["results"].items():
            lines.append(f"  {label:{width}}  {chans[label]:10} {_fmt(res['reward']):24} "
                         f"{_fmt(res['goal_rate'], 3):20} {_fmt(res['turns'])}")
        for name, d in cell["differences"].items():
            lines.append(f"  {name:{width}}  {'paired':10} {_fmt(d['reward'], 1, True):24} "
                         f"{_fmt(d['goal_rate'], 3, True):20} {_fmt(d['turns'], 1, True)}")
    varied = [n for n, v in doc["set"].items() if len(v) > 1]
    if varied:
        lines.append("")
        lines.append("mean reward by " + ", ".join(varied))
        labels = [c["label"] for c in doc["contenders"]]
        widths = [max(len(n), 6) for n in varied]
        head = "  " + "  ".join(f"{n:>{w}}" for n, w in zip(varied, widths)) + "".join(f"  {lab:>24}" for lab in labels)
        lines.append(head)
        for cell in doc["cells"]:
            row = "  " + "  ".join(f"{cell['values'][n]:>{w}}" for n, w in zip(varied, widths))
            row += "".join(f"  {_fmt(cell['results'][lab]['reward']):>24}" for lab in labels)
            lines.append(row)
    return "\n".join(lines)


# ------------------------------------------------------------------ the command
def run(args) -> int:
    try:
        return _run(args)
    except EvaluationError as e:
        print(f"rdsl: {e}", file=sys.stderr)
        return e.code


def contenders_of(args, game: CompiledGame) -> list[Contender]:
    from rdsl.runtime.train import PolicyError, load_policy

    out: list[Contender] = []
    for spec in args.policy:
        label, sep, path = spec.partition("=")
        if not sep or not label or "/" in label or label.endswith(".npz"):
            label, path = "", spec
        if game.children:
            out.append(_hierarchy_contender(label or _label(Path(path)), path, game, args))
            continue
        try:
            agent, meta = load_policy(Path(path), game, same_structure=True)
        except PolicyError as e:
            raise EvaluationError(str(e), EXIT_ERROR) from None
        label = label or _label(Path(path))
        channels = args.channels or str(meta.get("channels", "joint"))
        trained = {"seed": meta.get("seed"), "channels": meta.get("channels"),
                   "dialogues": (meta.get("settings") or {}).get("dialogues"),
                   "same_text": meta.get("source_hash") == game.source_hash}
        out.append(Contender(label, agent, channels, path, trained))
    if args.random:
        out.append(Contender("random", None, args.channels or "joint", tables={} if game.children else None))
    if getattr(args, "baseline", None):
        out.append(_baseline_contender(args.baseline, game, args, out))
    labels = [c.label for c in out]
    for c in out:
        if labels.count(c.label) > 1:
            raise EvaluationError(f"--policy: two policies are labelled {c.label!r}; label them: "
                                  f"--policy NAME={c.policy or 'P'}")
    return out


def _hierarchy_contender(label: str, path: str, game: CompiledGame, args) -> Contender:
    """A hierarchy's policy (version 2): every agent greedy with its values."""
    from rdsl.runtime.train import PolicyError

    try:
        tables, meta = policy_tables(Path(path), game)
    except PolicyError as e:
        raise EvaluationError(str(e), EXIT_ERROR) from None
    trained = {"seed": meta.get("seed"), "channels": meta.get("channels"),
               "dialogues": (meta.get("settings") or {}).get("dialogues"), "same_text": True,
               "mode": meta.get("mode")}
    return Contender(label, None, args.channels or str(meta.get("channels", "joint")), path, trained, tables)


def _baseline_contender(name: str, game: CompiledGame, args, others: list[Contender]) -> Contender:
    """The root on its baseline NAME; a hierarchy's sub-games greedy with the first --policy's values, else
    random."""
    names = [b.name for b in game.program.baselines]
    if name not in names:
        have = f"its baselines are {', '.join(names)}" if names else "it declares none"
        raise EvaluationError(f"--baseline {name}: {game.name} has no such baseline ({have})")
    policy = next((c for c in others if c.tables), None)
    tables = {k: v for k, v in (policy.tables or {}).items() if k != game.name} if policy is not None else {}
    return Contender(f"baseline {name}", None, args.channels or "joint", None,
                     {"baseline": name, "sub-games": policy.label if policy is not None and game.children else None},
                     tables, name)


def _label(path: Path) -> str:
    """A policy's name in tables: its folder's name for a policy.npz, else the file's stem."""
    return path.parent.name or path.stem if path.name == "policy.npz" else path.stem


def _run(args) -> int:
    from rdsl.runtime.command import channels_ok, game_of, prepare_backend, progress

    if not args.policy and not args.random and not getattr(args, "baseline", None):
        raise EvaluationError("give one or more --policy P, or --random, or --baseline NAME")
    sets = parse_sets(args.sets)
    game = game_of(args)
    if game is None:
        return EXIT_ERROR
    if sets and game.children:
        from rdsl.runtime.command import hierarchy_refusal

        raise EvaluationError(str(hierarchy_refusal(game, "--set", "evaluate it without --set, or give a "
                                                                   "sub-game's own file with --set")))
    contenders = contenders_of(args, game)
    for c in contenders:
        if not channels_ok(game, c.channels, "--channels" if args.channels else f"--policy {c.label}"):
            return EXIT_USAGE
    games = variants(args, game, sets)
    if games is None:
        return EXIT_ERROR
    max_turns = args.max_turns or Settings.from_game(game).max_turns
    for _, g in games:  # refused before any dialogue starts (a usage error)
        check_max_turns(g, max_turns)
    seeds = list(range(args.seeds))
    jobs = args.jobs or os.cpu_count() or 1
    for _, g in games:
        prepare_backend(g, args.backend, args.json)
    started = time.perf_counter()
    total = len(games) * len(contenders) * len(seeds)
    with progress(total, "runs", not args.json) as advance:
        cells = evaluate(games, game, contenders, seeds, args.dialogues, max_turns, args.backend, jobs,
                         progress=lambda: advance())
    seconds = time.perf_counter() - started
    doc = document(game, contenders, sets, cells, seeds, args.dialogues, max_turns)
    paths: list[Path] = []
    if args.out:
        try:
            paths = write_outputs(Path(args.out), doc)
        except OSError as e:
            print(f"rdsl: cannot write {args.out}: {e.strerror or e}", file=sys.stderr)
            return EXIT_ERROR
    if args.json:
        print(json.dumps(doc, indent=2, sort_keys=True, allow_nan=False))
    else:
        print(table_text(doc))
        runs = total * args.dialogues
        ran = "compiled" if args.backend == "compiled" and not game.children and _kernel_runs(game) else "interp"
        print(f"{runs:,} {'sessions' if game.children else 'dialogues'} in {seconds:.1f} s, {ran} backend"
              + (" (the baseline on the interpreter)" if ran == "compiled" and args.baseline else ""))
        if paths:
            print("wrote " + ", ".join(str(p) for p in paths))
    return EXIT_OK


def variants(args, game: CompiledGame, sets) -> list[tuple[dict[str, str], CompiledGame]] | None:
    """The game of each cell: compiled with the cell's --set values (the game itself with none)."""
    from rdsl.compiler.compile import compile_with
    from rdsl.compiler.parameters import ParameterError
    from rdsl.diagnostics import RdslError
    from rdsl.runtime.command import print_diagnostics

    out = []
    for values in cells_of(sets):
        if not values:
            out.append((values, game))
            continue
        try:
            variant, _, _ = compile_with(args.file, list(values.items()), budget=_budget(args),
                                         unbind=tuple(getattr(args, "unbind", ()) or ()),
                                         import_path=tuple(args.import_path or ()))
        except ParameterError as e:
            raise EvaluationError(f"--set: {e}") from None
        except RdslError as e:
            said = ", ".join(f"{k}={v}" for k, v in values.items())
            print(f"rdsl: --set {said} makes the game wrong:", file=sys.stderr)
            print_diagnostics(e.diagnostics, getattr(e, "sources", None))
            return None
        if not same_states(game, variant):
            said = ", ".join(f"{k}={v}" for k, v in values.items())
            raise EvaluationError(f"--set {said} changes the game's states or acts: a policy of the game as "
                                  "written does not apply to it; train one on the changed game")
        out.append((values, variant))
    return out


def _budget(args) -> int:
    from rdsl.compiler.compile import DEFAULT_STATE_BUDGET

    return getattr(args, "max_states", None) or DEFAULT_STATE_BUDGET
