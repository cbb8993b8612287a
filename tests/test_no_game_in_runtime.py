"""No game-specific Python in rdsl/: the arm game's predicate names, act labels and act
arguments (taken from the compiled game, so the list follows the game file) appear in no
.py file under rdsl/."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from runtime_helpers import ROOT, game

SOURCES = sorted((ROOT / "rdsl").rglob("*.py"))


def arm_names() -> list[str]:
    m = game("arm").model
    acts = m.system_acts + m.user_acts
    predicates = [p.name for p in m.predicates]
    labels = sorted({a.label for a in acts})
    # act arguments that are specific to the game: compound names such as GameInstructions or
    # RightArmUp (plain words such as Movement or Success are covered by their labels)
    args = sorted({str(x) for a in acts for x in a.args if re.fullmatch(r"[A-Z][a-z]+(?:[A-Z][a-z]*)+", str(x))})
    return list(dict.fromkeys(predicates + labels + args))


NAMES = arm_names()


def occurrences(name: str) -> list[str]:
    pat = re.compile(r"(?<![A-Za-z0-9_])" + re.escape(name) + r"(?![A-Za-z0-9_])")
    hits = []
    for path in SOURCES:
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if pat.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    return hits


def test_the_name_list_is_complete():
    assert len(SOURCES) > 10
    for expected in ("GameInstructions", "Gestures", "LastGesture", "Turn", "GameOver", "Provide(GameInstructions)",
                     "Request(ContinuePlaying)", "Move(NodYes)", "Move(RightArmUp)", "Silence()", "ContinuePlaying",
                     "RightArmUp", "NodYes", "GestureSequence"):
        assert expected in NAMES, expected
    assert len(NAMES) > 40


@pytest.mark.parametrize("name", NAMES)
def test_no_arm_game_name_in_rdsl(name):
    assert occurrences(name) == []


def test_the_grep_finds_names():
    """The matcher itself: it finds a name in a line and ignores longer identifiers."""
    pat = re.compile(r"(?<![A-Za-z0-9_])" + re.escape("Turn") + r"(?![A-Za-z0-9_])")
    assert pat.search('if pred == "Turn":') and pat.search("Turn(user)")
    assert not pat.search("TurnRecord") and not pat.search("turn")
    assert Path(ROOT / "rdsl" / "runtime" / "env.py") in SOURCES
