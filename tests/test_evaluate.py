"""`rdsl evaluate`: fixed policies and chance on the same seeds, CIs, paired differences, --set."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from rdsl.cli import main
from rdsl.compiler.compile import compile_file, compile_with
from rdsl.runtime.agent import Settings
from rdsl.runtime.evaluation import same_states
from rdsl.runtime.experiment import ci95
from rdsl.runtime.train import save_policy, train

ROOT = Path(__file__).resolve().parent.parent
ARM = str(ROOT / "games" / "arm_imitation.rdl")
QUIZ = str(ROOT / "games" / "quiz.rdl")


@pytest.fixture(scope="module")
def policies(tmp_path_factory) -> dict[str, Path]:
    """Two arm policies, trained briefly with joint and with gesture-only beliefs."""
    out = tmp_path_factory.mktemp("policies")
    game, _, _ = compile_file(ARM)
    paths = {}
    for channels in ("joint", "gesture"):
        result = train(game, Settings.from_game(game, dialogues=1500), seed=3, channels=channels)
        (out / channels).mkdir()
        save_policy(out / channels / "policy.npz", game, result)
        paths[channels] = out / channels / "policy.npz"
    return paths


def evaluate_json(capsys, *args) -> dict:
    capsys.readouterr()
    assert main(["evaluate", *map(str, args), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_means_cis_and_paired_differences_come_from_the_seeds(policies, capsys):
    doc = evaluate_json(capsys, ARM, "--policy", policies["joint"], "--policy", policies["gesture"], "--random",
                        "--dialogues", 150, "--seeds", 4)
    assert [c["label"] for c in doc["contenders"]] == ["joint", "gesture", "random"]
    assert [c["channels"] for c in doc["contenders"]] == ["joint", "gesture", "joint"]  # each policy's own beliefs
    (cell,) = doc["cells"]
    joint, gesture = cell["results"]["joint"], cell["results"]["gesture"]
    for res in (joint, gesture, cell["results"]["random"]):
        for measure in ("reward", "goal_rate", "turns"):
            per_seed = np.array([row[measure] for row in res["seeds"]])
            m, lo, hi = ci95(per_seed)
            assert res[measure]["mean"] == pytest.approx(m) and res[measure]["ci95"] == pytest.approx([lo, hi])
        assert 0.0 <= res["goal_rate"]["mean"] <= 1.0
    diff = cell["differences"]["joint - gesture"]["reward"]
    per_seed = np.array([a["reward"] - b["reward"] for a, b in zip(joint["seeds"], gesture["seeds"])])
    assert diff["mean"] == pytest.approx(per_seed.mean())
    assert diff["ci95"] == pytest.approx(list(ci95(per_seed)[1:]))
    assert set(cell["differences"]) == {"joint - gesture", "joint - random", "gesture - random"}
    # learning was off: a trained joint policy beats chance on the arm game by far
    assert cell["differences"]["joint - random"]["reward"]["ci95"][0] > 0


def test_every_policy_meets_the_same_dialogues(policies, capsys):
    """The same policy under two labels: every seed's dialogues are the same, so the difference is 0."""
    doc = evaluate_json(capsys, ARM, "--policy", f"a={policies['joint']}", "--policy", f"b={policies['joint']}",
                        "--dialogues", 60, "--seeds", 3)
    cell = doc["cells"][0]
    assert cell["results"]["a"]["seeds"] == cell["results"]["b"]["seeds"]
    assert cell["differences"]["a - b"]["reward"] == {"mean": 0.0, "ci95": [0.0, 0.0]}


@pytest.mark.parametrize("path", [ARM, QUIZ])
def test_same_bytes_on_both_backends_and_any_jobs(path, tmp_path, capsys):
    game, _, _ = compile_file(path)
    result = train(game, Settings.from_game(game, dialogues=400), seed=1)
    save_policy(tmp_path / "policy.npz", game, result)
    outs = []
    for backend, jobs in (("interp", 1), ("compiled", 1), ("compiled", 2)):
        out = tmp_path / f"{backend}{jobs}"
        assert main(["evaluate", path, "--policy", str(tmp_path / "policy.npz"), "--random", "--dialogues", "40",
                     "--seeds", "3", "--backend", backend, "--jobs", str(jobs), "--out", str(out), "--json"]) == 0
        outs.append((out / "evaluation.json").read_bytes())
    capsys.readouterr()
    assert outs[0] == outs[1] == outs[2]


