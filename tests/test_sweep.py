"""`rdsl sweep` (local and Ray backends) and failed tasks in `rdsl sweep` and `rdsl experiment`.

tests/games/one_eye.rdl fails at run time in the `voice` condition only (its belief is fed by the
hand channel alone, and a rule reads the belief's first slot): that is how a worker crashes here,
with no test hook in the runtime.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import pytest

from runtime_helpers import GAMES, ROOT

GAME = GAMES / "one_eye.rdl"
GRID = ["--grid", "alpha=0.05,0.5", "--grid", "gamma=0.5,0.99"]
TINY = [*GRID, "--seeds", "2", "--conditions", "joint", "--dialogues", "100", "--window", "20"]
ENV = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")


def rdsl(*args, env=None, timeout=120):
    return subprocess.run([sys.executable, "-m", "rdsl.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout, env=env or ENV)


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    base = tmp_path_factory.mktemp("sweep")
    runs = {}
    for jobs in (1, 2):
        out = base / f"jobs{jobs}"
        runs[jobs] = (out, rdsl("sweep", GAME, *TINY, "--jobs", jobs, "--out", out, "--json"))
    return runs


def test_local_sweep_succeeds(local):
    for out, p in local.values():
        assert p.returncode == 0, p.stderr
        assert p.stderr == ""


def test_results_shape(local):
    out, p = local[1]
    doc = json.loads(p.stdout)
    assert doc == json.loads((out / "results.json").read_text())
    assert doc["complete"] is True and doc["failures"] == [] and (doc["tasks"], doc["finished"]) == (8, 8)
    assert doc["grid"] == {"alpha": [0.05, 0.5], "gamma": [0.5, 0.99]}
    assert (doc["dialogues"], doc["window"], doc["seed_list"], doc["conditions"]) == (100, 20, [0, 1], ["joint"])
    rows = doc["results"]
    assert [r["combination"] for r in rows] == [{"alpha": a, "gamma": g} for a in (0.05, 0.5) for g in (0.5, 0.99)]
    for r in rows:
        assert r["condition"] == "joint" and (r["seeds_done"], r["seeds_failed"]) == (2, 0)
        assert [s["seed"] for s in r["seeds"]] == [0, 1]
        assert r["last_mean"] == pytest.approx(sum(s["last_mean"] for s in r["seeds"]) / 2)
        assert r["last_ci95"][0] <= r["last_mean"] <= r["last_ci95"][1]
        assert len(r["curve"]) == 100 // 20
    assert sorted(r["rank"] for r in rows) == [1, 2, 3, 4]
    by_rank = sorted(rows, key=lambda r: r["rank"])
    assert [r["last_mean"] for r in by_rank] == sorted((r["last_mean"] for r in rows), reverse=True)
    # the grid does change what is learned
    assert len({tuple(s["last_mean"] for s in r["seeds"]) for r in rows}) > 1
    csv = (out / "results.csv").read_text().splitlines()
    assert csv[0].startswith("rank,alpha,gamma,condition,seeds_done,seeds_failed,first_mean")
    assert len(csv) == 5


def test_each_task_is_exactly_train_with_its_settings(local):
    from dataclasses import replace

    from rdsl.runtime.agent import Settings
    from rdsl.runtime.train import train

    from runtime_helpers import game

    g = game("one_eye")
    doc = json.loads(local[2][1].stdout)
    row = doc["results"][3]  # alpha 0.5, gamma 0.99
    r = train(g, replace(Settings.from_game(g, dialogues=100), alpha=0.5, gamma=0.99), seed=1, channels="joint")
    assert (row["seeds"][1]["first_mean"], row["seeds"][1]["last_mean"]) == r.window_means(20)


def test_runs_jsonl_has_one_line_per_task(local):
    for out, _ in local.values():
        lines = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
        assert sorted(x["task"] for x in lines) == list(range(8))
        assert all(x["ok"] and x["condition"] == "joint" and set(x["combination"]) == {"alpha", "gamma"} for x in lines)


def test_results_do_not_depend_on_jobs(local):
    (a, pa), (b, pb) = local[1], local[2]
    for name in ("results.json", "results.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert pa.stdout == pb.stdout


def test_ray_backend_without_ray_says_how_to_install_it(tmp_path):
    (tmp_path / "ray.py").write_text("raise ImportError('no ray here')\n")
    env = dict(ENV, PYTHONPATH=f"{tmp_path}{os.pathsep}{ENV.get('PYTHONPATH', '')}")
    p = rdsl("sweep", GAME, *TINY, "--runner", "ray", "--out", tmp_path / "out", env=env)
    assert p.returncode == 1
    assert "pip install 'rdsl[ray]'" in p.stderr and "Traceback" not in p.stderr


def test_unknown_setting_is_a_usage_error_naming_the_valid_ones(tmp_path):
    p = rdsl("sweep", GAME, "--grid", "alhpa=0.1,0.2", "--out", tmp_path)
    assert p.returncode == 2
    assert "'alhpa' is not a learning setting" in p.stderr
    for name in ("alpha", "alpha_decay", "gamma", "epsilon", "epsilon_decay", "epsilon_min", "dialogues", "max_turns"):
        assert name in p.stderr
    for bad in (["--grid", "alpha"], ["--grid", "alpha=0.1,x"], ["--grid", "alpha=0.1", "--grid", "alpha=0.2"],
                ["--grid", "dialogues=10", "--dialogues", "10"]):
        p = rdsl("sweep", GAME, *bad, "--out", tmp_path)
        assert p.returncode == 2 and "Traceback" not in p.stderr, (bad, p.stderr)


def test_a_failed_task_is_reported_with_its_settings_and_the_others_kept(tmp_path):
    (tmp_path / "results.json").write_text('{"complete": true}')  # a stale file from an earlier run
    p = rdsl("sweep", GAME, "--grid", "alpha=0.05,0.5", "--seeds", "2", "--conditions", "joint,voice",
             "--dialogues", "100", "--window", "20", "--jobs", "2", "--out", tmp_path)
    assert p.returncode == 1
    assert "Traceback" not in p.stderr
    message = "the game did something impossible at run time: index 0 outside a sequence of length 0"
    for a in (0.05, 0.5):
        for s in (0, 1):
            assert f"alpha {a}, condition voice, seed {s}: {message}" in p.stderr
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["complete"] is False and (doc["tasks"], doc["finished"]) == (8, 4)
    assert sorted((f["combination"]["alpha"], f["condition"], f["seed"]) for f in doc["failures"]) == [
        (0.05, "voice", 0), (0.05, "voice", 1), (0.5, "voice", 0), (0.5, "voice", 1)]
    assert all(f["error"] == message for f in doc["failures"])
    joint = [r for r in doc["results"] if r["condition"] == "joint"]
    voice = [r for r in doc["results"] if r["condition"] == "voice"]
    assert all(r["seeds_done"] == 2 and isinstance(r["last_mean"], float) for r in joint)
    assert all(r["seeds_done"] == 0 and r["seeds_failed"] == 2 and r["last_mean"] is None for r in voice)
    lines = [json.loads(x) for x in (tmp_path / "runs.jsonl").read_text().splitlines()]
    assert sorted((x["condition"], x["ok"]) for x in lines) == [("joint", True)] * 4 + [("voice", False)] * 4
    assert "INCOMPLETE: 4 of 8 tasks finished" in p.stdout
    csv = (tmp_path / "results.csv").read_text().splitlines()
    assert sum(",voice,0,2," in row for row in csv) == 2


def test_experiment_reports_a_failed_task_and_keeps_the_others(tmp_path):
    (tmp_path / "results.json").write_text('{"complete": true}')
    p = rdsl("experiment", GAME, "--conditions", "joint,voice,hand", "--seeds", "2", "--dialogues", "100",
             "--window", "20", "--jobs", "2", "--out", tmp_path, "--json")
    assert p.returncode == 1
    assert "Traceback" not in p.stderr
    message = "the game did something impossible at run time: index 0 outside a sequence of length 0"
    for s in (0, 1):
        assert f"condition voice, seed {s}: {message}" in p.stderr
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc == json.loads(p.stdout)
    assert doc["complete"] is False
    assert doc["failures"] == [{"condition": "voice", "seed": s, "error": message} for s in (0, 1)]
    assert set(doc["conditions"]) == {"joint", "hand"}
    assert all([x["seed"] for x in info["seeds"]] == [0, 1] for info in doc["conditions"].values())
    rows = (tmp_path / "results.csv").read_text().splitlines()
    assert "voice,0,,," in rows and "voice,1,,," in rows  # no means and no learning speed
    assert [r.split(",")[0] for r in rows[1:]] == ["joint", "joint", "voice", "voice", "hand", "hand"]


# ------------------------------------------------------------------ --set grids
# One --grid axis × one --set axis. hand.error 0.3 is the game's own number, so its kernel is the game's
# (compiled once by the sweeps above); only 0.7 gets a kernel of its own.
SETS = ["--grid", "alpha=0.05,0.5", "--set", "channel.hand.error=0.3,0.7", "--seeds", "2", "--conditions", "joint,hand",
        "--dialogues", "100", "--window", "20"]


@pytest.fixture(scope="module")
def variants(tmp_path_factory):
    base = tmp_path_factory.mktemp("variants")
    runs = {}
    for backend, jobs in (("compiled", 2), ("interp", 2), ("interp", 1)):
        out = base / f"{backend}{jobs}"
        out.mkdir()
        (out / "heatmap_joint_minus_gone.png").write_bytes(b"stale")  # from an earlier sweep
        runs[(backend, jobs)] = (out, rdsl("sweep", GAME, *SETS, "--backend", backend, "--jobs", jobs, "--out", out,
                                           "--json"))
    return runs


def test_set_grid_results_shape(variants):
    out, p = variants[("interp", 1)]
    assert p.returncode == 0 and p.stderr == "", p.stderr
    doc = json.loads(p.stdout)
    assert doc == json.loads((out / "results.json").read_text())
    assert (doc["format"], doc["version"]) == ("rdsl-sweep", 2)
    assert doc["grid"] == {"alpha": [0.05, 0.5]} and doc["sets"] == {"channel.hand.error": ["0.3", "0.7"]}
    assert doc["axes"] == ["alpha", "channel.hand.error"]
    assert doc["parameters"]["channel.hand.error"] == {"kind": "probability", "declared": "0.3",
                                                       "what": "the error rate of channel 'hand'"}
    assert (doc["tasks"], doc["finished"], doc["complete"]) == (16, 16, True)
    # grid order: the settings, then the --set values, then the condition
    assert [(r["combination"]["alpha"], r["set"]["channel.hand.error"], r["condition"]) for r in doc["results"]] == [
        (a, e, c) for a in (0.05, 0.5) for e in ("0.3", "0.7") for c in ("joint", "hand")]
    csv = (out / "results.csv").read_text().splitlines()
    assert csv[0].startswith("rank,alpha,channel.hand.error,condition,seeds_done")
    assert csv[1].split(",")[1:4] == ["0.05", "0.3", "joint"]
    lines = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    assert sorted((x["combination"]["alpha"], x["set"]["channel.hand.error"], x["condition"], x["seed"])
                  for x in lines) == [(a, e, c, s) for a in (0.05, 0.5) for e in ("0.3", "0.7")
                                      for c in ("hand", "joint") for s in (0, 1)]
    # the game's number does change what happens: the same seeds and settings, other rewards
    by = {(r["combination"]["alpha"], r["set"]["channel.hand.error"], r["condition"]): r for r in doc["results"]}
    for a in (0.05, 0.5):
        for c in ("joint", "hand"):
            assert by[(a, "0.3", c)]["seeds"] != by[(a, "0.7", c)]["seeds"]
    # paired differences per cell (in one_eye the belief hears the hand alone: joint is hand, exactly)
    assert [(d["combination"]["alpha"], d["set"]["channel.hand.error"], d["versus"]) for d in doc["differences"]] == [
        (a, e, "hand") for a in (0.05, 0.5) for e in ("0.3", "0.7")]
    assert all(d["mean"] == 0.0 and d["seeds"] == 2 and d["excludes_zero"] is False for d in doc["differences"])


def test_set_grid_gives_the_same_bytes_for_any_jobs_and_backend(variants):
    files = ("results.json", "results.csv", "heatmap_joint_minus_hand.png")
    ref, p = variants[("interp", 1)]
    for key, (out, q) in variants.items():
        assert q.returncode == 0, (key, q.stderr)
        for name in files:
            assert (out / name).read_bytes() == (ref / name).read_bytes(), (key, name)
        assert q.stdout == p.stdout, key
        assert not (out / "heatmap_joint_minus_gone.png").exists(), "a stale heatmap was kept"
        assert sorted(x.name for x in out.iterdir()) == sorted(["runs.jsonl", *files])


def test_a_set_cell_is_exactly_train_on_its_variant(variants):
    from dataclasses import replace

    from rdsl.compiler.compile import compile_with
    from rdsl.runtime.agent import Settings
    from rdsl.runtime.train import train

    doc = json.loads(variants[("compiled", 2)][1].stdout)
    row = doc["results"][6]  # alpha 0.5, hand error 0.7, joint
    assert (row["combination"], row["set"], row["condition"]) == ({"alpha": 0.5}, {"channel.hand.error": "0.7"},
                                                                  "joint")
    g = compile_with(GAME, [("channel.hand.error", "0.7")])[0]
    r = train(g, replace(Settings.from_game(g, dialogues=100), alpha=0.5), seed=1, channels="joint", backend="interp")
    assert (row["seeds"][1]["first_mean"], row["seeds"][1]["last_mean"]) == r.window_means(20)


def test_speech_error_variants_differ_and_each_is_training_its_game(tmp_path):
    """The arm game at speech error 0 and 0.5: each cell's curve is the curve of `train` on the game compile_with
    gives, to the bit, and the two differ."""
    from rdsl.compiler.compile import compile_with
    from rdsl.runtime.agent import Settings
    from rdsl.runtime.train import train

    from runtime_helpers import ARM

    p = rdsl("sweep", ARM, "--set", "channel.speech.error=0.0,0.5", "--seeds", "1", "--conditions", "speech",
             "--dialogues", "200", "--window", "50", "--backend", "interp", "--out", tmp_path, "--json")
    assert p.returncode == 0, p.stderr
    rows = json.loads(p.stdout)["results"]
    assert [r["set"] for r in rows] == [{"channel.speech.error": "0.0"}, {"channel.speech.error": "0.5"}]
    for r in rows:
        g = compile_with(ARM, list(r["set"].items()))[0]
        rewards = train(g, Settings.from_game(g, dialogues=200), seed=0, channels="speech", backend="interp").rewards
        assert r["curve"] == [float(x) for x in rewards.reshape(4, 50).mean(axis=1)]
        assert (r["first_mean"], r["last_mean"]) == (float(rewards[:50].mean()), float(rewards[-50:].mean()))
    assert rows[0]["curve"] != rows[1]["curve"]
    assert rows[0]["last_mean"] > rows[1]["last_mean"]  # a deaf robot learns less
    assert sorted(x.name for x in tmp_path.iterdir()) == ["results.csv", "results.json", "runs.jsonl"]  # no joint


@pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                    reason="Ray is not installed (pip install 'rdsl[ray]'): the Ray backend is not tested")
def test_ray_backend_gives_byte_identical_results(variants, tmp_path):
    """A --grid × --set sweep as Ray tasks (each variant travels as its saved files): the local runner's bytes."""
    p = rdsl("sweep", GAME, *SETS, "--runner", "ray", "--jobs", "2", "--out", tmp_path, "--json", timeout=180)
    assert p.returncode == 0, p.stderr
    ref = variants[("interp", 1)][0]
    for name in ("results.json", "results.csv", "heatmap_joint_minus_hand.png"):
        assert (tmp_path / name).read_bytes() == (ref / name).read_bytes(), name
    assert len((tmp_path / "runs.jsonl").read_text().splitlines()) == 16


