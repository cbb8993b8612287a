"""The quiz game (games/quiz.rdl): it compiles without warnings, and it learns.

The figures are those of docs/quiz.md: with the game's own learning settings
(5,000 dialogues) and seed 0, the first 500 dialogues average 6.4, the last 500
15.5, and a policy choosing uniformly among the allowed acts -1.2 over 1,000
dialogues. The thresholds leave a wide margin (about 4 and 6 points) on both.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import Settings
from rdsl.runtime.train import evaluate, train

from runtime_helpers import ROOT

QUIZ = ROOT / "games" / "quiz.rdl"
SEED = 0
WINDOW = 500


@pytest.fixture(scope="module")
def quiz():
    game, warnings, _ = compile_file(QUIZ)
    return game, warnings


@pytest.fixture(scope="module")
def trained(quiz):
    game, _ = quiz
    return train(game, Settings.from_game(game), seed=SEED)


def test_quiz_compiles_without_warnings(quiz):
    game, warnings = quiz
    assert warnings == []
    assert game.name == "quiz"
    assert game.relational_states == 36
    assert game.propositional_states == 8_164_800


def test_quiz_learns(quiz, trained):
    game, _ = quiz
    assert len(trained.rewards) == 5000  # the game's learning block
    first, last = trained.window_means(WINDOW)
    random_mean = float(np.mean(evaluate(game, None, 1000, SEED)))
    assert last > first + 5.0, (first, last)
    assert last > random_mean + 10.0, (last, random_mean)


def test_learned_policy_weighs_the_belief_score(quiz, trained):
    """Greedy, the policy judges a near-certain answer at once and asks again (for
    the tablet, or to repeat) when the belief is weak."""
    game, _ = quiz
    agent = trained.agent
    form = game.form_names.index("q06")  # ChildAnswer(filled, score): the score is its one bound field
    acts = [game.system_acts[a] for a in agent.allowed[form]]
    first = game.space.offsets[form]  # score 0.1 .. 1.0 are the states first .. first + 9
    assert game.space.decode(first + 9) == (form, (9,))

    def best(score: float) -> str:
        return acts[int(np.argmax(agent.q[first + round(score * 10) - 1]))]

    assert best(1.0) == "Provide(Feedback)"
    assert best(0.3) != "Provide(Feedback)"


def test_rdsl_train_quiz_json():
    done = subprocess.run([sys.executable, "-m", "rdsl.cli", "train", str(QUIZ), "--dialogues", "400",
                           "--window", "100", "--json"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["game"] == "quiz" and summary["dialogues"] == 400
