"""`rdsl fit`: the simulator's numbers estimated from logged dialogues (docs/fit.md).

The loop: dialogues simulated from a copy of the arm game with other numbers, fitted with the shipped
game; every true number must lie in its 95% interval. Then the refusals (another game, a changed game,
damaged logs), `-o` (comments kept, same structure, the fitted numbers), `--json`, every game in games/,
and the estimators against scipy and brute force."""

from __future__ import annotations

import json
import math
import re
import shutil
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest

from rdsl import cli
from rdsl.compiler.compile import compile_file, compile_with
from rdsl.compiler.parameters import parameters
from rdsl.runtime import dialogue_log as L
from rdsl.runtime import fit as F
from rdsl.runtime.simulate import dialogue_log

ROOT = Path(__file__).resolve().parent.parent
ARM = ROOT / "games" / "arm_imitation.rdl"
GAMES = sorted((ROOT / "games").glob("*.rdl"))
# a root of a hierarchy (it declares a `subgame`) is not fitted: rdsl fit takes a single game
GAMES = [p for p in GAMES if not any(line.startswith("subgame ") for line in p.read_text().splitlines())]
TESTGAMES = Path(__file__).resolve().parent / "games"
CHANGED = [("channel.speech.error", "0.35"), ("channel.gesture.confidence.right", "Beta(4, 3)"),
           ("user.coherence", "0.8")]


