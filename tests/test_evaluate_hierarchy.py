"""`rdsl evaluate` on a game with sub-games (docs/design/hierarchy.md, section 4.5): a policy of version 2 makes every
agent greedy, --random every agent random, --baseline NAME puts the root on its baseline with the sub-games greedy
from the first --policy (else random); on the evaluation streams, paired by seed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rdsl.cli import main
from rdsl.compiler.compile import compile_file

from runtime_helpers import ROOT

F_ROOT = ROOT / "tests" / "fixtures" / "hierarchy_faces" / "f_root.rdl"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("h_train")
    assert main(["train", str(F_ROOT), "--dialogues", "300", "--seed", "1", "--out", str(out), "--json"]) == 0
    return out / "policy.npz"


def greedy_sessions(game, tables: dict, seed: int, sessions: int, baseline: str | None = None) -> list[float]:
    """The sessions by hand: each game's first best allowed act from its table (its first allowed act in a state
    without values), the root's baseline where asked, on the evaluation streams of `seed`."""
    from rdsl.runtime.evaluation import eval_streams
    from rdsl.runtime.hierarchy import Decision, HierarchyEnv

    session = HierarchyEnv(game)
    rows = {label: dict(zip(states.tolist(), q)) for label, (states, q) in tables.items()}
    env_draws, _ = eval_streams(seed)
    session.reset(env_draws)
    totals = []
    for _ in range(sessions):
        events = session.session()
        event = next(events)
        while True:
            answer = None
            if isinstance(event, Decision):
                env, label = session.envs[event.node], session.nodes[event.node].label
                allowed = np.flatnonzero(env.mask)
                if event.node == 0 and baseline is not None:
                    answer = env.baseline([b.name for b in game.program.baselines].index(baseline))
                elif event.state in rows.get(label, {}):
                    values = rows[label][event.state][allowed]
                    answer = int(allowed[int(np.argmax(values))])
                else:
                    answer = int(allowed[0])
            try:
                event = events.send(answer)
            except StopIteration as stop:
                totals.append(stop.value.total)
                break
    return totals


def test_a_hierarchys_policy_random_and_baseline(trained, tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["evaluate", str(F_ROOT), "--policy", f"mine={trained}", "--random", "--baseline", "order",
                 "--seeds", "2", "--dialogues", "40", "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [c["label"] for c in doc["contenders"]] == ["mine", "random", "baseline order"]
    assert doc["contenders"][2]["baseline"] == "order"
    (cell,) = doc["cells"]
    game = compile_file(F_ROOT)[0]
    from rdsl.runtime.evaluation import policy_tables

    tables, meta = policy_tables(trained, game)
    assert set(tables) == {"f_root", "quick"} and meta["version"] == 2
    children = {k: v for k, v in tables.items() if k != "f_root"}
    for seed in (0, 1):
        mine = greedy_sessions(game, tables, seed, 40)
        base = greedy_sessions(game, children, seed, 40, baseline="order")
        assert cell["results"]["mine"]["seeds"][seed]["reward"] == pytest.approx(np.mean(mine))
        assert cell["results"]["baseline order"]["seeds"][seed]["reward"] == pytest.approx(np.mean(base))
    # the baseline plays once and closes: two root turns, and the child's dialogue in between
    assert cell["results"]["baseline order"]["goal_rate"]["mean"] == 1.0
    random = cell["results"]["random"]["reward"]["mean"]
    assert random != cell["results"]["mine"]["reward"]["mean"]
    assert (out / "evaluation.json").is_file()
    assert main(["report", str(out)]) == 0
    assert "(the game&#39;s baseline order)" in (out / "report.html").read_text()


def test_evaluate_refuses_what_does_not_apply(trained, capsys):
    assert main(["evaluate", str(F_ROOT), "--baseline", "nope"]) == 2
    assert "--baseline nope: f_root has no such baseline (its baselines are order)" in capsys.readouterr().err
    arm = ROOT / "games" / "arm_imitation.rdl"
    assert main(["evaluate", str(arm), "--policy", str(trained), "--dialogues", "5", "--seeds", "1"]) == 1
    assert "policy" in capsys.readouterr().err


def test_the_report_of_a_hierarchys_training_run(trained):
    """rdsl report on a hierarchy's rdsl train folder: its agents, each with its dialogues (the sub-game's are its
    invocations), their mean reward and turns, and its learned states, as summary.json gives them."""
    folder = trained.parent
    summary = json.loads((folder / "summary.json").read_text())
    assert main(["report", str(folder)]) == 0
    page = (folder / "report.html").read_text()
    assert "Agents (hsmq)" in page
    for label, a in summary["agents"].items():
        cells = [label, f"{a['episodes']:,}", f"{a['mean_reward']:.2f}", f"{a['learned_states']:,}"]
        assert all(f"<td>{c}</td>" in page or f'<td class="num">{c}</td>' in page for c in cells), (label, cells)
