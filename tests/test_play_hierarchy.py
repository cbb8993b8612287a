"""`rdsl play` on a game with sub-games (docs/design/hierarchy.md, section 4.5): the person is the session's user."""

from __future__ import annotations

import json

import pytest

from rdsl.compiler.compile import compile_file

from runtime_helpers import ROOT

F_ROOT = ROOT / "tests" / "fixtures" / "hierarchy_faces" / "f_root.rdl"


@pytest.fixture(scope="module")
def root():
    return compile_file(F_ROOT)[0]

def test_play_a_session_as_the_user_of_every_game(root):
    """The person answers each game's user turns with that game's acts; the sub-game's dialogue runs inside the
    root's invoking turn, announced, and the session's reward is every turn's own reward summed."""
    import argparse
    import io

    from rdsl.faces.play import SessionPlayer

    args = argparse.Namespace(channels="joint", noise=False, trace=False, json=True, seed=3, policy=None)
    lines = iter(["gaze at", "nod", "2", "", "", "", ""])
    out = io.StringIO()
    player = SessionPlayer(root, {}, args, out=out, read=lambda prompt: next(lines))
    player.ui = io.StringIO()
    assert player.play() == 0
    records = [json.loads(x) for x in out.getvalue().splitlines()]
    # the root's Play() runs the child's whole dialogue before the root's own user turn: the child's menu has
    # no Gaze (the typed act is refused in that game), the person nods, then looks away in the root
    what = [r["robot"] if "robot" in r else r["said"] if "said" in r else r["end"] for r in records]
    assert list(zip([r.get("game") for r in records], what)) == [
        ("f_root", "Play()"), ("quick", "Short()"), ("quick", ["Nod()"]), ("quick", "goal"),
        ("f_root", ["Gaze(away)"]), ("f_root", "Close()"), ("f_root", []), (None, "goal")]
    assert records[3]["outcomes"] == {"won": "yes"} and records[3]["reward"] == 1.0  # Short: -1 + 2
    said = [r for r in records if "said" in r]
    assert records[-1]["reward"] == sum(r["reward"] for r in said) == -1 + 1 + 2
    text = player.ui.getvalue()
    assert "── quick (bonus = 2) ──" in text and "── back in f_root: quick.won = yes ──" in text
    assert "keen" not in text  # a simulator-side argument is what the robot cannot know
    assert "\n    robot: A short one.  [Short()]\n    unknown act 'gaze at'" in text  # a level deeper
