"""Utterance templates: the one-pass reader of text and {{ NAME }} gives jinja2's text exactly, and a
large legal template checks and renders in time and memory proportional to its size (issue 15, item 2)."""

from __future__ import annotations

import random
import subprocess
import sys
from pathlib import Path

import pytest
from jinja2 import TemplateSyntaxError, UndefinedError
from test_hostile_files import limited  # a child process under an address-space limit

from rdsl.semantics import templates as T

ROOT = Path(__file__).resolve().parent.parent
PIECES = ["hello", " ", "{{ x }}", "{{y}}", "{{\tx\n}}", "{", "}", "}}", "{ {", "\n", "é✓", "\\", "'", '"', "{{ x",
          "x }}"]


def jinja(text: str, values: dict) -> str:
    return T._compiled(text).render(**values)


def test_the_one_pass_reader_renders_as_jinja2_does():
    rng = random.Random(12)
    values = {"x": 3, "y": ("a", "b")}
    simple = 0
    for _ in range(3000):
        text = "".join(rng.choice(PIECES) for _ in range(rng.randint(0, 8)))
        try:
            expected = jinja(text, values)
        except TemplateSyntaxError:  # what jinja2 cannot read, the reader must not read either
            assert T._simple(text) is None, text
            continue
        except UndefinedError:  # a name without a value: an error either way
            with pytest.raises(UndefinedError):
                T.render(text, values)
            continue
        if T._simple(text) is not None:
            simple += 1
        assert T.render(text, values) == expected, repr(text)
        assert T.template_names(text) <= {"x", "y"}
    assert simple > 1000  # the one-pass reader did take most of them


def test_names_come_out_the_same_either_way():
    assert T.template_names("a {{ x }} b {{y}}") == {"x", "y"}
    assert T.check_template("{{ x }} and {{ z }}", ["x"]) == [
        ("the utterance template uses the undefined name 'z'", None)]
    assert T.check_template("{{ x.y }}", ["x"])[0][0].startswith("the utterance template reaches into a value")


def test_a_2_mb_legal_template_checks_and_renders_within_bounds(tmp_path):
    path = tmp_path / "big.rdl"
    body = "{{ x }} " * 250_000  # 2,000,000 characters, 250,000 names
    path.write_text('game big\npredicate Done = {no, yes}\nstart := Done(no)\nfinished := Done(yes)\ngoal finished\n'
                    f'const x = 3\nsystem Finish() "{body}"\nallow start: Finish()\n'
                    'on system Finish() { Done := yes }\n')
    for command in ("check", "simulate"):
        r = subprocess.run([sys.executable, "-m", "rdsl.cli", command, str(path)], capture_output=True, text=True,
                           timeout=120, preexec_fn=limited(1024**3), cwd=ROOT)
        assert r.returncode == 0, r.stderr
    assert r.stdout.count("3 ") >= 250_000  # the utterance, rendered whole


@pytest.mark.parametrize("text", ["{% for a in b %}{% endfor %}", "{{ x + 1 }}", "{# c #}", "{{- x -}}"])
def test_anything_but_text_and_names_goes_to_jinja2(text):
    assert T._simple(text) is None
