"""The wheel carries the grammar: a non-editable install run from another folder compiles a game."""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(out), str(ROOT)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.fail(f"building the wheel failed:\n{r.stderr}")
    (path,) = out.glob("rdsl-*.whl")
    return path


def test_wheel_contains_grammar_and_templates(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert "rdsl/_grammar/rdsl.lark" in names
    assert "rdsl/templates/report.md.j2" in names
    grammar = zipfile.ZipFile(wheel).read("rdsl/_grammar/rdsl.lark").decode()
    assert grammar == (ROOT / "grammar" / "rdsl.lark").read_text()


def test_installed_wheel_compiles_from_another_folder(wheel, tmp_path):
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target", str(site), str(wheel)],
                   check=True, capture_output=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = dict(os.environ, PYTHONPATH=str(site))
    code = ("import rdsl, rdsl.syntax.parser as p, sys; print(rdsl.__file__); print(p.grammar_path());"
            "from rdsl.cli import main; sys.exit(main(['compile', sys.argv[1], '--json']))")
    r = subprocess.run([sys.executable, "-c", code, str(ROOT / "games" / "arm_imitation.rdl")],
                       cwd=elsewhere, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    first, second, rest = r.stdout.split("\n", 2)
    assert first.startswith(str(site)), "rdsl was not imported from the installed wheel"
    assert second == str(site / "rdsl" / "_grammar" / "rdsl.lark")
    assert json.loads(rest)["counts"]["forms"] == 27