def test_goal_rate_counts_dialogues_that_reached_the_goal(policies, capsys):
    # nobody finishes the arm game in 1 robot turn: every dialogue is cut at the limit
    doc = evaluate_json(capsys, ARM, "--random", "--dialogues", 30, "--seeds", 2, "--max-turns", 1)
    res = doc["cells"][0]["results"]["random"]
    assert res["goal_rate"]["mean"] == 0.0 and res["turns"]["mean"] == 1.0
    # in 2 it can: instructions, silence (a time-out), "maybe another time"; a rate's interval stays in [0, 1]
    doc = evaluate_json(capsys, ARM, "--random", "--dialogues", 30, "--seeds", 2, "--max-turns", 2)
    res = doc["cells"][0]["results"]["random"]
    assert 0.0 < res["goal_rate"]["mean"] < 1.0
    assert 0.0 <= res["goal_rate"]["ci95"][0] <= res["goal_rate"]["ci95"][1] <= 1.0
    # the quiz's random policy reaches its goal in most dialogues of 20 turns
    doc = evaluate_json(capsys, QUIZ, "--random", "--dialogues", 100, "--seeds", 2)
    assert doc["cells"][0]["results"]["random"]["goal_rate"]["mean"] > 0.5


def test_set_gives_a_robustness_table_equal_to_editing_the_game(policies, tmp_path, capsys):
    out = tmp_path / "robust"
    doc = evaluate_json(capsys, ARM, "--policy", policies["joint"], "--set", "channel.speech.error=0.0,0.6",
                        "--dialogues", 80, "--seeds", 2, "--backend", "interp", "--out", out)
    assert doc["set"] == {"channel.speech.error": ["0.0", "0.6"]}
    low, high = (c["results"]["joint"]["reward"]["mean"] for c in doc["cells"])
    assert low > high  # worse recognition, worse dialogues
    # the cell at 0.6 is the game with `error 0.6` written in it, evaluated as any game is
    text = Path(ARM).read_text().replace("channel speech {\n    error 0.2", "channel speech {\n    error 0.6")
    assert "error 0.6" in text
    edited = tmp_path / "arm_edited.rdl"
    edited.write_text(text)
    direct = evaluate_json(capsys, edited, "--policy", policies["joint"], "--dialogues", 80, "--seeds", 2,
                           "--backend", "interp")
    assert direct["cells"][0]["results"] == doc["cells"][1]["results"]
    assert (out / "robustness.png").read_bytes()[:4] == b"\x89PNG"
    rows = list(csv.DictReader((out / "evaluation.csv").open()))
    assert len(rows) == 2 * 1 * 2 and {r["channel.speech.error"] for r in rows} == {"0.0", "0.6"}


def test_confidence_distributions_and_coherence_can_be_set(policies, capsys):
    doc = evaluate_json(capsys, ARM, "--random", "--set", "channel.gesture.confidence.right=Beta(3,2),Beta(9, 1)",
                        "--set", "user.coherence=0.7", "--dialogues", 20, "--seeds", 2, "--backend", "interp")
    assert [c["values"] for c in doc["cells"]] == [
        {"channel.gesture.confidence.right": "Beta(3,2)", "user.coherence": "0.7"},
        {"channel.gesture.confidence.right": "Beta(9, 1)", "user.coherence": "0.7"}]


def test_a_constant_may_be_set_where_it_leaves_the_states_alone():
    arm_v1 = ROOT / "tests" / "fixtures" / "arm_imitation_v1.rdl"  # the arm game when its length was a constant
    base, _, _ = compile_file(arm_v1)
    shorter, _, _ = compile_with(arm_v1, [("max_length", "5")])
    assert shorter.structure_hash != base.structure_hash  # a constant is part of the game's structure
    assert same_states(base, shorter)  # ... but the sequence domain is written as 7: the states are the same
    assert not same_states(base, compile_file(QUIZ)[0])


