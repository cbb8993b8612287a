"""The experiment's faces for a game with sub-games (docs/design/hierarchy.md, sections 4.4, 4.5 and R8, R9):
the conditions of a hierarchy (joint, each root channel alone, flat, fixed), a flat agent over the budget not
run, the learning agents' states, the learning speed of every experiment, and the commands that refuse a
hierarchy (sweep, fit, serve, evaluate --set, a live Session) with a message and no traceback."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rdsl.cli import main
from rdsl.compiler.compile import compile_file
from rdsl.runtime import experiment as X

from runtime_helpers import ROOT

FOLDER = ROOT / "tests" / "fixtures" / "hierarchy_faces"
F_ROOT = FOLDER / "f_root.rdl"


@pytest.fixture(scope="module")
def root():
    return compile_file(F_ROOT)[0]


@pytest.fixture(scope="module")
def single():
    return compile_file(ROOT / "tests" / "games" / "colour_check.rdl")[0]


# ------------------------------------------------------------------ conditions
def test_a_hierarchys_default_conditions(root, single):
    """joint, each of the root's channels alone (its beliefs without the sub-games' results), flat, fixed."""
    assert X.default_conditions(root) == ("joint", "gaze", "flat", "fixed")
    assert X.default_conditions(single) == ("joint",)  # a single game's are as they were


def test_no_baseline_no_fixed(tmp_path, root):
    text = F_ROOT.read_text(encoding="utf-8")
    (tmp_path / "f_child.rdl").write_text((FOLDER / "f_child.rdl").read_text(encoding="utf-8"), encoding="utf-8")
    (tmp_path / "r.rdl").write_text(text[:text.index("baseline order")], encoding="utf-8")
    bare = compile_file(tmp_path / "r.rdl")[0]
    assert X.default_conditions(bare) == ("joint", "gaze", "flat")
    assert "declares no baseline" in X.condition_problem(bare, "fixed")


def test_sub_games_are_sources_of_the_roots_beliefs(root, single):
    for ok in ("joint", "gaze", "quick", "gaze,quick", "flat", "fixed"):
        assert X.condition_problem(root, ok) is None, ok
    assert "unknown channel 'speech'" in X.condition_problem(root, "speech")
    assert "sub-games quick" in X.condition_problem(root, "speech") and "flat, fixed" in X.condition_problem(root, "x")
    assert "no such baseline (it has order)" in X.condition_problem(root, "fixed", "other")
    assert X.condition_problem(single, "flat") is not None  # a single game has no flat or fixed condition


def test_what_each_condition_trains(root, single):
    assert X.task_condition(root, "fixed") == "baseline:order"
    assert X.task_condition(root, "fixed", "order") == "baseline:order"
    assert [X.train_options(root, X.task_condition(root, c)) for c in ("joint", "quick", "flat", "fixed")] == [
        {"channels": "joint", "mode": "hsmq"}, {"channels": "quick", "mode": "hsmq"},
        {"channels": "joint", "mode": "flat"}, {"channels": "joint", "mode": "fixed", "baseline": "order"}]
    assert X.train_options(single, "flat") == {"channels": "flat"}  # a channel's name there, never a mode


def test_the_learning_agents_states(root, single):
    """Every agent learns under hsmq; under the baseline the children alone; flat: the exact flat count,
    7 root states + 6 (state, act) contexts invoking Play × the child's 3 states."""
    assert X.agent_states(root, "joint") == {"f_root": 7, "quick": 3}
    assert X.agent_states(root, "baseline:order") == {"quick": 3}
    assert X.agent_states(root, "flat") == {"flat": 7 + 6 * 3}
    assert X.agent_states(single, "joint") == {single.name: single.relational_states}


