"""The tutorial's hierarchy (docs/tutorial.md, section 14; docs/tutorial/session.rdl, paint.rdl, song.rdl).

tests/test_docs.py runs the section's commands and checks their output; this checks the two claims the text
rests on that no output shows whole: paint.rdl, the colours game with a parameter and an outcome, is alone the
game colours.rdl is (the same states and mask, and the same bytes when trained: the parameter's default draws
what colours.rdl draws), and the session's sub-games are those two files compiled as they are alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rdsl.compiler.compile import compile_file
from rdsl.compiler.hierarchy import agents, flat_counts
from rdsl.runtime.agent import Settings
from rdsl.runtime.train import train, write_outputs

TUTORIAL = Path(__file__).resolve().parent.parent / "docs" / "tutorial"


def _trained(game, out: Path) -> dict:
    result = train(game, Settings.from_game(game, dialogues=400), seed=3, backend="interp")
    write_outputs(out, game, result, window=50)
    env_draws, agent_draws = result.streams
    return {"env": env_draws.state(), "agent": agent_draws.state()}


def test_paint_alone_is_the_colours_game(tmp_path):
    paint, colours = compile_file(TUTORIAL / "paint.rdl")[0], compile_file(TUTORIAL / "colours.rdl")[0]
    assert [p.name for p in paint.model.variables if p.role == "param"] == ["mood"]
    assert [o.name for o in paint.model.outcomes] == ["won"]
    assert paint.relational_states == colours.relational_states
    assert np.array_equal(paint.mask, colours.mask)
    a, b = tmp_path / "paint", tmp_path / "colours"
    assert _trained(paint, a) == _trained(colours, b)
    assert (a / "curve.csv").read_bytes() == (b / "curve.csv").read_bytes()
    with np.load(a / "policy.npz") as p, np.load(b / "policy.npz") as c:
        assert np.array_equal(p["states"], c["states"])
        assert np.array_equal(p["q"], c["q"], equal_nan=True)


def test_the_session_invokes_the_tutorial_games_as_they_are_alone():
    session = compile_file(TUTORIAL / "session.rdl")[0]
    tree = agents(session)
    assert [name for name, _ in tree] == ["", "song", "paint"]
    for name, child in tree[1:]:
        alone = compile_file(TUTORIAL / f"{name}.rdl")[0]
        assert child.source_hash == alone.source_hash
        assert child.relational_states == alone.relational_states
    # section 14's sum: the root's 7 states; under fresh the song's 4 and the paint game's 9, under each
    # of the 3 sung states the paint game's 9 again
    assert [g.relational_states for _, g in tree] == [7, 4, 9]
    assert flat_counts(session) == (7 + 1 * (4 + 9) + 3 * 9, 3 * 36 * 6 * 25)