def write_logs(game, folder: Path, n: int, start: int = 0) -> list[Path]:
    """n simulated dialogues (random policy) as `rdsl simulate --log` writes them: seeds start.., files 000001.."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(n):
        name = f"{i + 1:06d}"
        path = folder / f"{name}.jsonl"
        writer = L.LogWriter(path, sync=False)
        for record in dialogue_log(game, None, start + i, "joint", None, name):
            writer.write(record)
        writer.close()
        out.append(path)
    return out


def run(capsys, *argv) -> tuple[int, str, str]:
    code = cli.main(["fit", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def truths(game, program) -> dict:
    """Every simulator number of a compiled game, by name, as its program holds it."""
    out = {"user.coherence": float(game.program.user.coherence)}
    for ch in game.program.channels:
        out[f"channel.{ch.name}.error"] = float(ch.error)
        out[f"channel.{ch.name}.confidence.right"] = (ch.right.kind, tuple(ch.right.params))
        out[f"channel.{ch.name}.confidence.wrong"] = (ch.wrong.kind, tuple(ch.wrong.params))
    for p in parameters(program.items, program.sources.texts):
        if p.name.startswith("user.choose."):
            out[p.name] = float(p.value)
    return out


def covers(estimate: F.Estimate, truth, widen: float = 1.0) -> bool:
    """Whether the truth lies in the estimate's 95% interval, or, with `widen`, in that interval with each
    side stretched by that factor about the estimate (1.7: about a 99.9% interval)."""
    def inside(value, lo, hi, t):
        return value - widen * (value - lo) <= t <= value + widen * (hi - value)

    if estimate.kind == "distribution":
        return estimate.value[0] == truth[0] and all(inside(v, lo, hi, t) for v, (lo, hi), t in
                                                     zip(estimate.value[1], estimate.interval, truth[1]))
    return inside(estimate.value, *estimate.interval, truth)


def strict(text: str):
    """JSON that refuses NaN and Infinity, as allow_nan=False promises."""
    def refuse(name):
        raise AssertionError(f"{name} in the JSON")
    return json.loads(text, parse_constant=refuse)


# ---------------------------------------------------------------- the loop
@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    changed, _, changed_program = compile_with(ARM, CHANGED)
    folder = tmp_path_factory.mktemp("loop")
    write_logs(changed, folder, 2000)
    game, _, program = compile_file(ARM)
    result = F.fit(game, program, F.log_paths([str(folder)]), jobs=1)
    return {"changed": changed, "changed_program": changed_program, "folder": folder, "game": game,
            "program": program, "result": result}


def test_the_loop_recovers_every_true_number(loop):
    truth = truths(loop["changed"], loop["changed_program"])
    fitted = {e.name: e for e in loop["result"].estimates}
    assert set(fitted) == set(truth), set(truth) ^ set(fitted)
    missed = {name: (fitted[name].value, fitted[name].interval, t) for name, t in truth.items()
              if not covers(fitted[name], t)}
    assert not missed
    for e in fitted.values():
        assert e.n > 100 and e.parameter is not None and e.note is None


def test_the_loop_moves_the_numbers_that_changed(loop):
    """The declared (shipped) numbers that differ from the simulator's lie outside their intervals: the
    estimates come from the logs, not from the game being fitted."""
    declared = truths(loop["game"], loop["program"])
    fitted = {e.name: e for e in loop["result"].estimates}
    for name, _ in CHANGED:
        assert not covers(fitted[name], declared[name]), name
    assert fitted["channel.speech.error"].interval[0] > 0.3
    assert fitted["user.coherence"].interval[1] < 0.85


def test_the_loop_counts(loop):
    r = loop["result"]
    assert r.logs == 2000 and r.user_dialogues == 2000 and r.annotated == r.turns
    fitted = {e.name: e for e in r.estimates}
    assert fitted["user.coherence"].n == r.turns  # every annotated user turn informs the coherence
    # the choose answers whether the child is ready: it ran, on a path that explains the turn, in every turn
    # that asked and heard one of its two answers (counted here from the logs themselves)
    asked = {"Request(ContinuePlaying)", "Apology(ContinuePlaying)"}
    answers = (["Confirm(ContinuePlaying)"], ["Silence()"])
    expected = sum(1 for p in sorted(loop["folder"].glob("*.jsonl")) for line in p.read_text().splitlines()[1:]
                   if (rec := json.loads(line))["act"] in asked and rec["said"] in answers)
    assert fitted["user.choose.1.1"].n == fitted["user.choose.1.2"].n == expected > 1000
    assert not r.notes


# ---------------------------------------------------------------- refusals
@pytest.fixture(scope="module")
def few(tmp_path_factory):
    """Nine logs of the shipped arm game."""
    folder = tmp_path_factory.mktemp("few")
    game = compile_file(ARM)[0]
    write_logs(game, folder, 9)
    return folder


def test_a_log_of_another_game_is_refused_naming_it(few, tmp_path, capsys):
    quiz = compile_file(ROOT / "games" / "quiz.rdl")[0]
    folder = tmp_path / "logs"
    shutil.copytree(few, folder)
    other = write_logs(quiz, tmp_path / "quiz", 1)[0]
    moved = folder / "000010.jsonl"
    other.rename(moved)
    code, out, err = run(capsys, ARM, folder)
    assert code == 1 and out == ""
    assert err.startswith(f"rdsl: {moved}:1: ") and "'quiz'" in err and "Traceback" not in err


def test_a_log_of_a_changed_game_is_refused_naming_it(few, tmp_path, capsys):
    text = ARM.read_text()
    rule = "on system Provide(MyTurn) { Turn := robot }"
    assert rule in text
    changed_path = tmp_path / "arm_imitation.rdl"
    changed_path.write_text(text.replace(rule, "on system Provide(MyTurn) { Turn := robot  points := points }"))
    changed = compile_file(changed_path)[0]
    assert changed.structure_hash != compile_file(ARM)[0].structure_hash
    log = write_logs(changed, tmp_path / "changed", 1)[0]
    code, out, err = run(capsys, ARM, few, log)
    assert code == 1
    assert err.startswith(f"rdsl: {log}:1: ") and "another structure" in err


def test_a_log_with_other_numbers_is_accepted(loop, capsys):
    """Same structure, other simulator numbers (the loop's logs): accepted by its structure hash."""
    head = json.loads((loop["folder"] / "000001.jsonl").read_text().splitlines()[0])
    assert head["source_hash"] != loop["game"].source_hash
    assert head["structure_hash"] == loop["game"].structure_hash
    code, _, err = run(capsys, ARM, loop["folder"] / "000001.jsonl")
    assert code == 0, err


@pytest.mark.parametrize("line, damage, says", [
    (3, lambda s: '{"record": "turn", broken', "not a JSON record"),
    (1, lambda s: '{"record": "dialogue", "format": "rdsl-log", "version": 7}', "version 7"),
    (2, lambda s: s.replace('"act": "', '"act": "Nonsense', 1), "is not a system act"),
    ('"confidence"', lambda s: re.sub(r'"confidence": [0-9.e-]+', '"confidence": "high"', s, count=1),
     "confidence 'high'"),
    ('"confidence"', lambda s: re.sub(r'"confidence": [0-9.e-]+', '"confidence": 1.5', s, count=1),
     "confidence 1.5"),
    (2, lambda s: re.sub(r'"said": \[', '"said": ["Whistle()", ', s, count=1), "said 'Whistle()'"),
    ('"channel"', lambda s: s.replace('"channel": "', '"channel": "x', 1), "is not a channel"),
    (3, lambda s: s.replace('"turn": 2', '"turn": 5'), "out of order"),
])
def test_a_damaged_log_is_refused_naming_its_line(few, tmp_path, capsys, line, damage, says):
    folder = tmp_path / "logs"
    shutil.copytree(few, folder)
    path = max(sorted(folder.glob("*.jsonl")), key=lambda p: len(p.read_text()))  # one with recognitions
    lines = path.read_text().splitlines(keepends=True)
    if isinstance(line, str):  # the first line that has something to damage
        line = next(k for k, text in enumerate(lines, 1) if line in text)
    lines[line - 1] = damage(lines[line - 1].rstrip("\n")) + "\n"
    path.write_text("".join(lines))
    code, out, err = run(capsys, ARM, folder)
    assert code == 1 and out == "" and "Traceback" not in err
    assert err.startswith(f"rdsl: {path}:{line}") and says in err, err


def test_no_logs_and_no_annotated_turn_are_said(few, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = run(capsys, ARM, empty)
    assert code == 1 and "no logs" in err and str(empty) in err
    code, _, err = run(capsys, ARM, tmp_path / "nowhere")
    assert code == 1 and "no such file or folder" in err
    unannotated = tmp_path / "live"
    unannotated.mkdir()
    for p in few.glob("*.jsonl"):
        records = [json.loads(x) for x in p.read_text().splitlines()]
        for r in records[1:]:
            r["said"] = None
        (unannotated / p.name).write_text("".join(json.dumps(r) + "\n" for r in records))
    code, out, err = run(capsys, ARM, unannotated)
    assert code == 1 and "no annotated turn" in err and out == ""


def test_unannotated_turns_inform_nothing_but_the_replay_goes_on(tmp_path):
    """Live logs: turns with `said` null still advance the replay; their recognitions are not counted, and
    the user's hidden state (the child's sequence) is carried through them as a distribution."""
    game, _, program = compile_file(ARM)
    full = write_logs(game, tmp_path / "full", 120)
    half = tmp_path / "half"
    half.mkdir()
    unknown_recognitions = 0
    for p in full:
        records = [json.loads(x) for x in p.read_text().splitlines()]
        records[0]["live"] = True
        for r in records[1:]:
            if r["turn"] % 2 == 0:
                r["said"] = None
                unknown_recognitions += len(r["heard"])
        (half / p.name).write_text("".join(json.dumps(r) + "\n" for r in records))
    a = F.fit(game, program, F.log_paths([str(tmp_path / "full")]), jobs=1)
    b = F.fit(game, program, F.log_paths([str(half)]), jobs=1)
    assert b.turns == a.turns and b.annotated == a.turns - sum(1 for p in full for x in p.read_text().splitlines()[1:]
                                                               if json.loads(x)["turn"] % 2 == 0)
    ea, eb = {e.name: e for e in a.estimates}, {e.name: e for e in b.estimates}
    counted_a = sum(ea[f"channel.{c}.confidence.{s}"].n for c in ("speech", "gesture") for s in ("right", "wrong"))
    counted_b = sum(eb[f"channel.{c}.confidence.{s}"].n for c in ("speech", "gesture") for s in ("right", "wrong"))
    assert counted_b == counted_a - unknown_recognitions
    assert eb["user.coherence"].n == b.annotated and b.user_dialogues == 120
    assert a.stretches == 0 < b.stretches  # an unannotated movement leaves the child's sequence unknown
    assert not b.notes  # every log replays, hidden state and all


def test_turns_the_games_channels_heard_leave_the_channels_alone(few, tmp_path):
    """A live turn marked "simulated" (the console's noisy mode) was heard by the game's own channels: its
    recognitions say nothing of real recognisers, but what the person did still informs the user model."""
    game, _, program = compile_file(ARM)
    marked = tmp_path / "marked"
    marked.mkdir()
    left_out = 0
    for p in sorted(few.glob("*.jsonl")):
        records = [json.loads(x) for x in p.read_text().splitlines()]
        for r in records[1:]:
            if r["heard"] and r["turn"] % 3 == 0:
                r["simulated"] = True
                left_out += len(r["heard"])
        (marked / p.name).write_text("".join(json.dumps(r) + "\n" for r in records))
    a = F.fit(game, program, F.log_paths([str(few)]), jobs=1)
    b = F.fit(game, program, F.log_paths([str(marked)]), jobs=1)
    ea, eb = {e.name: e for e in a.estimates}, {e.name: e for e in b.estimates}

    def count(es):
        return sum(es[f"channel.{c}.confidence.{s}"].n for c in ("speech", "gesture") for s in ("right", "wrong"))

    assert left_out > 0 and count(eb) == count(ea) - left_out
    assert eb["user.coherence"].n == ea["user.coherence"].n and eb["user.coherence"].value == ea["user.coherence"].value
    assert any("simulated" in note for note in b.notes)


# ---------------------------------------------------------------- -o and --json
def test_the_fitted_game_keeps_every_other_character(loop, tmp_path, capsys):
    out_path = tmp_path / "fitted.rdl"
    code, out, err = run(capsys, ARM, loop["folder"], "-o", out_path, "--json")
    assert code == 0, err
    doc = strict(out)
    assert doc["output"] == str(out_path)
    original, fitted_text = ARM.read_text(), out_path.read_text()
    comments = [line[line.index("//"):] for line in original.splitlines() if "//" in line]
    assert comments and all(c in fitted_text for c in comments)
    fitted_game, _, fitted_program = compile_file(out_path)
    assert fitted_game.structure_hash == loop["game"].structure_hash
    assert fitted_game.source_hash != loop["game"].source_hash
    # only the literals changed: masking them leaves the same text
    params = {p.name: p for p in parameters(fitted_program.items, fitted_program.sources.texts)}
    for entry in doc["fitted"]:
        assert entry["written"], entry
        assert params[entry["name"]].text == entry["fitted"]
    # the numbers written are the fitted ones
    truth = truths(fitted_game, fitted_program)
    for entry in doc["fitted"]:
        if entry["kind"] == "distribution":
            assert truth[entry["name"]][1] == pytest.approx(tuple(entry["value"]["parameters"]), rel=1e-3)
        else:
            assert truth[entry["name"]] == pytest.approx(entry["value"], abs=1e-4)
    weights = [Decimal(params[f"user.choose.1.{k}"].text) for k in (1, 2)]
    assert sum(weights) == 1
    assert fitted_game.program.user.coherence == pytest.approx(0.8, abs=0.01)


def test_json_shape(few, capsys):
    code, out, err = run(capsys, ARM, few, "--json")
    assert code == 0, err
    doc = strict(out)
    assert doc["format"] == "rdsl-fit" and doc["version"] == 1 and doc["game"] == "arm_imitation"
    assert doc["logs"] == 9 and doc["turns"] == doc["annotated_turns"] > 0
    game, _, program = compile_file(ARM)
    named = [e["name"] for e in doc["fitted"]] + [u["name"] for u in doc["not_fitted"]]
    assert sorted(named) == sorted(p.name for p in parameters(program.items, program.sources.texts))
    for e in doc["fitted"]:
        assert set(e) >= {"name", "kind", "declared", "fitted", "value", "interval", "n", "method", "where", "written"}
        assert e["where"]["file"] == str(ARM) and e["n"] > 0
        if e["kind"] == "distribution":
            for lo, hi in e["value"]["intervals"].values():
                assert 0 < lo <= hi
        else:
            assert 0 <= e["interval"][0] <= e["value"] <= e["interval"][1] <= 1
    for u in doc["not_fitted"]:
        assert u["why"]


def test_the_table(few, capsys):
    code, out, err = run(capsys, ARM, few)
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("arm_imitation: 9 logs")
    header = next(line for line in lines if line.startswith("number"))
    assert all(w in header for w in ("declared", "fitted", "95% interval", "n", "where"))
    row = next(line for line in lines if line.startswith("channel.speech.error "))
    assert "0.2" in row and f"{ARM}:" in row
    assert "not fitted (left as declared):" in out and "param.max_length" in out


@pytest.mark.parametrize("path", GAMES, ids=lambda p: p.stem)
def test_every_game(path, tmp_path, capsys):
    game, _, program = compile_file(path)
    write_logs(game, tmp_path / "logs", 30)
    code, out, err = run(capsys, path, tmp_path / "logs", "--json", "-o", tmp_path / "fitted.rdl")
    assert code == 0, err
    doc = strict(out)
    names = [e["name"] for e in doc["fitted"]] + [u["name"] for u in doc["not_fitted"]]
    declared = [p.name for p in parameters(program.items, program.sources.texts)]
    assert sorted(names) == sorted(set(names)) and set(declared) <= set(names)
    assert any(e["name"] == "user.coherence" for e in doc["fitted"])
    assert any(e["name"].endswith(".error") for e in doc["fitted"])
    assert doc["user_dialogues"] == 30 and not doc["notes"]
    fitted = compile_file(tmp_path / "fitted.rdl")[0]
    assert fitted.structure_hash == game.structure_hash


def test_small_games_with_hidden_state_and_three_branches(tmp_path):
    """tests/games/notes.rdl (a hidden count that a guard reads, noted whatever the user answers) and
    misheard.rdl (a three-way choose, an act no channel carries, a channel that always errs): the estimates
    are consistent. With nine numbers, all nine 95% intervals cover with probability about 0.63, so this
    sanity check asks for the truth within about 99.9% (the loop test above holds the 95% intervals; the
    benchmark measures their coverage)."""
    for name, n in (("notes", 600), ("misheard", 600)):
        game, _, program = compile_file(TESTGAMES / f"{name}.rdl")
        write_logs(game, tmp_path / name, n)
        r = F.fit(game, program, F.log_paths([str(tmp_path / name)]), jobs=1)
        truth = truths(game, program)
        fitted = {e.name: e for e in r.estimates}
        assert "user.coherence" in fitted and not r.notes
        for e in fitted.values():
            assert covers(e, truth[e.name], widen=1.7), (name, e.name, e.value, e.interval)
    assert {"user.choose.1.1", "user.choose.1.2", "user.choose.1.3"} <= set(fitted)
    why = {u.name: u.why for u in r.unfitted}
    assert "Fixed" in why["channel.ear.confidence.right"]


EXPRESSIONS = """
game expr
predicate Phase = {asking, done}
p1 := Phase(asking)
p2 := Phase(done)
goal p2
system Ask()
system Tell()
system Stop()
user Yes()
user No()
allow p1: Ask(), Tell(), Stop()
on system Stop() { Phase := done }
const half = 0.5
user model {
    coherence 0.9
    respond Ask() {
        choose {
            half: say Yes()
            1 - half: say No()
        }
    }
    respond Tell() {
        choose {
            0.3: say Yes()
            1 - 0.3: say No()
        }
    }
}
channel speech {
    error 0.1
    confidence Uniform(0.5, 1.0) right, Beta(2, 5) wrong
    carries Yes(), No()
}
learning { max_turns 10 }
"""


def test_weights_written_as_expressions_are_named_and_uniforms_fitted(tmp_path, capsys):
    path = tmp_path / "expr.rdl"
    path.write_text(EXPRESSIONS)
    game = compile_file(path)[0]
    write_logs(game, tmp_path / "logs", 300)
    code, out, err = run(capsys, path, tmp_path / "logs", "--json", "-o", tmp_path / "fitted.rdl")
    assert code == 0, err
    doc = strict(out)
    why = {u["name"]: u["why"] for u in doc["not_fitted"]}
    assert why["user.choose.1.1"] == why["user.choose.1.2"] == why["user.choose.2.2"] == "written as an expression"
    assert why["user.choose.2.1"].startswith("its choose has a weight written as an expression (1 - 0.3)")
    fitted = {e["name"]: e for e in doc["fitted"]}
    right = fitted["channel.speech.confidence.right"]
    assert right["value"]["distribution"] == "Uniform"
    lo, hi = right["value"]["parameters"]
    (lo_lo, lo_hi), (hi_lo, hi_hi) = right["value"]["intervals"].values()
    # each end's interval reaches out from the least or greatest value seen (its coverage: the Monte Carlo test)
    assert 0 <= lo_lo < lo_hi == lo < hi == hi_lo < hi_hi <= 1 and abs(lo - 0.5) < 0.01 and abs(hi - 1) < 0.01
    text = (tmp_path / "fitted.rdl").read_text()
    assert "half: say Yes()" in text and "1 - 0.3: say No()" in text and right["fitted"] in text


def test_estimates_on_the_boundary_get_profile_intervals(tmp_path, capsys):
    """A user who is always coherent and never takes a branch: the estimates are 1 and 0, each with a
    profile-likelihood interval reaching from the boundary, and they are written back."""
    text = (EXPRESSIONS.replace("coherence 0.9", "coherence 1")
            .replace("half: say Yes()", "1: say Yes()").replace("1 - half: say No()", "0: say No()"))
    path = tmp_path / "edge.rdl"
    path.write_text(text)
    game = compile_file(path)[0]
    write_logs(game, tmp_path / "logs", 200)
    code, out, err = run(capsys, path, tmp_path / "logs", "--json", "-o", tmp_path / "fitted.rdl")
    assert code == 0, err
    fitted = {e["name"]: e for e in strict(out)["fitted"]}
    for name, value in (("user.coherence", 1.0), ("user.choose.1.1", 1.0), ("user.choose.1.2", 0.0)):
        e = fitted[name]
        assert e["value"] == value and "profile" in e["method"], e
        lo, hi = e["interval"]
        assert (lo == 0.0 < hi < 0.2) if value == 0 else (0.8 < lo < hi == 1.0)
    written = (tmp_path / "fitted.rdl").read_text()
    assert "coherence 1\n" in written and "1: say Yes()" in written and "0: say No()" in written
    assert compile_file(tmp_path / "fitted.rdl")[0].structure_hash == game.structure_hash


def test_an_enumeration_over_its_bound_names_the_numbers_and_why(tmp_path, monkeypatch):
    """The quiz's child hides its role, patience and knowledge: with room for only 8 hidden states its
    numbers are named as not fitted, with the bound and where it was passed; the channels are fitted."""
    game, _, program = compile_file(ROOT / "games" / "quiz.rdl")
    write_logs(game, tmp_path / "logs", 20)
    monkeypatch.setattr(F, "MAX_HIDDEN", 8)
    r = F.fit(game, program, F.log_paths([str(tmp_path / "logs")]), jobs=1)
    why = {u.name: u.why for u in r.unfitted}
    user = [p.name for p in parameters(program.items, program.sources.texts) if p.name.startswith("user.")]
    assert user and all("more than 8 hidden states" in why[n] and "turn" in why[n] and ".jsonl" in why[n]
                        for n in user)
    assert {"channel.speech.error", "channel.touch.error"} <= {e.name for e in r.estimates}


def test_an_imported_channel_is_fitted_but_not_written(tmp_path, capsys):
    text = (TESTGAMES / "notes.rdl").read_text()
    start = text.index("channel speech {")
    end = text.index("}", start) + 1
    (tmp_path / "chan.rdl").write_text(text[start:end] + "\n")
    main = tmp_path / "main.rdl"
    main.write_text('import "chan.rdl"\n' + text[:start] + text[end:])
    game = compile_file(main)[0]
    write_logs(game, tmp_path / "logs", 80)
    out_path = tmp_path / "fitted.rdl"
    code, out, err = run(capsys, main, tmp_path / "logs", "-o", out_path)
    assert code == 0, err
    assert "channel.speech.error is in the imported file" in out and "not written" in out
    fitted_text = out_path.read_text()
    assert fitted_text.startswith('import "chan.rdl"') and "coherence 0.5" not in fitted_text
    assert compile_file(out_path)[0].structure_hash == game.structure_hash


def test_many_processes_give_the_serial_result(tmp_path):
    game, _, program = compile_file(ARM)
    write_logs(game, tmp_path / "logs", 1000)
    paths = F.log_paths([str(tmp_path / "logs")])
    one = F.fit(game, program, paths, jobs=1).to_json()
    two = F.fit(game, program, paths, jobs=2).to_json()
    one.pop("seconds")
    two.pop("seconds")
    assert one == two


# ---------------------------------------------------------------- the estimators
def test_clopper_pearson_is_scipys():
    from scipy.stats import binomtest

    for k, n in ((0, 10), (3, 10), (10, 10), (57, 400), (1, 1)):
        ci = binomtest(k, n).proportion_ci(0.95, method="exact")
        assert F.clopper_pearson(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_beta_is_the_maximum_and_its_information_the_curvature():
    from scipy.stats import beta

    rng = np.random.default_rng(3)
    x = rng.beta(4.0, 3.0, 5000)
    a, b, cov = F.fit_beta(x)
    sa, sb, _, _ = beta.fit(x, floc=0, fscale=1)
    assert (a, b) == pytest.approx((sa, sb), rel=1e-4)

    def ll(p):
        return float(np.sum(beta.logpdf(x, p[0], p[1])))

    h = 1e-3
    H = np.zeros((2, 2))
    for i in range(2):
        for j in range(2):
            e_i, e_j = np.eye(2)[i] * h, np.eye(2)[j] * h
            p = np.array([a, b])
            H[i, j] = (ll(p + e_i + e_j) - ll(p + e_i - e_j) - ll(p - e_i + e_j) + ll(p - e_i - e_j)) / (4 * h * h)
    assert np.linalg.inv(-H) == pytest.approx(cov, rel=1e-3)


def test_uniform_intervals_are_exact():
    rng = np.random.default_rng(5)
    hits = np.zeros(2)
    reps = 2000
    for _ in range(reps):
        x = rng.uniform(0.2, 0.9, 12)
        lo, hi, ilo, ihi = F.uniform_interval(x)
        hits += [ilo[0] <= 0.2 <= ilo[1], ihi[0] <= 0.9 <= ihi[1]]
    assert np.all(np.abs(hits / reps - 0.95) < 0.015)


def test_weights_are_written_to_sum_to_one():
    for values in ([0.33333, 0.33333, 0.33334], [0.9587, 0.0413], [1.0, 0.0], [0.12345, 0.5, 0.37655], [1 / 7] * 7):
        texts = F.simplex_texts(values)
        assert sum(Decimal(t) for t in texts) == 1
        assert all(abs(float(t) - v) <= 1e-4 for t, v in zip(texts, values))
        assert math.fsum(float(t) for t in texts) == pytest.approx(1.0, abs=1e-12)


def test_segments_are_the_sum_over_their_paths():
    """A segment's log-likelihood is the log of the sum over its paths of their products, and its expected
    counts divided by the atoms are the gradient (Fisher's identity)."""
    unit = [1 << (F.BITS * a) for a in range(4)]
    # layer 0: one state to two (c, or 1 - c with factor 1/3); layer 1: both to one, by choose branches
    seg = [([0, 0], [0, 1], [unit[0], unit[1]], [1.0, 1 / 3]),
           ([0, 1, 1], [0, 0, 0], [unit[2], unit[3], unit[2] + unit[0]], [1.0, 0.5, 0.25])]
    s = F.Segments([seg, seg[:1]], 4)
    q = np.array([0.7, 0.3, 0.4, 0.6])

    def brute(q):
        c, nc, w1, w2 = q
        first = c * w1 + nc / 3 * (0.5 * w2 + 0.25 * w1 * c)
        second = c + nc / 3
        return math.log(first) + math.log(second)

    C, ll = s.counts(q)
    assert ll == pytest.approx(brute(q), rel=1e-12)
    grad = [(brute(q + h) - brute(q - h)) / 2e-6 for h in np.eye(4) * 1e-6]
    assert C / q == pytest.approx(grad, rel=1e-6)
