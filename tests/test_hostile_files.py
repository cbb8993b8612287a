"""Files a game may read (issue 15, item 1): regular .rdl files inside the game's folder tree (or a
folder named with --import-path), read to a bounded size, and never echoed beyond one cut line."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from rdsl.syntax.parser import MAX_FILE_BYTES, SourceRefused, read_source

ROOT = Path(__file__).resolve().parent.parent


def check(path: Path, *extra: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rdsl.cli", "check", str(path), *extra], cwd=path.parent.parent,
                          capture_output=True, text=True, timeout=60, env={**os.environ, **(env or {})})


@pytest.fixture
def game_dir(tmp_path):
    d = tmp_path / "game"
    d.mkdir()
    return d


def refused(r: subprocess.CompletedProcess, why: str) -> None:
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert why in r.stderr, r.stderr


def test_secrets_are_not_read_through_an_import(game_dir):
    (game_dir / "env.rdl").write_text('import "/proc/self/environ"\ngame x\n')
    r = check(game_dir / "env.rdl", env={"RDSL_TEST_SECRET": "hunter2-secret"})
    refused(r, "only files whose names end in .rdl are read")
    assert "hunter2-secret" not in r.stderr
    (game_dir / "up.rdl").write_text('import "../../../../../../etc/passwd"\ngame x\n')
    r = check(game_dir / "up.rdl")
    refused(r, "only files whose names end in .rdl are read")
    assert "root:" not in r.stderr


def test_a_symbolic_link_does_not_lead_out(game_dir, tmp_path):
    outside = tmp_path / "outside.rdl"
    outside.write_text("game leaked\n")
    (game_dir / "link.rdl").symlink_to(outside)
    (game_dir / "main.rdl").write_text('import "link.rdl"\ngame x\n')
    refused(check(game_dir / "main.rdl"), "is outside")
    (game_dir / "zero.rdl").symlink_to("/dev/zero")
    (game_dir / "z.rdl").write_text('import "zero.rdl"\ngame x\n')
    refused(check(game_dir / "z.rdl"), "only files whose names end in .rdl are read")
    refused(check(game_dir / "zero.rdl"), "cannot read")


def test_imports_from_elsewhere_need_an_import_path(game_dir, tmp_path):
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "common.rdl").write_text("domain Colour = {red, blue}\n")
    (game_dir / "main.rdl").write_text('import "../lib/common.rdl"\ngame x\npredicate P = Colour\n'
                                       'l01 := P(red)\ngoal l01\n')
    refused(check(game_dir / "main.rdl"), "name another folder with --import-path")
    r = check(game_dir / "main.rdl", "--import-path", str(lib))
    assert "cannot import" not in r.stderr, r.stderr


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_fifo_is_refused_at_once_as_a_game_or_an_import(game_dir):
    os.mkfifo(game_dir / "pipe.rdl")  # nobody writes to it: a read would block for ever
    refused(check(game_dir / "pipe.rdl"), "it is not a regular file")
    (game_dir / "main.rdl").write_text('import "pipe.rdl"\ngame x\n')
    refused(check(game_dir / "main.rdl"), "it is not a regular file")


def test_a_nul_in_an_import_path_is_a_diagnostic(game_dir):
    (game_dir / "nul.rdl").write_bytes(b'import "a\x00b.rdl"\ngame x\n')
    refused(check(game_dir / "nul.rdl"), "an import path cannot hold a NUL character")


def test_the_size_limit_holds_for_what_is_read(tmp_path):
    big = tmp_path / "big.rdl"
    with open(big, "wb") as f:
        f.write(b"//" + b"x" * MAX_FILE_BYTES)
    with pytest.raises(SourceRefused, match="larger than the limit"):
        read_source(big, (tmp_path,))
    small = tmp_path / "small.rdl"
    small.write_bytes(b"game s\n")
    assert read_source(small, (tmp_path,)) == b"game s\n"


def test_a_file_that_fails_to_parse_is_echoed_one_cut_line_at_most(game_dir):
    line = "game x " + "y" * 100_000 + " @"
    (game_dir / "long.rdl").write_text(line + "\nsecond line stays unseen\n")
    r = check(game_dir / "long.rdl")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert max(len(x) for x in r.stderr.splitlines()) < 400
    assert "second line stays unseen" not in r.stderr


def test_fmt_reads_by_the_same_rules(game_dir):
    (game_dir / "zero.rdl").symlink_to("/dev/zero")
    r = subprocess.run([sys.executable, "-m", "rdsl.cli", "fmt", "--check", str(game_dir / "zero.rdl")], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "only files whose names end in .rdl are read" in r.stderr


# ---------------------------------------------------------------- nothing large is computed at check time (item 2)
def limited(memory_bytes: int):
    """A child process that may not use more than `memory_bytes` of address space."""
    import resource

    def apply():
        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
    return apply


TEMPLATE_BOMB = """
game t
predicate P = {a, b}
l01 := P(a)
l02 := P(b)
goal l02
system Ask() "{{ 'a' * 1000000000 }}{{ 'b' * 1000000000 }}{{ 'c' * 1000000000 }}"
allow l01: Ask()
"""


def test_a_refused_template_is_not_evaluated_while_it_is_checked(tmp_path):
    """jinja folds constants when it compiles: a refused template is never compiled (3 GB if it were)."""
    path = tmp_path / "bomb.rdl"
    path.write_text(TEMPLATE_BOMB)
    r = subprocess.run([sys.executable, "-m", "rdsl.cli", "check", str(path)], capture_output=True, text=True,
                       timeout=120, preexec_fn=limited(2 * 1024**3))
    assert r.returncode == 1 and "Traceback" not in r.stderr and "MemoryError" not in r.stderr
    assert "the utterance template uses an expression" in r.stderr


def test_constants_are_bounded_before_they_are_computed(tmp_path):
    from rdsl.compiler.compile import compile_file
    from rdsl.diagnostics import RdslError

    for name, message in (("const_too_large", "over 4,096 bits"), ("const_sequence_too_long", "more than 10,000")):
        with pytest.raises(RdslError) as e:
            compile_file(ROOT / "tests" / "bad" / f"{name}.rdl")
        errors = [d for d in e.value.diagnostics if d.is_error]
        assert len(errors) == 1 and message in errors[0].message  # the constants made of it are not reported too