def test_a_flat_agent_over_the_budget_is_not_run(root):
    assert X.not_run(root, ("joint", "flat"), 25) == {}  # at the budget it runs
    (why,) = X.not_run(root, ("joint", "flat"), 24).values()
    assert (why["states"], why["budget"]) == (25, 24)
    assert why["why"] == ("25 relational states, over the budget of 24 (--max-states): the quick game's 3 states "
                          "repeat for each of the 6 (state, act) contexts of f_root that invoke it")
    assert X.not_run(root, ("joint", "gaze"), 1) == {}


def test_the_command_reports_a_flat_agent_it_does_not_run(tmp_path, capsys):
    out = tmp_path / "x"
    assert main(["experiment", str(F_ROOT), "--conditions", "flat", "--max-states", "24", "--seeds", "2",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "flat       not run: 25 relational states, over the budget of 24" in printed
    assert "--max-states 25 would run it" in printed
    doc = json.loads((out / "results.json").read_text())
    assert doc["not_run"]["flat"]["states"] == 25 and doc["conditions"] == {} and doc["hierarchy"] is True


@pytest.mark.parametrize("argv, said", [
    (["--conditions", "fixed", "--baseline", "nope"], "no such baseline (it has order)"),
    (["--conditions", "joint", "--baseline", "order"], "only the condition fixed of a game with sub-games"),
    (["--conditions", "speech"], "unknown channel 'speech'"),
])
def test_condition_mistakes_are_usage_errors(argv, said, tmp_path, capsys):
    assert main(["experiment", str(F_ROOT), *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rdsl: --conditions: ") and said in err and "Traceback" not in err


# ------------------------------------------------------------------ the learning speed
def test_learning_speed_by_hand():
    """The first d whose moving mean of `moving` reaches 90% of the way from the first window's mean to the last's."""
    ramp = np.concatenate([np.zeros(10), np.arange(1.0, 11.0), np.full(10, 10.0)])  # 0 … 0, 1 … 10, 10 … 10
    # windows of 10: first 0, last 10, target 9; moving mean of 2 over dialogues d-1, d: (8 + 9) / 2 < 9, (9 + 10) / 2
    assert X.learning_speed(ramp, 10, moving=2) == 20
    assert X.learning_speed(ramp, 10, moving=1) == 19  # dialogue 19 is the first of 9
    # negative rewards: from -50 to -10, 90% of the way is -14, whatever "90% of the final reward" would mean
    neg = np.concatenate([np.full(5, -50.0), np.full(5, -14.0), np.full(5, -10.0)])
    assert X.learning_speed(neg, 5, moving=1) == 6
    # a run that ends lower than it began: the way down
    down = np.concatenate([np.full(5, 8.0), np.full(5, 0.0)])
    assert X.learning_speed(down, 5, moving=1) == 6
    # flat: it is there at once, at the end of the first moving window
    assert X.learning_speed(np.full(50, 3.0), 10, moving=4) == 4
    # the moving window is cut to a short run
    assert X.learning_speed(np.arange(5.0), 2, moving=100) == 5


def test_the_experiment_analysis_carries_speeds_and_states():
    rise = np.concatenate([np.zeros(100), np.ones(300)])
    raw = {X.Task("joint", s): (rise, np.ones(400)) for s in (0, 1)}
    raw[X.Task("joint", 2)] = (np.concatenate([np.zeros(200), np.ones(200)]), np.ones(400))
    res = X.analyse(raw, 100, 400, [0, 1, 2], ("joint",), states={"joint": {"g": 5, "c": 2}})
    j = res["conditions"]["joint"]
    # the moving mean of 100 reaches 0.9 at the 90th dialogue of ones
    assert [s["learning_speed"] for s in j["seeds"]] == [190, 190, 290]
    assert j["learning_speed"]["mean"] == pytest.approx(670 / 3)
    low, high = j["learning_speed"]["ci95"]
    assert 1 <= low < 190 and 290 < high <= 400  # a t interval, clipped to the run's dialogues
    assert (j["states"], j["agent_states"]) == (7, {"g": 5, "c": 2})
    assert res["not_run"] == {}
    line = next(x for x in X.table_text(res).splitlines() if x.startswith("joint"))
    assert line.split()[-1] == "7" and "223 [" in line
    assert X.results_csv(res).decode().splitlines()[1].endswith(",190")


# ------------------------------------------------------------------ refusals (design R9)
@pytest.mark.parametrize("argv", [
    ["sweep", str(F_ROOT)],
    ["fit", str(F_ROOT), "nothing.jsonl"],
    ["serve", str(F_ROOT)],
    ["evaluate", str(F_ROOT), "--random", "--set", "user.coherence=0.5"],
])
def test_faces_that_refuse_a_hierarchy(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "does not take a game with sub-games yet (f_root invokes quick)" in err, err
    assert err.startswith("rdsl: ") and err.count("\n") == 1  # one line, no traceback


def test_a_live_session_refuses_a_hierarchy(root):
    from rdsl.runtime.session import Session, SessionError

    for game in (root, F_ROOT):
        with pytest.raises(SessionError, match=r"a live Session does not take a game with sub-games yet"):
            Session(game)


def test_the_refusal_is_for_hierarchies_only(single):
    from rdsl.runtime.command import hierarchy_refusal

    assert hierarchy_refusal(single, "rdsl sweep") is None



# ------------------------------------------------------------------ a whole experiment of a hierarchy
@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    out = tmp_path_factory.mktemp("h_experiment")
    assert main(["experiment", str(F_ROOT), "--dialogues", "200", "--seeds", "2", "--window", "50", "--jobs", "1",
                 "--backend", "interp", "--out", str(out)]) == 0
    return out, json.loads((out / "results.json").read_text())


def test_a_hierarchys_experiment(experiment):
    """Every condition of a hierarchy runs from one command: the agents' states and facts, the learning speed,
    the differences to joint, and the report's tables."""
    out, doc = experiment
    assert doc["condition_list"] == ["joint", "gaze", "flat", "fixed"] and doc["hierarchy"] is True
    c = doc["conditions"]
    assert {k: c[k]["states"] for k in c} == {"joint": 10, "gaze": 10, "flat": 25, "fixed": 3}
    assert set(c["joint"]["agents"]) == {"f_root", "quick"} and set(c["flat"]["agents"]) == {"flat"}
    assert c["fixed"]["agents"]["f_root"]["learned_states"] == 0  # the baseline learns nothing
    # under the baseline the root plays once and closes: its two turns, and one invocation of the child
    fixed = c["fixed"]["agents"]
    assert (fixed["f_root"]["turns_per_session"], fixed["quick"]["dialogues_per_session"]) == (2.0, 1.0)
    for info in c.values():  # each session's turns are its agents' turns
        assert info["mean_turns"] == pytest.approx(sum(a["turns_per_session"] for a in info["agents"].values()))
        assert all(1 <= s["learning_speed"] <= 200 for s in info["seeds"])
    # joint and gaze differ only in the root's beliefs: the same agents and the same space, not the same runs
    assert c["joint"]["seeds"] != c["gaze"]["seeds"]
    assert set(doc["differences"]) >= {"joint_minus_gaze", "joint_minus_flat", "joint_minus_fixed"}
    assert main(["report", str(out)]) == 0
    page = (out / "report.html").read_text()
    assert "The agents (means over seeds)" in page and "sessions to 90%" in page
    # the sub-game's own usage (its acts per form over the last window of sessions), beside the root's
    assert "policy_usage.quick.npz" in doc["files"] and "Learned policy — quick, joint." in page
    with np.load(out / "policy_usage.quick.npz") as z:
        assert z["acts"].shape == (8, 3, 3)  # 4 conditions × 2 seeds, the child's forms × its acts
        meta = json.loads(str(z["meta"]))
    assert [r["condition"] for r in meta["runs"]][::2] == ["joint", "gaze", "flat", "fixed"]