def test_a_policy_of_the_game_with_other_simulator_numbers_is_accepted(tmp_path, capsys):
    variant, _, _ = compile_with(ARM, [("channel.speech.error", "0.35"), ("user.coherence", "0.8")])
    base, _, _ = compile_file(ARM)
    assert variant.source_hash != base.source_hash and variant.structure_hash == base.structure_hash
    save_policy(tmp_path / "policy.npz", variant, train(variant, Settings.from_game(variant, dialogues=200), seed=0))
    doc = evaluate_json(capsys, ARM, "--policy", tmp_path / "policy.npz", "--dialogues", 10, "--seeds", 2)
    assert doc["contenders"][0]["trained"]["same_text"] is False


def usage_error(capsys, *args) -> tuple[int, str]:
    capsys.readouterr()
    code = main(["evaluate", *map(str, args)])
    return code, capsys.readouterr().err


def test_bad_set_names_and_values_are_usage_errors(policies, capsys):
    code, err = usage_error(capsys, ARM, "--random", "--set", "channel.speach.error=0.3")
    assert code == 2 and "no number named 'channel.speach.error'" in err and "channel.speech.error" in err
    code, err = usage_error(capsys, ARM, "--random", "--set", "channel.speech.error=lots")
    assert code == 2 and "'lots' is not a number" in err
    code, err = usage_error(capsys, ARM, "--random", "--set", "channel.speech.error")
    assert code == 2 and "expected NAME=VALUE" in err
    code, err = usage_error(capsys, ARM, "--random", "--set", "channel.speech.confidence.right=0.5")
    assert code == 2 and "not a distribution" in err
    code, err = usage_error(capsys, ARM, "--random", "--set", "user.choose.1.1=0.5")
    assert code == 1 and "sum to 0.55, not 1" in err  # the checker's own words, at the changed line
    code, err = usage_error(capsys, ARM)
    assert code == 2 and "--policy" in err and "--random" in err
    assert "Traceback" not in err


def test_a_value_that_makes_the_game_wrong_names_the_line(capsys):
    code, err = usage_error(capsys, ARM, "--random", "--set", "channel.speech.error=1.5")
    assert code == 1
    assert "--set channel.speech.error=1.5 makes the game wrong" in err
    assert "arm_imitation.rdl:236:" in err and "error 1.5" in err


def test_a_policy_of_another_game_is_refused_with_its_file(policies, capsys):
    code, err = usage_error(capsys, QUIZ, "--policy", policies["joint"])
    assert code == 1 and str(policies["joint"]) in err and "another game" in err
    code, err = usage_error(capsys, ARM, "--policy", "x=" + str(policies["joint"]),
                            "--policy", f"x={policies['gesture']}")
    assert code == 2 and "labelled 'x'" in err


def test_text_output_names_every_policy_and_difference(policies, capsys):
    capsys.readouterr()
    assert main(["evaluate", ARM, "--policy", str(policies["joint"]), "--random", "--dialogues", "20", "--seeds", "2",
                 "--set", "channel.gesture.error=0.1,0.5", "--backend", "interp"]) == 0
    out = capsys.readouterr().out
    assert "channel.gesture.error = 0.1" in out and "channel.gesture.error = 0.5" in out
    assert "joint - random" in out and "mean reward by channel.gesture.error" in out


@pytest.mark.parametrize("name", ["arm_imitation", "quiz", "wayfinding", "simon_says"])
def test_every_shipped_game_evaluates_with_each_of_its_simulator_numbers_set(name, capsys):
    path = ROOT / "games" / f"{name}.rdl"
    assert main(["compile", str(path), "--json"]) == 0
    params = [p for p in json.loads(capsys.readouterr().out)["parameters"] if p["simulator"] and p["settable"]]
    assert params
    for p in params:
        if p["kind"] == "weight":
            continue  # a weight alone breaks its choose's sum: tested above
        value = "Beta(2, 2)" if p["kind"] == "distribution" else "0.5"
        doc = evaluate_json(capsys, path, "--random", "--set", f"{p['name']}={value}", "--dialogues", 5, "--seeds", 2,
                            "--backend", "interp")
        assert doc["cells"][0]["values"] == {p["name"]: value}