@pytest.mark.parametrize("flags, message", [
    (["--set", "channel.hnad.error=0.1"],
     "--set channel.hnad.error=0.1: the game has no number named 'channel.hnad.error'; "
     "did you mean 'channel.hand.error'?"),
    (["--set", "channel.hand.error=0.1,x"], "--set channel.hand.error=0.1,x: 'x' is not a number"),
    (["--set", "channel.hand.error=0.1,0.10"], "--set channel.hand.error=0.1,0.10: the value 0.10 is given twice"),
    (["--set", "channel.hand.error=0.1,"], "--set channel.hand.error=0.1,: an empty value"),
    (["--set", "channel.hand.error"], "--set channel.hand.error: expected NAME=V1,V2,…"),
    (["--set", "channel.hand.error=0.1", "--set", "channel.hand.error=0.2"],
     "--set channel.hand.error=0.2: channel.hand.error is already in the grid; give all its values in one --set"),
    (["--set", "channel.voice.confidence.right=Beta(3,2),0.5"],
     "--set channel.voice.confidence.right=Beta(3,2),0.5: '0.5' is not a distribution such as Beta(5, 2)"),
    (["--set", "alpha=0.1"], "a learning setting goes in --grid"),
    (["--grid", "channel.hand.error=0.1"], "a number of the game, such as channel.speech.error, goes in --set"),
    (["--set", "channel.hand.error=0.2,1.5"], "--set channel.hand.error=1.5: with these values the game has errors"),
])
def test_bad_set_is_a_usage_error_naming_the_flag(tmp_path, flags, message):
    p = rdsl("sweep", GAME, *flags, "--dialogues", "10", "--seeds", "1", "--out", tmp_path / "out")
    assert p.returncode == 2, p.stderr
    assert message in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "out").exists(), "a refused sweep wrote something"
    if "1.5" in flags[-1]:  # the checker's own diagnostic, at the literal the value replaced
        assert "error: the error rate 1.5 is a probability and must lie in [0, 1]" in p.stderr


def test_a_constant_by_its_bare_name_is_its_full_name(tmp_path):
    from runtime_helpers import ROOT

    arm_v1 = ROOT / "tests" / "fixtures" / "arm_imitation_v1.rdl"  # the arm game when its length was a constant
    p = rdsl("sweep", arm_v1, "--set", "max_length=5", "--set", "const.max_length=6", "--out", tmp_path)
    assert p.returncode == 2 and "const.max_length is already in the grid" in p.stderr
