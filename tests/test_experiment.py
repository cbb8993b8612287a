"""`rdsl experiment`: the same results whatever --jobs, the JSON shape, the files."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from runtime_helpers import ARM, ROOT

ARGS = ["--dialogues", "200", "--seeds", "2", "--window", "50", "--json"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("experiment")
    out = {}
    for name, jobs in (("A", 1), ("B", 2)):
        p = subprocess.run([sys.executable, "-m", "rdsl.cli", "experiment", str(ARM), *ARGS, "--jobs", str(jobs),
                            "--out", str(base / name)], capture_output=True, text=True, cwd=ROOT, timeout=300)
        out[name] = (base / name, p)
    return out


def test_experiment_succeeds_quietly(runs):
    for d, p in runs.values():
        assert p.returncode == 0, p.stderr
        assert p.stderr == ""  # no progress bar with --json


def test_results_identical_across_jobs(runs):
    (a, _), (b, _) = runs["A"], runs["B"]
    for name in ("results.json", "results.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert json.loads(runs["A"][1].stdout) == json.loads(runs["B"][1].stdout)


def test_json_shape(runs):
    d, p = runs["A"]
    doc = json.loads(p.stdout)
    assert doc == json.loads((d / "results.json").read_text())
    assert (doc["dialogues"], doc["seeds"], doc["window"]) == (200, 2, 50)
    assert doc["warnings"] == []  # two windows of 50 in 200 dialogues neither overlap nor are cut
    assert set(doc["conditions"]) == {"joint", "speech", "gesture"}
    for c, info in doc["conditions"].items():
        for key in ("first_mean", "last_mean"):
            assert isinstance(info[key], float)
        low, high = info["last_ci95"]
        assert low <= info["last_mean"] <= high
        seeds = info["seeds"]
        assert [s["seed"] for s in seeds] == [0, 1]
        assert info["last_mean"] == pytest.approx(sum(s["last_mean"] for s in seeds) / 2)
        assert info["first_mean"] == pytest.approx(sum(s["first_mean"] for s in seeds) / 2)
    # the conditions differ: the channels do change what is learned
    lasts = {c: tuple(s["last_mean"] for s in info["seeds"]) for c, info in doc["conditions"].items()}
    assert len(set(lasts.values())) == 3
    diffs = doc["differences"]
    j, s = doc["conditions"]["joint"], doc["conditions"]["speech"]
    assert diffs["joint_minus_speech"]["mean"] == pytest.approx(j["last_mean"] - s["last_mean"])
    assert diffs["joint_last_minus_first"]["mean"] == pytest.approx(j["last_mean"] - j["first_mean"])
    # beside each, the figure the game's `reference` block gives for that pair (games/arm_imitation.rdl)
    from runtime_helpers import game

    (paper,) = game("arm").references
    assert doc["references"] == [{"name": "paper", "source": paper.source}]
    figures = {(f.minuend, f.subtrahend, f.windows): f for f in paper.figures}
    for d in diffs.values():
        (ref,) = d["references"]
        f = figures[(*d["conditions"], tuple(d["windows"]))]
        assert ref == {"name": "paper", "source": paper.source, "figure": f.figure, "note": f.note}
    assert sorted(r["figure"] for d in diffs.values() for r in d["references"]) == [9.4, 10.0, 13.0]


def test_windows_that_cannot_show_the_change_are_warned_of():
    """A window as long as the run is cut to it, and 'last − first' is 0 by construction; longer than half
    the run, the two windows overlap. Both are said (results.json's `warnings`); a window of half is not."""
    import numpy as np

    from rdsl.runtime import experiment as X

    rewards = np.arange(10.0)
    raw = {X.Task("joint", s): (rewards + s, np.ones(10)) for s in (0, 1)}
    cut = X.analyse(raw, 1000, 10, [0, 1], ("joint",))
    assert cut["window"] == 10 and cut["differences"]["joint_last_minus_first"]["mean"] == 0
    (warning,) = cut["warnings"]
    assert "cut to the 10 trained" in warning and "give --window 5 or less" in warning
    (warning,) = X.analyse(raw, 6, 10, [0, 1], ("joint",))["warnings"]
    assert "overlap in the 10 trained (they share 2)" in warning
    half = X.analyse(raw, 5, 10, [0, 1], ("joint",))
    assert half["warnings"] == [] and half["differences"]["joint_last_minus_first"]["mean"] == 5  # 7 - 2


def test_a_cut_window_is_warned_of_on_stderr(tmp_path):
    p = subprocess.run([sys.executable, "-m", "rdsl.cli", "experiment", str(ROOT / "tests/games/colour_check.rdl"),
                        "--dialogues", "20", "--seeds", "1", "--conditions", "joint", "--backend", "interp", "--json",
                        "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr
    (warning,) = json.loads(p.stdout)["warnings"]
    assert p.stderr == f"rdsl: warning: {warning}\n" and "window of 1,000 dialogues is cut to the 20" in warning


def test_csv_rows(runs):
    d, _ = runs["A"]
    lines = (d / "results.csv").read_text().splitlines()
    assert lines[0] == "condition,seed,first_mean,last_mean,learning_speed"
    assert sorted((x.split(",")[0], x.split(",")[1]) for x in lines[1:]) == sorted(
        (c, str(s)) for c in ("joint", "speech", "gesture") for s in (0, 1))
    doc = json.loads((d / "results.json").read_text())
    speeds = {(c, s["seed"]): s["learning_speed"] for c, info in doc["conditions"].items() for s in info["seeds"]}
    assert {(x.split(",")[0], int(x.split(",")[1])): int(x.split(",")[4]) for x in lines[1:]} == speeds


def test_learning_curves_png(runs):
    for d, _ in runs.values():
        png = (d / "learning_curves.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 1000


def test_experiment_matches_single_training_runs(runs):
    """Each (condition, seed) of the experiment is exactly `train` with that seed and channels."""
    from rdsl.runtime.agent import Settings
    from rdsl.runtime.train import train

    from runtime_helpers import game

    g = game("arm")
    doc = json.loads(runs["B"][1].stdout)
    r = train(g, Settings.from_game(g, dialogues=200), seed=1, channels="gesture")
    first, last = r.window_means(50)
    seed1 = doc["conditions"]["gesture"]["seeds"][1]
    assert (seed1["first_mean"], seed1["last_mean"]) == (first, last)
