"""Docs that cannot rot: every runnable code block of the documentation is run.

A fenced block whose info string is ``sh runnable`` holds shell commands, one per
line (blank lines and ``#`` comment lines are skipped). Each runs with `bash -c`
from a copy of the repository root (its top-level entries symlinked into a temp
dir, so whatever the docs write, e.g. under ``out/``, lands there), with the venv's
``rdsl`` first on PATH. Every command must exit 0; ``sh runnable exit=N`` expects
exit status N from every command of the block instead.

If the next block is ``text output``, the block's output (stdout and stderr,
interleaved as written, every command in turn) must match it line by line:

- a line that is only ``...`` matches any number of lines, none included;
- ``...`` inside a line matches any run of characters on that line;
- trailing spaces and trailing blank lines are ignored.

Show only what is deterministic (the tools seed everything; timings are not),
and write ``...`` where a timing or a path would be.

A ``python runnable`` block is run with this interpreter, from the same copy of
the root, and must exit 0; a following ``text output`` block is checked the same way.
Blocks of one document share the copy and run in order, so a later block may use
what an earlier one wrote.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ["README.md", "docs/tutorial.md", "docs/runtime.md"]
FENCE = re.compile(r"^```(.*)$")
TIMEOUT = 120


@dataclass
class Block:
    info: str
    body: str
    line: int  # 1-based line of the opening fence
    output: Block | None = None


def blocks(path: Path) -> list[Block]:
    """The runnable blocks of a Markdown file, each with the output block that follows it."""
    found: list[Block] = []
    lines = path.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start, info, body = i + 1, m.group(1).strip(), []
        i += 1
        while i < len(lines) and lines[i].rstrip() != "```":
            body.append(lines[i])
            i += 1
        i += 1
        found.append(Block(info, "\n".join(body), start))
    runnable = []
    for k, b in enumerate(found):
        words = b.info.split()
        if len(words) >= 2 and words[1] == "runnable" and words[0] in ("sh", "python"):
            nxt = found[k + 1] if k + 1 < len(found) else None
            if nxt is not None and nxt.info.split() == ["text", "output"]:
                b.output = nxt
            runnable.append(b)
    return runnable


def expected_status(info: str) -> int:
    m = re.search(r"\bexit=(\d+)\b", info)
    return int(m.group(1)) if m else 0


# ---------------------------------------------------------------- matching
def _line_pattern(line: str) -> re.Pattern:
    return re.compile(".*".join(re.escape(part) for part in line.split("...")))


def _clean(text: str) -> list[str]:
    lines = [ln.rstrip() for ln in text.splitlines()]
    while lines and not lines[-1]:
        lines.pop()
    return lines


def matches(expected: str, actual: str) -> bool:
    """Whether `actual` fits `expected` with the `...` wildcards (see the module docstring)."""
    exp, act = _clean(expected), _clean(actual)
    pats = [None if e.strip() == "..." else _line_pattern(e) for e in exp]

    @cache
    def fit(i: int, j: int) -> bool:
        if i == len(pats):
            return j == len(act)
        if pats[i] is None:
            return any(fit(i + 1, k) for k in range(j, len(act) + 1))
        return j < len(act) and pats[i].fullmatch(act[j]) is not None and fit(i + 1, j + 1)

    return fit(0, 0)


def test_matching_convention():
    assert matches("a\n...\nd", "a\nb\nc\nd")
    assert matches("a\n...\nb", "a\nb")
    assert matches("took ... s", "took 0.4 s")
    assert not matches("took ... s", "took 0.4 s\nmore")
    assert not matches("a\nb", "a\nc")
    assert matches("x  \n\n", "x")


def test_the_documents_have_runnable_blocks():
    for doc in DOCS:
        assert blocks(ROOT / doc), f"{doc} has no runnable block"
    tutorial = blocks(ROOT / "docs" / "tutorial.md")
    assert sum(b.output is not None for b in tutorial) >= 5


# ---------------------------------------------------------------- running
@pytest.fixture(scope="module")
def env():
    bin_dir = str(Path(sys.executable).parent)
    e = dict(os.environ)
    e["PATH"] = bin_dir + os.pathsep + e.get("PATH", "")
    e["COLUMNS"] = "100"
    e.pop("PYTHONPATH", None)
    return e


def mirror(tmp: Path) -> Path:
    """A directory that looks like the repository root; what is written in it stays in it."""
    for entry in ROOT.iterdir():
        if entry.name in ("out", ".git", ".pytest_cache", ".hypothesis"):
            continue
        (tmp / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
    return tmp


def run_block(block: Block, cwd: Path, env: dict) -> tuple[str, list[tuple[str, int]]]:
    """The block's output and, for every command, its exit status."""
    out, statuses = [], []
    if block.info.split()[0] == "python":
        r = subprocess.run([sys.executable, "-c", block.body], cwd=cwd, env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True, timeout=TIMEOUT)
        return r.stdout, [("python block", r.returncode)]
    for line in block.body.splitlines():
        command = line.strip()
        if not command or command.startswith("#"):
            continue
        r = subprocess.run(["bash", "-c", command], cwd=cwd, env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True, timeout=TIMEOUT)
        out.append(r.stdout)
        statuses.append((command, r.returncode))
    return "".join(out), statuses


@pytest.mark.parametrize("doc", DOCS)
def test_runnable_blocks(doc, env, tmp_path):
    root = mirror(tmp_path)
    for block in blocks(ROOT / doc):
        where = f"{doc}:{block.line}"
        output, statuses = run_block(block, root, env)
        want = expected_status(block.info)
        for command, status in statuses:
            assert status == want, f"{where}: `{command}` exited {status}, not {want}:\n{output}"
        if block.output is not None:
            assert matches(block.output.body, output), (
                f"{where}: the output does not match the block at line {block.output.line}\n"
                f"--- expected\n{block.output.body}\n--- got\n{output}")


# ---------------------------------------------------------------- docs/architecture.md
STAGES = ["syntax", "semantics", "compiler", "runtime"]


def test_each_stage_imports_only_earlier_ones():
    """docs/architecture.md: syntax < semantics < compiler < runtime < cli; errors, source and diagnostics
    are shared (tests/test_layers.py checks every form of import; this checks what the document says)."""
    pattern = re.compile(r"^\s*(?:from|import)\s+rdsl\.(\w+)", re.M)
    bad = []
    for k, stage in enumerate(STAGES):
        allowed = set(STAGES[: k + 1]) | {"errors", "source", "diagnostics"}
        for path in sorted((ROOT / "rdsl" / stage).rglob("*.py")):
            for name in pattern.findall(path.read_text(encoding="utf-8")):
                if name not in allowed:
                    bad.append(f"{path.relative_to(ROOT)} imports rdsl.{name}")
    assert not bad, "\n".join(bad)
