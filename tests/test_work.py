"""The work of one turn and one dialogue is bounded (rdsl.semantics.work), so Ctrl-C and SIGTERM,
which both backends honour between dialogues, wait a bounded time. Issue 15, item 6."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rdsl.runtime.env import DialogueEnv
from rdsl.semantics.work import DIALOGUE_LIMIT, TURN_LIMIT, WorkLimitError

from runtime_helpers import ARM, game, game_from_text

# Every statement's share written out, so a change in the counting shows here.
TINY = """
game tiny
domain Digit = {d0, d1}
predicate Asked = {no, yes}
predicate Answer = {none, given}
l01 := Asked(no)
l02 := Asked(yes) ∧ Answer(none)
l03 := Asked(yes) ∧ Answer(given)
goal l03
system Ask() "What is it?"
system Wait() "Hm?"
user Say() "It."
user Hum() "Hm."
allow l01: Ask()
allow l02: Wait()
var seq: Digit[..3] = [d0, d1, d0]
var n: 0 .. 10 = 0
on system Ask() { Asked := yes }
on system Wait() {
    for d in seq {
        n := 1
        n := 2
    }
}
on user Say() { Answer := given }
on user Hum() {
    if n > 0 { n := 0 }
}
user model {
    respond Ask() { say Say() }
    respond Wait() { for d in seq { say Hum() } }
    otherwise { say Say() }
}
"""


def test_a_turns_bound_counted_by_hand():
    w = game_from_text("tiny", TINY).work
    # the robot's act: Ask's rule 1 (its guard) + 1; Wait's rule 1 + the loop (1 + 3 runs × 2) = 8
    system = max(1 + 1, 1 + (1 + 3 * 2))
    # the user's answer: one response tried (1) + the longer of its body and `otherwise`:
    # Ask 1 + max(1, 1) = 2; Wait 1 + max(1 + 3 × 1, 1) = 5; it says at most 3 acts (Wait's loop)
    answer, says = max(1 + 1, 1 + 4), 3
    # each act said: its perception (1) + its rules: Say 1 + 1, Hum 1 + (1 + 1) = 3
    per_act = 1 + max(1 + 1, 1 + 2)
    assert (w.says, w.turn) == (says, 1 + system + answer + says * per_act)
    assert w.turn == 26 and w.start == 1
    assert w.dialogue(100) == 1 + 100 * 26


def test_the_user_never_says_more_than_the_bound():
    g = game("arm")
    env = DialogueEnv(g, "joint", trace=True)
    rng, said = np.random.default_rng(3), []
    for seed in range(30):
        env.reset(seed)
        while not env.done:
            env.step(int(rng.choice(np.flatnonzero(env.mask))))
        said.extend(len(r.said) for r in env.history)
    assert max(said) > 1  # the arm game's user says a sequence of moves in one turn
    assert max(said) <= g.work.says


def test_the_limits_are_what_the_docs_say():
    text = (Path(__file__).resolve().parent.parent / "docs" / "language.md").read_text(encoding="utf-8")
    assert f"{TURN_LIMIT:,} statements" in text and f"{DIALOGUE_LIMIT:,} statements" in text


def test_a_dialogue_over_the_limit_is_refused_by_every_runner():
    g = game("arm")
    too_many = g.work.max_turns_within() + 1
    with pytest.raises(WorkLimitError, match="max_turns may be at most"):
        DialogueEnv(g, "joint", max_turns=too_many)
    DialogueEnv(g, "joint", max_turns=too_many - 1)  # the largest allowed is allowed
    from rdsl.runtime.agent import Settings
    from rdsl.runtime.train import train

    for backend in ("compiled", "interp"):
        with pytest.raises(WorkLimitError):
            train(g, Settings(dialogues=1, max_turns=too_many), backend=backend)


def rdsl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rdsl.cli", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("command", [
    ["train", "--dialogues", "5"],
    ["evaluate", "--random", "--seeds", "1", "--dialogues", "5"],
    ["experiment", "--seeds", "1", "--dialogues", "5"],
])
def test_the_command_line_refuses_a_max_turns_over_the_limit(command, tmp_path):
    r = rdsl(command[0], str(ARM), *command[1:], "--max-turns", "300000", "--out", str(tmp_path / "o"))
    assert r.returncode == 2, r.stderr
    assert "error: max_turns 300,000: one dialogue may run up to 14,700,002 statements" in r.stderr
    assert "max_turns may be at most 204,081 for this game" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_a_sweep_grid_of_max_turns_is_refused_before_it_runs(tmp_path):
    r = rdsl("sweep", str(ARM), "--grid", "max_turns=80,300000", "--seeds", "1", "--dialogues", "5",
             "--out", str(tmp_path / "o"))
    assert r.returncode == 2, r.stderr
    assert "max_turns 300,000" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o" / "results.json").exists()


def test_compile_states_the_bound():
    r = rdsl("compile", str(ARM), "--json")
    w = json.loads(r.stdout)["work"]
    assert w["dialogue"] == w["start"] + w["max_turns"] * w["turn"]
    assert w["max_turns"] == 80 and w["limits"] == {"turn": TURN_LIMIT, "dialogue": DIALOGUE_LIMIT}
    assert w["max_turns_within_limit"] == (DIALOGUE_LIMIT - w["start"]) // w["turn"]
