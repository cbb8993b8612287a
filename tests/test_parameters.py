"""A game's numbers by name (rdsl.compiler.parameters): names, spans, rewriting, the structure hash."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rdsl.cli import main
from rdsl.compiler.compile import compile_file, compile_with
from rdsl.compiler.parameters import ParameterError, find, literal, parameters, rewrite, split_values
from rdsl.syntax.parser import load_program

ROOT = Path(__file__).resolve().parent.parent
# the arm game as it was before issue 13, when its length was a constant (games/arm_imitation.rdl has a parameter)
ARM = ROOT / "tests" / "fixtures" / "arm_imitation_v1.rdl"


def arm_params():
    program = load_program(ARM)
    return program, parameters(program.items, program.sources.texts)


def test_the_arm_games_numbers_by_name_with_their_literals():
    _, params = arm_params()
    got = {p.name: p.text for p in params}
    assert got == {
        "const.max_length": "7", "user.coherence": "0.9", "user.choose.1.1": "0.95", "user.choose.1.2": "0.05",
        "channel.speech.error": "0.2", "channel.speech.confidence.right": "Beta(5, 2)",
        "channel.speech.confidence.wrong": "Beta(2, 5)", "channel.gesture.error": "0.3",
        "channel.gesture.confidence.right": "Beta(5, 2)", "channel.gesture.confidence.wrong": "Beta(2, 5)"}
    lines = ARM.read_text().splitlines()
    for p in params:  # each span is exactly its literal in the file
        assert p.span.line == p.span.end_line
        assert lines[p.span.line - 1][p.span.column - 1:p.span.end_column - 1] == p.text
    assert [p.simulator for p in params] == [False] + [True] * 9


def test_rewrite_changes_the_literals_and_nothing_else():
    program, params = arm_params()
    text = program.sources.texts[str(ARM)]
    changed = rewrite(program.sources.texts, {find(params, "channel.speech.error").span: "0.35",
                                              find(params, "channel.gesture.confidence.right").span: "Beta(4, 3)"})
    new = changed[str(ARM)]
    assert new.replace("error 0.35", "error 0.2", 1).replace("Beta(4, 3)", "Beta(5, 2)", 1) == text
    assert new.count("// ") == text.count("// ")


def test_the_structure_hash_ignores_the_simulators_numbers_only(tmp_path):
    base, _, _ = compile_file(ARM)
    sim, _, _ = compile_with(ARM, [("channel.speech.error", "0.35"), ("user.coherence", "0.8"),
                                   ("channel.gesture.confidence.right", "Beta(4,3)"),
                                   ("user.choose.1.1", "0.9"), ("user.choose.1.2", "0.1")])
    assert sim.source_hash != base.source_hash and sim.structure_hash == base.structure_hash
    const, _, _ = compile_with(ARM, [("max_length", "6")])
    assert const.structure_hash != base.structure_hash
    rule = tmp_path / "arm.rdl"
    rule.write_text(ARM.read_text().replace("points := points + 25", "points := points + 20"))
    assert compile_file(rule)[0].structure_hash != base.structure_hash
    assert compile_with(ARM, [("channel.speech.error", "0.35")])[0].model.channels[0].error == 0.35


def test_set_errors_name_what_is_wrong():
    with pytest.raises(ParameterError, match="no number named 'user.coherance'.*did you mean 'user.coherence'"):
        compile_with(ARM, [("user.coherance", "0.5")])
    with pytest.raises(ParameterError, match="'high' is not a number"):
        compile_with(ARM, [("channel.gesture.error", "high")])
    with pytest.raises(ParameterError, match="set twice"):
        compile_with(ARM, [("max_length", "6"), ("const.max_length", "5")])


def test_values_split_outside_parentheses_and_literals_are_short():
    assert split_values("Beta(3,2), Beta(4, 3),0.5") == ["Beta(3,2)", "Beta(4, 3)", "0.5"]
    assert literal("probability", 0.34871) == "0.3487"
    assert literal("distribution", ("Beta", (4.0123, 2.98765))) == "Beta(4.012, 2.988)"
    assert literal("constant", 6.0) == "6"


def test_compile_json_lists_the_numbers(capsys):
    assert main(["compile", str(ARM), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    names = [p["name"] for p in info["parameters"]]
    assert "channel.gesture.confidence.wrong" in names and info["structure_hash"]
    where = {p["name"]: p["where"] for p in info["parameters"]}
    assert where["user.coherence"].endswith(f"{ARM.name}:194:15")
