"""`reference` blocks (issue 14, item 7): a game names the published results its experiment is compared
with, and `rdsl experiment` and `rdsl report` print those figures, the game's own, or none.

The checker's refusals are fixtures in tests/bad/reference_*.rdl; here: what a valid block means."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rdsl.compiler.compile import compile_file
from rdsl.compiler.game import CompiledGame
from rdsl.faces import report as R
from rdsl.runtime import experiment as X
from rdsl.syntax.format import format_text
from rdsl.syntax.parser import parse_text

from runtime_helpers import ARM, ROOT

GAME = '''game three
predicate Asked = {no, yes}
l01 := Asked(no)
l02 := Asked(yes)
goal l02
system Ask() "What is it?"
system Wait() "Hm?"
user Say() "It."
user Shrug() "[shrugs]"
allow l01: Ask(), Wait()
on system Ask() { Asked := yes }
channel speech { carries Say(), Shrug() }
channel touch { carries Say(), Shrug() }
channel gaze { carries Say(), Shrug() }
user model {
    respond Ask() { say Say() }
    otherwise { say Shrug() }
}
const GAP = 4
'''

PAPER = '''
reference paper "A & B (2020), Table 3" {
    joint - speech          = +10 "an absolute 10%"
    joint - {touch, speech} = GAP * 2
    joint: last - first     = +9.4
    speech - touch          = -1.5
}
'''
REPLICATION = '''
reference replication "C (2023), Section 5" {
    joint - speech = +7.25
}
'''


def compiled(tmp_path: Path, text: str, name: str = "three.rdl") -> CompiledGame:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return compile_file(path)[0]


# ------------------------------------------------------------------ the language
def test_a_block_formats_to_aligned_figures_and_parses_back_the_same():
    text = ('reference paper "A" {\n  joint-  speech=10 "n" // why\n  {b,a} - joint = -GAP\n'
            '  joint : last-first = 9.4\n}\n')
    from rdsl.diagnostics import RdslError

    with pytest.raises(RdslError, match="'joint-speech' is one name"):  # a hyphen before a letter is a name's
        parse_text('reference paper "A" { joint-speech = 1 }')
    out = format_text(text)
    assert out == ('reference paper "A" {\n'
                   '    joint - speech      = +10 "n"  // why\n'
                   '    {b, a} - joint      = -GAP\n'
                   '    joint: last - first = +9.4\n'
                   '}\n')
    assert parse_text(out).items == parse_text(text).items and format_text(out) == out


def test_conditions_get_the_names_the_experiment_gives_them(tmp_path):
    (paper,) = compiled(tmp_path, GAME + PAPER).references
    assert (paper.name, paper.source) == ("paper", "A & B (2020), Table 3")
    got = [(f.minuend, f.subtrahend, f.windows, f.figure, f.note) for f in paper.figures]
    assert got == [("joint", "speech", ("last", "last"), 10.0, "an absolute 10%"),
                   ("joint", "speech,touch", ("last", "last"), 8.0, None),  # declaration order; GAP * 2
                   ("joint", "joint", ("last", "first"), 9.4, None),
                   ("speech", "touch", ("last", "last"), -1.5, None)]
    # a set of every channel is joint: the pair is the first one again
    from rdsl.diagnostics import RdslError

    with pytest.raises(RdslError, match="duplicate pair '{gaze, touch, speech} - speech'"):
        compiled(tmp_path, GAME + PAPER.replace("speech - touch", "{gaze, touch, speech} - speech"))


def test_game_json_carries_the_references_and_an_older_one_loads_without(tmp_path):
    game = compiled(tmp_path, GAME + PAPER + REPLICATION)
    game.save(tmp_path / "out")
    back = CompiledGame.load(tmp_path / "out")
    assert back.references == game.references and [r.name for r in back.references] == ["paper", "replication"]
    doc = json.loads((tmp_path / "out" / "game.json").read_text())
    del doc["model"]["references"]  # as a game.json written before references
    (tmp_path / "out" / "game.json").write_text(json.dumps(doc))
    assert CompiledGame.load(tmp_path / "out").references == ()


def test_references_change_neither_the_hashes_nor_the_program(tmp_path):
    plain = compiled(tmp_path, GAME)
    for text in (GAME + PAPER, GAME + PAPER + REPLICATION, GAME + PAPER.replace("+9.4", "+9.5"),
                 GAME + "\n// the figures\n" + PAPER.lstrip("\n")):
        other = compiled(tmp_path, text)
        assert (other.source_hash, other.structure_hash) == (plain.source_hash, plain.structure_hash)
        assert other.program == plain.program and other.references
    # the masking is the blocks' alone: a comment elsewhere still changes the text's hash
    assert compiled(tmp_path, GAME + "// x\n" + PAPER).source_hash != plain.source_hash


def test_the_arm_game_declares_the_papers_figures_and_keeps_its_hashes():
    game = compile_file(ARM)[0]
    (paper,) = game.references
    assert "Section 4.3" in paper.source
    assert {(f.minuend, f.subtrahend, f.windows): f.figure for f in paper.figures} == {
        ("joint", "speech", ("last", "last")): 10.0, ("joint", "gesture", ("last", "last")): 13.0,
        ("joint", "joint", ("last", "first")): 9.4}
    text = ARM.read_text(encoding="utf-8")
    cut = re.sub(r"\n\n// -+ the paper's figures[^\n]*\nreference paper .*?\n}\n", "\n", text, flags=re.S)
    assert "reference" not in cut and len(cut) < len(text)
    before = compile_file(ARM, text=cut)[0]
    assert (before.source_hash, before.structure_hash) == (game.source_hash, game.structure_hash)


# ------------------------------------------------------------------ the experiment's differences
def fake_runs(conditions, seeds=(0, 1, 2), n=20) -> dict:
    """Curves with known means: condition k's seed s runs from k + s to 10 k + s."""
    raw = {}
    for k, c in enumerate(conditions):
        for s in seeds:
            raw[X.Task(c, s)] = (np.linspace(k + s, 10 * k + s, n), np.full(n, 3), 0.0)
    return raw


