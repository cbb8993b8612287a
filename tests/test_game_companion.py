"""games/companion.rdl: a session of three sub-games (issue 13; docs/companion.md).

It compiles to four agents with the state counts docs/companion.md gives, each sub-game exactly as it
compiles alone; a short run on the interpreter plays every game and keeps every session within the
root's turns; and over 3,000 sessions the root and its games learn (the last 500 sessions beat the
first 500). Both backends' bytes are tests/test_backends.py's (every root in games/).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rdsl.compiler.compile import compile_file
from rdsl.compiler.hierarchy import flat_counts
from rdsl.runtime.agent import Settings
from rdsl.runtime.train import train

ROOT = Path(__file__).resolve().parent.parent
GAME = ROOT / "games" / "companion.rdl"
AGENTS = {"arm_imitation": 873_823, "quiz": 36, "simon_says": 35}


@pytest.fixture(scope="module")
def companion():
    game, diagnostics, _ = compile_file(GAME)
    assert [d.code.value for d in diagnostics] == ["shadowed"]  # the arm game's own l10, as alone
    return game


def test_it_compiles_to_four_agents(companion):
    assert (companion.relational_states, companion.propositional_states) == (130, 512)
    assert {c.name: c.relational_states for c in companion.children} == AGENTS
    for child in companion.children:  # each sub-game is the game it is alone
        alone = compile_file(ROOT / "games" / f"{child.name}.rdl")[0]
        assert child.source_hash == alone.source_hash and child.relational_states == alone.relational_states
    assert companion.relational_states + sum(AGENTS.values()) == 874_024
    flat, _ = flat_counts(companion)
    assert flat == 167_778_690 > 10_000_000  # the flat equivalent: over the budget, not run
    assert [(s.name, s.max_turns) for s in companion.model.subgames] == [("arm", 80), ("quiz", 60), ("simon", 30)]


def test_a_short_run_plays_every_game(companion):
    settings = Settings.from_game(companion, dialogues=200)
    result = train(companion, settings, seed=0, backend="interp")
    assert result.mode == "hsmq" and len(result.rewards) == 200
    assert all(result.episodes[label] > 0 for label in result.episodes)  # every game was invoked
    root_turns = result.by_agent["companion"]
    assert root_turns.max() <= settings.max_turns == 8
    assert np.all(result.turns >= root_turns) and result.turns.sum() > root_turns.sum()  # games' turns count


def test_the_session_learns():
    game = compile_file(GAME)[0]
    result = train(game, Settings.from_game(game, dialogues=3000), seed=0, backend="interp")
    first, last = result.window_means(500)
    assert last > first + 10, (first, last)  # measured: 3.4 -> 35.1 (seed 0), 10.7 -> 33.4 (seed 1)
