"""The command line around the runtime: the game's seed as default, and run-time errors without tracebacks."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def rdsl(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "rdsl.cli", *map(str, args)], cwd=cwd, capture_output=True, text=True)


def test_train_takes_the_games_seed_unless_given(tmp_path):
    game = tmp_path / "seeded.rdl"
    text = (ROOT / "games" / "arm_imitation.rdl").read_text().replace("learning {", "learning {\n    seed 7")
    game.write_text(text)
    default = rdsl("train", game, "--dialogues", "20", "--window", "5", "--json")
    assert default.returncode == 0, default.stderr
    assert json.loads(default.stdout)["seed"] == 7
    given = rdsl("train", game, "--dialogues", "20", "--window", "5", "--json", "--seed", "3")
    assert json.loads(given.stdout)["seed"] == 3


STUCK = """
game stuck
predicate Phase = {start, middle, end}
p1 := Phase(start)
p3 := Phase(end)
goal p3
system Go() "Go."
allow p1: Go()
on system Go() { Phase := middle }
"""


def test_a_state_no_form_covers_is_an_error_not_a_traceback(tmp_path):
    game = tmp_path / "stuck.rdl"
    game.write_text(STUCK)
    r = rdsl("simulate", game)
    assert r.returncode == 1
    assert "Traceback" not in r.stderr
    assert f"{game}: error: the game did something impossible at run time: no logical form holds" in r.stderr
    assert "in the dialogue with seed 0, turn 1" in r.stderr  # no statement to point at: the state, the turn


BROKEN = """
game broken
domain Colour = {red, blue}
domain Colours = Colour[..2]
predicate Phase = {asking, done}
predicate Heard = {nothing, red, blue}
l01 := Phase(asking)
l02 := Phase(done)
goal l02
var said: Colours = []
system Ask() "Which?"
user Say(c: Colour) "{{ c }}"
allow l01: Ask()
on system Ask() {
    if Phase == asking {
        Heard := said[0]
    }
}
user model {
    respond Ask() { say Say(red) }
}
"""


@pytest.mark.parametrize("backend", ["compiled", "interp"])
def test_a_run_time_error_reads_like_a_compile_error(tmp_path, backend):
    """FILE:LINE:COL at the statement that did it, the line with a caret, the rule, the seed and the turn."""
    game = tmp_path / "broken.rdl"
    game.write_text(BROKEN)
    r = rdsl("train", game, "--dialogues", "5", "--seed", "4", "--backend", backend)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()[-4:]
    assert lines[0] == f"{game}:16:9: error: at run time: index 0 outside a sequence of length 0"
    assert lines[1].strip() == "Heard := said[0]" and lines[2].strip() == "^" * len("Heard := said[0]")
    assert lines[3].strip() == f"in the rule at {game}:14:1, in dialogue 1 of the run with seed 4, turn 1"




@pytest.mark.parametrize("command, flag, value, message", [
    ("train", "--dialogues", "0", "argument --dialogues: 0 is less than 1"),
    ("train", "--window", "-3", "argument --window: -3 is less than 1"),
    ("train", "--seed", "-1", "argument --seed: -1 is negative or too large; a seed is 0 or more"),
    ("train", "--alpha", "1.5", "argument --alpha: 1.5 is outside [0, 1]"),
    ("train", "--gamma", "x", "argument --gamma: 'x' is not a number"),
    ("simulate", "-n", "0", "argument -n: 0 is less than 1"),
    ("experiment", "--seeds", "0", "argument --seeds: 0 is less than 1"),
    ("experiment", "--jobs", "0", "argument --jobs: 0 is less than 1"),
    ("sweep", "--window", "0", "argument --window: 0 is less than 1"),
])
def test_counts_seeds_and_rates_out_of_range_are_usage_errors(command, flag, value, message):
    """`--dialogues 0` once trained nothing and printed NaN means; `--seed -1` was a traceback."""
    r = rdsl(command, ROOT / "games" / "quiz.rdl", flag, value)
    assert r.returncode == 2
    assert message in r.stderr and "Traceback" not in r.stderr


def test_experiment_conditions_default_to_joint_and_each_channel(tmp_path):
    r = rdsl("experiment", ROOT / "games" / "quiz.rdl", "--seeds", "1", "--dialogues", "30", "--window", "10",
             "--jobs", "1", "--out", tmp_path, "--json")
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout)
    assert result["condition_list"] == ["joint", "speech", "touch"]
    assert set(result["differences"]) == {"joint_minus_speech", "joint_minus_touch", "joint_last_minus_first"}
    # the quiz declares no reference: no figures beside its differences, whatever its conditions are called
    assert result["references"] == [] and all(d["references"] == [] for d in result["differences"].values())
    bad = rdsl("experiment", ROOT / "games" / "quiz.rdl", "--conditions", "joint,gesture", "--out", tmp_path)
    assert bad.returncode == 2 and "--conditions: unknown channel 'gesture'" in bad.stderr


def test_sweep_grid_rates_and_empty_conditions_are_usage_errors():
    grid = rdsl("sweep", ROOT / "games" / "quiz.rdl", "--grid", "gamma=0.9,5")
    assert grid.returncode == 2 and "gamma must lie in [0, 1], not 5" in grid.stderr
    empty = rdsl("experiment", ROOT / "games" / "quiz.rdl", "--conditions=")
    assert empty.returncode == 2 and "--conditions: give at least one" in empty.stderr


def test_experiment_reports_its_turns_per_second(tmp_path):
    import re

    r = rdsl("experiment", ROOT / "games" / "quiz.rdl", "--seeds", "2", "--dialogues", "40", "--window", "10",
             "--jobs", "1", "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    m = re.search(r"^6 runs, ([\d,]+) turns in [\d.]+ s on 1 process, compiled backend \(([\d,]+) turns/s\)$",
                  r.stdout, re.M)
    assert m, r.stdout
    results = json.loads((tmp_path / "results.json").read_text())
    expected = sum(c["mean_turns"] * 40 * 2 for c in results["conditions"].values())
    assert int(m.group(1).replace(",", "")) == round(expected)