def analysed(game: CompiledGame, conditions: tuple[str, ...]) -> dict:
    return X.analyse(fake_runs(conditions), 5, 20, [0, 1, 2], conditions, [], X.references_for(game, conditions))


def test_each_difference_carries_the_figures_of_the_references_that_give_one(tmp_path):
    game = compiled(tmp_path, GAME + PAPER + REPLICATION)
    res = analysed(game, ("joint", "speech", "touch", "speech,touch"))
    d = res["differences"]
    assert res["references"] == [{"name": "paper", "source": "A & B (2020), Table 3"},
                                 {"name": "replication", "source": "C (2023), Section 5"}]
    assert [(r["name"], r["figure"]) for r in d["joint_minus_speech"]["references"]] == [("paper", 10.0),
                                                                                     ("replication", 7.25)]
    assert d["joint_minus_speech"]["references"][0]["note"] == "an absolute 10%"
    assert [r["figure"] for r in d["joint_minus_speech,touch"]["references"]] == [8.0]
    assert [r["figure"] for r in d["joint_last_minus_first"]["references"]] == [9.4]
    assert d["joint_minus_touch"]["references"] == []
    # a pair the defaults do not compute is computed because a reference names it, paired by seed
    per = res["conditions"]
    assert d["speech_minus_touch"]["conditions"] == ["speech", "touch"]
    assert d["speech_minus_touch"]["mean"] == pytest.approx(per["speech"]["last_mean"] - per["touch"]["last_mean"])
    assert [r["figure"] for r in d["speech_minus_touch"]["references"]] == [-1.5]


def test_a_condition_named_otherwise_is_still_the_same_condition(tmp_path):
    """`--conditions 'joint;touch,speech'` runs the set {speech, touch} under the name it was given."""
    res = analysed(compiled(tmp_path, GAME + PAPER), ("joint", "touch,speech"))
    assert [r["figure"] for r in res["differences"]["joint_minus_touch,speech"]["references"]] == [8.0]


def test_the_table_prints_a_column_per_reference_and_its_source(tmp_path):
    game = compiled(tmp_path, GAME + PAPER + REPLICATION)
    lines = X.table_text(analysed(game, ("joint", "speech", "touch"))).splitlines()
    head = next(i for i, x in enumerate(lines) if x.startswith("difference"))
    assert lines[head].split() == ["difference", "ours", "paper", "replication"]
    row = next(x for x in lines if x.startswith("joint − speech (last)"))
    assert row.split()[-2:] == ["+10", "+7.25"]
    assert next(x for x in lines if x.startswith("joint: last − first")).split()[-1] == "+9.4"
    assert lines[-2:] == ["paper: A & B (2020), Table 3", "replication: C (2023), Section 5"]


def test_figures_of_conditions_that_are_not_run_are_not_shown(tmp_path):
    game = compiled(tmp_path, GAME + PAPER + REPLICATION)
    res = analysed(game, ("joint", "touch"))
    assert [r["figure"] for d in res["differences"].values() for r in d["references"]] == [9.4]
    lines = X.table_text(res).splitlines()
    assert [x.split() for x in lines if x.startswith("difference")] == [["difference", "ours", "paper"]]
    assert "replication" not in "\n".join(lines)  # it gives no figure for this run: no column, no source
    res = analysed(game, ("speech", "touch"))  # no joint: only the pair a reference names
    assert list(res["differences"]) == ["speech_minus_touch"]


def test_a_game_without_references_prints_no_figures(tmp_path):
    res = analysed(compiled(tmp_path, GAME), ("joint", "speech", "touch"))
    assert res["references"] == [] and all(d["references"] == [] for d in res["differences"].values())
    lines = X.table_text(res).splitlines()
    assert [x.split() for x in lines if x.startswith("difference")] == [["difference", "ours"]]
    assert "paper" not in "\n".join(lines)


