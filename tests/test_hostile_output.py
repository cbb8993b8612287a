"""Output that cannot attack its reader (issue 15, item 9): report.md escapes a game's free text for
Markdown and HTML, and what reaches a terminal shows control characters escaped."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TITLE = "T<script>alert(1)</script>\\n# Heading [x](javascript:alert(1)) \x1b]0;pwn\x07"
GAME = f'''game esc "{TITLE}"

predicate Done = {{no, yes}}
start    := Done(no)
finished := Done(yes)
goal finished
system Finish() "bye \x1b[2J now"
allow start: Finish()
on system Finish() {{ Done := yes }}
'''


@pytest.fixture
def game(tmp_path) -> Path:
    path = tmp_path / "esc.rdl"
    path.write_text(GAME)
    return path


def rdsl(*args, stdin: str = "") -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "rdsl.cli", *map(str, args)], capture_output=True, text=True,
                       cwd=ROOT, timeout=120, input=stdin)
    assert r.returncode == 0, r.stderr
    return r


def test_report_md_shows_the_title_as_text(game, tmp_path):
    rdsl("compile", game, "-o", tmp_path / "out")
    first = (tmp_path / "out" / "report.md").read_text().splitlines()[0]
    assert first.startswith("# T&lt;script&gt;alert\\(1\\)&lt;/script&gt; \\# Heading \\[x\\]\\(javascript:")
    assert "<script>" not in first and "](javascript" not in first and "\x1b" not in first
    text = (tmp_path / "out" / "report.md").read_text()
    assert "\n# Heading" not in text  # the title's new line makes no heading


@pytest.mark.parametrize("args", [("compile",), ("simulate",), ("play",)])
def test_no_control_character_reaches_the_terminal(game, args):
    out = rdsl(*args, game, stdin="\n").stdout
    assert "\x1b" not in out and "\x07" not in out
    assert "\\x1b" in out  # shown, escaped


def test_visible_escapes_what_a_terminal_acts_on():
    from rdsl.diagnostics import visible

    assert visible("plain text, ünïcode ✓") == "plain text, ünïcode ✓"
    assert visible("a\x1b[2Jb\nc\u202ed\x00") == "a\\x1b[2Jb\\nc\\u202ed\\x00"
