"""The command line around the runtime: the game's seed as default, and run-time errors without tracebacks."""

import json
import subprocess
import sys
from pathlib import Path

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
    assert f"{game}: the game did something impossible at run time: no logical form holds" in r.stderr