# ------------------------------------------------------------------ the report
def report_of(tmp_path: Path, res: dict) -> dict:
    folder = tmp_path / "run"
    folder.mkdir(exist_ok=True)
    (folder / "results.json").write_text(json.dumps(res), encoding="utf-8")
    page = R.build(folder)
    R.render(page)  # the page renders too
    return next(t for t in page.tables if t["title"].startswith("Differences"))


def test_the_report_shows_a_column_per_reference(tmp_path):
    game = compiled(tmp_path, GAME + PAPER + REPLICATION)
    table = report_of(tmp_path, analysed(game, ("joint", "speech", "touch")))
    assert table["head"] == ["difference", "ours", "paper", "replication"]
    rows = {r[0]: r[2:] for r in table["rows"]}
    assert rows["joint − speech, last window"] == ["+10", "+7.25"]
    assert rows["joint − touch, last window"] == ["—", "—"]
    assert rows["joint, last − first window"] == ["+9.4", "—"]
    assert rows["speech − touch, last window"] == ["-1.5", "—"]
    assert [r[0] for r in table["rows"]][:2] == ["joint − speech, last window", "joint − touch, last window"]
    assert "paper: A & B (2020), Table 3 (joint − speech, last window: an absolute 10%)." in table["note"]
    assert "replication: C (2023), Section 5." in table["note"]
    none = report_of(tmp_path, analysed(compiled(tmp_path, GAME), ("joint", "speech")))
    assert none["head"] == ["difference", "ours"] and none["title"] == "Differences (paired by seed)"


def test_the_report_reads_a_results_json_from_before_references(tmp_path):
    res = analysed(compiled(tmp_path, GAME), ("joint", "speech"))
    for d in res["differences"].values():  # as rdsl experiment wrote them: a "paper" key decided by names
        for k in ("references", "conditions", "windows"):
            d.pop(k)
    del res["references"]
    res["differences"]["joint_minus_speech"]["paper"] = 10.0
    res["differences"]["joint_last_minus_first"]["paper"] = None
    table = report_of(tmp_path, res)
    assert table["head"] == ["difference", "ours", "the paper"]
    assert {r[0]: r[2] for r in table["rows"]} == {"joint − speech, last window": "+10",
                                                   "joint, last − first window": "—"}


@pytest.mark.parametrize("damage", [{"references": "paper"}, {"references": [{"figure": 1}]},
                                    {"conditions": ["joint"]}, {"windows": 5}, {"references": [7]}])
def test_damaged_references_are_a_report_error_not_a_traceback(tmp_path, damage):
    res = analysed(compiled(tmp_path, GAME + PAPER), ("joint", "speech"))
    res["differences"]["joint_minus_speech"].update(damage)
    with pytest.raises(R.ReportError, match="damaged results"):
        report_of(tmp_path, res)


# ------------------------------------------------------------------ the command
def test_rdsl_experiment_prints_the_games_own_references(tmp_path):
    path = tmp_path / "three.rdl"
    path.write_text(GAME + REPLICATION, encoding="utf-8")
    p = subprocess.run([sys.executable, "-m", "rdsl.cli", "experiment", str(path), "--dialogues", "20", "--seeds", "2",
                        "--window", "5", "--jobs", "1", "--backend", "interp", "--conditions", "joint,speech",
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    assert [x.split() for x in lines if x.startswith("difference")] == [["difference", "ours", "replication"]]
    assert next(x for x in lines if x.startswith("joint − speech")).split()[-1] == "+7.25"
    assert "replication: C (2023), Section 5" in lines and "paper" not in p.stdout
    doc = json.loads((tmp_path / "out" / "results.json").read_text())
    assert doc["differences"]["joint_minus_speech"]["references"][0]["figure"] == 7.25


def test_compile_summary_lists_each_reference_with_its_figures(tmp_path):
    from rdsl.compiler.summary import summary, summary_text

    info = summary(compiled(tmp_path, GAME + PAPER + REPLICATION))
    assert [(r["name"], r["source"]) for r in info["references"]] == [
        ("paper", "A & B (2020), Table 3"), ("replication", "C (2023), Section 5")]
    assert [(f["pair"], f["figure"]) for f in info["references"][0]["figures"]] == [
        ("joint - speech", 10.0), ("joint - speech,touch", 8.0), ("joint: last - first", 9.4), ("speech - touch", -1.5)]
    assert info["references"][0]["figures"][0]["note"] == "an absolute 10%"
    text = summary_text(info)
    assert "reference paper     A & B (2020), Table 3: joint - speech = +10; joint - speech,touch = +8;" in text
    assert "reference replication C (2023), Section 5: joint - speech = +7.25" in text
    plain = summary(compiled(tmp_path, GAME, "plain.rdl"))
    assert plain["references"] == [] and "reference" not in summary_text(plain)
