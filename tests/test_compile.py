"""The compiler on the arm-imitation game (the paper's figures) and on every fixture:
masks, state ids, persistence, the CLI, warnings, lazy pgmpy, and no pickle/eval."""

from __future__ import annotations

import functools
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rdsl.compiler.compile import compile_file
from rdsl.compiler.game import FORMAT_VERSION, CompiledGame, GameFileError

ROOT = Path(__file__).resolve().parent.parent
ARM = ROOT / "games" / "arm_imitation.rdl"
FIXTURES = Path(__file__).parent / "fixtures"
FIXTURE_FILES = sorted(FIXTURES.glob("*.rdl"))
ALL_GAMES = [ARM] + FIXTURE_FILES

MOVEMENTS = ("LeftArmUp", "LeftArmDown", "RightArmUp", "RightArmDown")


@functools.cache
def compiled(path: Path):
    return compile_file(path)


@pytest.fixture(scope="module")
def arm() -> CompiledGame:
    return compiled(ARM)[0]


def field_index(game: CompiledGame) -> dict[str, int]:
    return {f.label: i for i, f in enumerate(game.model.fields)}


def assignment(game: CompiledGame, **values) -> list[int]:
    """A full assignment: every field at index 0 except the ones given by label (dots as __)."""
    idx = field_index(game)
    a = [0] * len(game.model.fields)
    for label, value in values.items():
        i = idx[label.replace("__", ".")]
        a[i] = game.model.fields[i].domain.index(value)
    return a


def run_cli(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "rdsl.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


# ================================================================= the paper's figures
def test_arm_game_has_27_forms_22_system_acts_10_user_acts(arm):
    assert arm.form_names == tuple(f"l{i:02d}" for i in range(1, 28))
    assert len(arm.system_acts) == 22
    assert len(arm.user_acts) == 10
    assert len(set(arm.system_acts)) == 22 and len(set(arm.user_acts)) == 10
    assert arm.model.forms[arm.model.goal].name == "l27"


def test_arm_act_labels_match_table_1(arm):
    for label in ("Provide(GameInstructions)", "Move(RightArmUp)", "Move(NodYes)", "Express(Failure)",
                  "Request(ContinuePlaying)", "Acknowledgement(NoPlay)", "Provide(GamePerformance)"):
        assert label in arm.system_acts, label
    for label in ("Silence()", "Confirm(ContinuePlaying)", "Move(LeftArmDown)", "Provide(YourTurn)"):
        assert label in arm.user_acts, label
    # `Move(m: Movement)` expands to one act per movement, on both sides
    assert [a for a in arm.system_acts if a.startswith("Move(")] == [f"Move({m})" for m in MOVEMENTS] + [
        "Move(NodYes)", "Move(NodNo)"]
    assert [a for a in arm.user_acts if a.startswith("Move(")] == [f"Move({m})" for m in MOVEMENTS]
    assert "Silence()" not in arm.system_acts and "Express(Failure)" not in arm.user_acts


# Field sizes from the game's declarations, by hand: Sequence = Movement[..7] holds
# sequences of 0..7 of the 4 movements; Score = 0.1 .. 1.0 step 0.1 has 10 values.
ARM_FIELD_SIZES = {
    "GameInstructions": 2,
    "PlayGame": 4,
    "Gestures.status": 5,
    "Gestures.sequence": sum(4**n for n in range(0, 8)),
    "Gestures.score": 10,
    "MatchedSequence": 2,
    "LastGesture": 3,
    "Turn": 4,
    "MaxMovements": 2,
    "NewGesture": 4,
    "GameScore.quality": 3,
    "GameScore.expression": 2,
    "TimeOut": 2,
    "GameOver": 2,
}
# Only l10..l13 bind fields (Gestures(filled, sequence, score)); every other form is one state.
ARM_BOUND = {f"l{i:02d}": ("Gestures.sequence", "Gestures.score") for i in (10, 11, 12, 13)}


def test_arm_state_counts_recomputed_independently(arm):
    assert {f.label: f.domain.size for f in arm.model.fields} == ARM_FIELD_SIZES
    assert ARM_FIELD_SIZES["Gestures.sequence"] == 21845
    # the brief says "13 fields"; there are 11 predicates with 14 fields in all (Gestures has 3,
    # GameScore 2): the product over all 14 is the figure below.
    assert len(ARM_FIELD_SIZES) == 14 and len(arm.model.predicates) == 11
    propositional = math.prod(ARM_FIELD_SIZES.values())
    relational = sum(math.prod(ARM_FIELD_SIZES[b] for b in ARM_BOUND.get(name, ())) for name in arm.form_names)
    assert propositional == 40_264_704_000
    assert relational == 873_823 == 23 + 4 * 21845 * 10
    assert arm.propositional_states == propositional
    assert arm.relational_states == relational
    idx = field_index(arm)
    for form in arm.model.forms:
        assert form.bound == tuple(idx[b] for b in ARM_BOUND.get(form.name, ())), form.name


# ================================================================= masks
def allow_lines(path: Path) -> dict[str, set[str]]:
    """The allow lines read straight from the file, `Move(_: Movement)` expanded by hand."""
    out: dict[str, set[str]] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        m = re.match(r"allow\s+([\w\s,]+?):\s*(.*)$", line.split("//")[0].strip())
        if not m:
            continue
        acts: set[str] = set()
        for act in re.findall(r"\w+\([^)]*\)", m.group(2)):
            if act == "Move(_: Movement)":
                acts.update(f"Move({mv})" for mv in MOVEMENTS)
            else:
                acts.add(act)
        for form in (f.strip() for f in m.group(1).split(",")):
            out.setdefault(form, set()).update(acts)
    return out


def mask_rows(game: CompiledGame) -> dict[str, set[str]]:
    return {name: {game.system_acts[j] for j in np.flatnonzero(game.mask[i])} for i, name in enumerate(game.form_names)}


def test_mask_shape_and_dtype(arm):
    assert arm.mask.shape == (27, 22)
    assert arm.mask.dtype == np.bool_
    assert not arm.mask.flags.writeable


def test_mask_is_exactly_the_allow_lines(arm):
    expected = allow_lines(ARM)
    assert len(expected) == 25  # every form but l04 and the goal l27
    rows = mask_rows(arm)
    for name in arm.form_names:
        assert rows[name] == expected.get(name, set()), name
    assert arm.mask.sum() == sum(len(v) for v in expected.values())


def test_mask_three_forms_by_hand(arm):
    rows = mask_rows(arm)
    assert rows["l03"] == {"Apology(ContinuePlaying)", "Acknowledgement(NoPlay)"}
    assert rows["l12"] == {"Move(NodNo)", "Request(RepeatSequence)", "Apology(GestureSequence)"}
    # Move(_: Movement): the four arm movements, not the nods
    assert rows["l18"] == {"Move(LeftArmUp)", "Move(LeftArmDown)", "Move(RightArmUp)", "Move(RightArmDown)"}
    assert rows["l04"] == set() and rows["l27"] == set()
    names = list(arm.form_names)
    acts = list(arm.system_acts)
    assert arm.mask[names.index("l01"), acts.index("Provide(GameInstructions)")]
    assert not arm.mask[names.index("l01"), acts.index("Move(NodYes)")]


# ================================================================= state ids
def test_encode_decode_round_trip(arm):
    space = arm.space
    rng = np.random.default_rng(0)
    for form in range(len(arm.form_names)):
        sizes = [arm.model.fields[b].domain.size for b in arm.model.forms[form].bound]
        cases = [tuple(0 for _ in sizes), tuple(s - 1 for s in sizes)]
        cases += [tuple(int(rng.integers(s)) for s in sizes) for _ in range(20)]
        for bindings in cases:
            sid = space.encode(form, bindings)
            assert 0 <= sid < space.n_states
            assert space.decode(sid) == (form, bindings)
    ids = set(space.offsets) | {o - 1 for o in space.offsets[1:]} | {space.n_states - 1}
    ids |= {int(x) for x in rng.integers(space.n_states, size=200)}
    for sid in ids:
        assert space.encode(*space.decode(sid)) == sid
    with pytest.raises(ValueError):
        space.decode(space.n_states)
    with pytest.raises(ValueError):
        space.encode(arm.form_names.index("l13"), (21845, 0))


def test_ids_are_dense_and_distinct_per_form(arm):
    space = arm.space
    l13 = arm.form_names.index("l13")
    assert space.offsets[l13] == 9 + 3 * 218_450
    assert space.encode(l13, (0, 0)) == space.offsets[l13]
    assert space.encode(l13, (0, 1)) == space.offsets[l13] + 1  # the last bound field is least significant
    assert space.encode(l13, (1, 0)) == space.offsets[l13] + 10
    assert space.encode(l13, (21844, 9)) == space.offsets[l13] + 218_449


def test_classify_initial_assignment_is_l01(arm):
    a = [0] * len(arm.model.fields)
    assert assignment(arm) == a
    form, sid = arm.space.classify(a)
    assert arm.form_names[form] == "l01"
    assert sid == arm.space.encode(form, ())
    assert arm.space.decode(sid) == (form, ())


def test_classify_a_filled_turn_with_missing_last_gesture_is_l13(arm):
    seq = ("RightArmUp", "LeftArmDown", "LeftArmUp")
    a = assignment(arm, Gestures__status="filled", Gestures__sequence=seq, Gestures__score=0.7,
                   LastGesture="missing", Turn="user", PlayGame="ready", GameInstructions="provided")
    form, sid = arm.space.classify(a)
    assert arm.form_names[form] == "l13"
    got_form, (seq_i, score_i) = arm.space.decode(sid)
    assert got_form == form
    fields = {f.label: f.domain for f in arm.model.fields}
    assert fields["Gestures.sequence"].value(seq_i) == seq
    assert fields["Gestures.score"].value(score_i) == 0.7
    # the same turn with the other two LastGesture values: l11 and l12; l10 never wins
    for last, name in (("correct", "l11"), ("incorrect", "l12")):
        b = list(a)
        b[field_index(arm)["LastGesture"]] = fields["LastGesture"].index(last)
        f2, sid2 = arm.space.classify(b)
        assert arm.form_names[f2] == name
        assert arm.space.decode(sid2)[1] == (seq_i, score_i)
    # the vectorised classifier agrees
    forms, ids = arm.space.classify_many(np.array([a, [0] * len(a)]))
    assert forms.tolist() == [form, arm.form_names.index("l01")]
    assert ids.tolist() == [sid, 0]


def test_other_hand_built_states(arm):
    cases = {
        "l02": dict(GameInstructions="provided"),  # PlayGame(unknown), TimeOut(no) are index 0
        "l03": dict(GameInstructions="provided", TimeOut="yes"),
        "l04": dict(GameInstructions="provided", PlayGame="no"),
        "l07": dict(GameInstructions="provided", PlayGame="ready"),  # Gestures(unfilled), Turn(none)
        "l18": dict(GameInstructions="provided", PlayGame="ready", Gestures__status="provided",
                    NewGesture="known", Turn="robot"),
        "l26": dict(GameInstructions="provided", PlayGame="ready", MaxMovements="yes", GameScore__quality="performance",
                    GameScore__expression="expressed", Turn="robot", GameOver="yes"),
    }
    for name, values in cases.items():
        form, _ = arm.space.classify(assignment(arm, **values))
        assert arm.form_names[form] == name, (name, values)
    # the goal l27 holds where l04 or the finished game does, though a more specific form is current
    l27 = arm.form_names.index("l27")
    for name in ("l04", "l26"):
        assert arm.space.holds(l27, assignment(arm, **cases[name]))
    for name in ("l02", "l07", "l18"):
        assert not arm.space.holds(l27, assignment(arm, **cases[name]))
    assert not arm.space.holds(l27, assignment(arm, **dict(cases["l26"], GameOver="no")))


# ================================================================= persistence
@pytest.mark.parametrize("path", ALL_GAMES, ids=lambda p: p.name)
def test_save_load_round_trip(path, tmp_path):
    game = compiled(path)[0]
    game.save(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["game.json", "game.npz"]
    loaded = CompiledGame.load(tmp_path)
    assert loaded == game
    assert loaded.form_names == game.form_names and loaded.system_acts == game.system_acts
    assert loaded.relational_states == game.relational_states
    assert loaded.propositional_states == game.propositional_states
    assert loaded.mask.dtype == np.bool_ and np.array_equal(loaded.mask, game.mask)
    with np.load(tmp_path / "game.npz", allow_pickle=False) as z:
        for key in z.files:
            assert z[key].dtype != object
    json.loads((tmp_path / "game.json").read_text(encoding="utf-8"))


def test_equality_notices_differences(arm, tmp_path):
    other = compiled(FIXTURES / "minimal.rdl")[0]
    assert arm != other
    flipped = arm.mask.copy()
    flipped[0, 0] = not flipped[0, 0]
    assert CompiledGame(arm.model, arm.source_hash, flipped, arm.warnings) != arm
    assert CompiledGame(arm.model, "0" * 64, arm.mask, arm.warnings) != arm
    assert CompiledGame(arm.model, arm.source_hash, arm.mask, ()) != arm


def test_loaded_arm_game_classifies_like_the_compiled_one(arm, tmp_path):
    arm.save(tmp_path)
    loaded = CompiledGame.load(tmp_path)
    a = assignment(arm, Gestures__status="filled", Gestures__sequence=("LeftArmUp",), Gestures__score=0.3,
                   LastGesture="missing", Turn="user", PlayGame="ready", GameInstructions="provided")
    assert loaded.space.classify(a) == arm.space.classify(a)
    assert loaded.space.shadowed == arm.space.shadowed


@pytest.fixture
def saved(arm, tmp_path) -> Path:
    arm.save(tmp_path / "arm")
    return tmp_path / "arm"


def expect_error(directory: Path, filename: str) -> GameFileError:
    with pytest.raises(GameFileError) as e:
        CompiledGame.load(directory)
    assert filename in str(e.value), str(e.value)
    return e.value


def test_truncated_game_json(saved):
    j = saved / "game.json"
    j.write_bytes(j.read_bytes()[: j.stat().st_size // 2])
    expect_error(saved, "game.json")


def test_game_json_not_json_or_not_utf8(saved):
    (saved / "game.json").write_bytes(b"\xff\xfe not json")
    expect_error(saved, "game.json")
    (saved / "game.json").write_text("[1, 2, 3]")
    expect_error(saved, "game.json")


def test_missing_files(saved):
    (saved / "game.npz").unlink()
    expect_error(saved, "game.npz")
    (saved / "game.json").unlink()
    expect_error(saved, "game.json")


def test_truncated_game_npz(saved):
    n = saved / "game.npz"
    n.write_bytes(n.read_bytes()[: n.stat().st_size // 2])
    expect_error(saved, "game.npz")


def test_garbage_game_npz(saved):
    (saved / "game.npz").write_bytes(b"PK\x03\x04 definitely not a zip")
    expect_error(saved, "game.npz")


def test_wrong_format_version(saved):
    j = saved / "game.json"
    doc = json.loads(j.read_text())
    doc["version"] = FORMAT_VERSION + 1
    j.write_text(json.dumps(doc))
    err = expect_error(saved, "game.json")
    assert "version" in str(err)


def test_wrong_format_name(saved):
    j = saved / "game.json"
    doc = json.loads(j.read_text())
    doc["format"] = "something-else"
    j.write_text(json.dumps(doc))
    expect_error(saved, "game.json")


def test_mismatched_hash(saved):
    j = saved / "game.json"
    doc = json.loads(j.read_text())
    doc["source_hash"] = "0" * 64
    j.write_text(json.dumps(doc))
    expect_error(saved, "game.npz")


def test_arrays_of_another_game(saved, tmp_path):
    other = compiled(FIXTURES / "minimal.rdl")[0]
    other.save(tmp_path / "minimal")
    shutil.copy(tmp_path / "minimal" / "game.npz", saved / "game.npz")
    expect_error(saved, "game.npz")  # the hashes differ
    # even with the hash made to agree, the mask's shape gives the substitution away
    j = saved / "game.json"
    doc = json.loads(j.read_text())
    doc["source_hash"] = other.source_hash
    j.write_text(json.dumps(doc))
    expect_error(saved, "game.json")


def test_unknown_type_in_model_is_refused(saved):
    j = saved / "game.json"
    doc = json.loads(j.read_text())
    doc["model"]["fields"][0] = {"@": "Popen", "args": ["touch", "/tmp/rdsl-pwned"]}
    j.write_text(json.dumps(doc))
    expect_error(saved, "game.json")
    doc["model"] = {"@": "Model"}  # a known type with its fields missing
    j.write_text(json.dumps(doc))
    expect_error(saved, "game.json")


def test_pickled_arrays_are_refused(saved, arm):
    evil = np.empty(1, dtype=object)
    evil[0] = {"a": 1}
    np.savez(saved / "game.npz", mask=evil, source_hash=np.array(arm.source_hash))
    expect_error(saved, "game.npz")


# ================================================================= the CLI
SUMMARY_KEYS = {"game", "predicates", "forms", "system_acts", "user_acts", "relational_states",
                "propositional_states", "warnings"}


def test_cli_compile_json_prints_one_object():
    r = run_cli("compile", str(ARM), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)  # the whole of stdout is one JSON object
    assert isinstance(info, dict)
    assert SUMMARY_KEYS <= set(info)
    assert info["game"] == "arm_imitation"
    assert [f["name"] for f in info["forms"]] == [f"l{i:02d}" for i in range(1, 28)]
    assert len(info["system_acts"]) == 22 and len(info["user_acts"]) == 10
    assert len(info["predicates"]) == 11
    assert info["relational_states"] == 873_823
    assert info["propositional_states"] == 40_264_704_000
    assert isinstance(info["warnings"], list) and len(info["warnings"]) == 1 and "l10" in info["warnings"][0]


@pytest.mark.parametrize("path", FIXTURE_FILES, ids=lambda p: p.name)
def test_cli_compile_json_for_fixtures(path):
    r = run_cli("compile", str(path), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    game = compiled(path)[0]
    assert info["game"] == game.name
    assert info["relational_states"] == game.relational_states
    assert info["system_acts"] == list(game.system_acts)
    assert isinstance(info["warnings"], list)


def report_forms(text: str) -> dict[str, tuple[str, str]]:
    """form -> (states, allowed acts), from the report's forms table."""
    out = {}
    for line in text.splitlines():
        m = re.match(r"\| `(\w+)` \|", line)
        if not m:
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 7:
            out[m.group(1)] = (cells[2], cells[5])
    return out


def test_cli_compile_out_dir_writes_files_and_report(arm, tmp_path):
    out = tmp_path / "build"
    r = run_cli("compile", str(ARM), "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert {p.name for p in out.iterdir()} >= {"game.json", "game.npz", "report.md"}
    assert CompiledGame.load(out) == arm
    report = (out / "report.md").read_text(encoding="utf-8")
    forms = report_forms(report)
    assert list(forms) == list(arm.form_names)
    for i, name in enumerate(arm.form_names):
        states, allowed = forms[name]
        assert states == f"{arm.space.sizes[i]:,}", name
        want = [arm.system_acts[j] for j in arm.model.allowed[i]]
        assert (allowed.split(", ") if allowed else []) == want, name
    assert forms["l13"][0] == "218,450"
    assert set(forms["l18"][1].split(", ")) == {f"Move({m})" for m in MOVEMENTS}
    for node in ("Move", "Speech", "Gesture"):
        row = rf"^\| `{node}` \| Nothing, LeftArmUp, LeftArmDown, RightArmUp, RightArmDown \|"
        assert re.search(row, report, re.M), node
    assert "`heard`" in report
    assert "873,823" in report and "40,264,704,000" in report


def test_cli_report_for_beliefs_fixture_lists_every_node(tmp_path):
    r = run_cli("compile", str(FIXTURES / "beliefs.rdl"), "-o", str(tmp_path))
    assert r.returncode == 0, r.stderr
    report = (tmp_path / "report.md").read_text(encoding="utf-8")
    for node, parents in (("True", "—"), ("Prior", "—"), ("Voice", "True"), ("Camera", "True, Prior")):
        assert re.search(rf"^\| `{node}` \| none, circle, square \| {re.escape(parents)} \|", report, re.M), node
    assert list(report_forms(report)) == ["l1", "l2"]


def test_cli_compile_reports_errors_with_exit_1(tmp_path):
    bad = tmp_path / "bad.rdl"
    bad.write_text("predicate P = {a}\nx := P(b)\nsystem Go()\nallow x: Go()\n")
    r = run_cli("compile", str(bad), "--json")
    assert r.returncode == 1
    info = json.loads(r.stdout)
    assert info["ok"] is False and info["diagnostics"][0]["severity"] == "error"


# ================================================================= warnings
def test_arm_warnings_are_only_the_shadowed_l10(arm):
    _, diags, _ = compiled(ARM)
    assert not [d for d in diags if d.is_error]
    (w,) = diags
    assert w.severity == "warning" and w.code == "shadowed"
    assert "'l10'" in w.message
    lines = ARM.read_text(encoding="utf-8").splitlines()
    assert lines[w.span.line - 1].startswith("l10 :=")
    assert len(arm.warnings) == 1 and "l10" in arm.warnings[0]["message"]


def test_l10_is_covered_by_l11_to_l13(arm):
    """Independently of the compiler's analysis: wherever l10 holds, one of l11..l13 holds,
    because LastGesture always has one of its three values, and each is more specific."""
    space = arm.space
    names = list(arm.form_names)
    l10 = names.index("l10")
    assert set(space.shadowed) - {arm.model.goal} == {l10}
    rng = np.random.default_rng(1)
    sizes = [f.domain.size for f in arm.model.fields]
    base = assignment(arm, Gestures__status="filled", Turn="user", PlayGame="ready", GameInstructions="provided")
    free = [i for i, f in enumerate(arm.model.fields)
            if f.label in ("Gestures.sequence", "Gestures.score", "LastGesture", "MatchedSequence", "NewGesture",
                           "TimeOut")]
    for _ in range(200):
        a = list(base)
        for i in free:
            a[i] = int(rng.integers(sizes[i]))
        assert space.holds(l10, a)
        form, _ = space.classify(a)
        assert names[form] in ("l11", "l12", "l13")
        assert space.coverage[form] < space.coverage[l10]


# ================================================================= lazy pgmpy
def _pgmpy_after(code: str) -> bool:
    script = (
        "import sys, io, contextlib\n"
        "import rdsl.cli\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):\n"
        "    try:\n"
        f"        {code}\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print('pgmpy' in sys.modules)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip().splitlines()[-1] == "True"


def test_help_does_not_import_pgmpy():
    assert _pgmpy_after("rdsl.cli.main(['--help'])") is False


def test_compile_without_verify_does_not_import_pgmpy(tmp_path):
    assert _pgmpy_after(f"rdsl.cli.main(['compile', {str(ARM)!r}, '--json', '-o', {str(tmp_path)!r}])") is False


def test_compile_with_verify_does_import_pgmpy():
    # the control: the probe above can see pgmpy when it is imported
    assert _pgmpy_after(f"rdsl.cli.main(['compile', {str(ARM)!r}, '--json', '--verify-networks'])") is True


def test_verify_networks_passes_on_the_arm_game():
    r = run_cli("compile", str(ARM), "--verify-networks", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["relational_states"] == 873_823
    game, diags, _ = compile_file(ARM, verify_networks=True)
    assert not [d for d in diags if d.is_error]
    assert [d.code for d in diags] == ["shadowed"]


def test_verify_networks_passes_on_the_beliefs_fixture():
    _, diags, _ = compile_file(FIXTURES / "beliefs.rdl", verify_networks=True)
    assert not [d for d in diags if d.is_error]


# ================================================================= no pickle, no eval
FORBIDDEN = re.compile(r"\bimport pickle\b|\bfrom pickle\b|\bpickle\.(loads?|dumps?)\b|allow_pickle\s*=\s*True|"
                       r"(?<![\w.])eval\(|(?<![\w.])exec\(|\bmarshal\.loads?\b|\bcloudpickle\b|\bdill\b")


def test_no_pickle_eval_or_exec_in_the_sources():
    sources = sorted((ROOT / "rdsl").rglob("*.py"))
    assert len(sources) >= 10
    hits = []
    for path in sources:
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if FORBIDDEN.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
            # `pickle` may appear only to say there is none, or as allow_pickle=False
            for m in re.finditer(r"pickle", line):
                context = line[max(0, m.start() - 12):m.end() + 6]
                if not re.search(r"allow_pickle=False|no pickle|is a pickle|not a pickle"
                                 r"|nothing a user receives is a pickle", line):
                    hits.append(f"{path.relative_to(ROOT)}:{n}: {context}")
    assert not hits, "\n".join(hits)


def test_every_np_load_refuses_pickles():
    for path in sorted((ROOT / "rdsl").rglob("*.py")):
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if "np.load(" in line:
                assert "allow_pickle=False" in line, f"{path}:{n}"


def test_the_forbidden_pattern_catches_what_it_names():
    for bad in ("import pickle", "x = pickle.loads(b)", "np.load(p, allow_pickle=True)", "eval(s)", "y = exec(code)"):
        assert FORBIDDEN.search(bad), bad
    for ok in ("ast.literal_eval(s)", "self._eval(x)", "np.load(p, allow_pickle=False)", "def evaluate(x):"):
        assert not FORBIDDEN.search(ok), ok


# ================================================================= damaged files, hashes, type mismatches
def test_deeply_nested_game_json_is_a_game_file_error(saved):
    (saved / "game.json").write_text("[" * 100_000 + "]" * 100_000)
    expect_error(saved, "game.json")


def test_deeply_nested_model_is_a_game_file_error(saved):
    j = saved / "game.json"
    doc = json.loads(j.read_text())
    doc["model"]["consts"] = []
    text = json.dumps(doc).replace('"consts": []', '"consts": ' + "[" * 600 + "]" * 600)
    json.loads(text)  # valid JSON, well within json's own nesting limit
    j.write_text(text)
    expect_error(saved, "game.json")


def test_source_hash_does_not_depend_on_how_the_path_is_spelled(tmp_path, monkeypatch):
    (tmp_path / "a.rdl").write_text("predicate A = {no, yes}\n")
    (tmp_path / "z.rdl").write_text('import "a.rdl"\nx := A(no)\ny := A(yes)\nsystem Go()\nallow x, y: Go()\n')
    monkeypatch.chdir(tmp_path)
    relative = compile_file("z.rdl")[0]
    absolute = compile_file(tmp_path / "z.rdl")[0]
    assert relative.source_hash == absolute.source_hash


_TYPE_MISMATCH = """\
predicate Phase = {start, asked, done}
var n: 0 .. 5 = 0
p1 := Phase(start)
p2 := Phase(asked)
system Ask()
allow p1, p2: Ask()
on system Ask() { BODY }
"""


def test_number_assigned_to_an_enumeration_is_an_error(tmp_path):
    from rdsl.diagnostics import RdslError

    f = tmp_path / "g.rdl"
    f.write_text(_TYPE_MISMATCH.replace("BODY", "Phase := n + 1"))
    with pytest.raises(RdslError):
        compile_file(f)


def test_symbol_assigned_to_a_number_variable_is_an_error(tmp_path):
    from rdsl.diagnostics import RdslError

    f = tmp_path / "g.rdl"
    f.write_text(_TYPE_MISMATCH.replace("BODY", "n := done"))
    with pytest.raises(RdslError):
        compile_file(f)


def test_npz_bytes_do_not_depend_on_the_clock(monkeypatch):
    import time as _time

    from rdsl.compiler.game import _npz_bytes

    arrays = {"mask": np.eye(3, dtype=bool), "source_hash": np.array("abc")}
    first = _npz_bytes(**arrays)
    later = _time.time() + 10**7
    monkeypatch.setattr(_time, "time", lambda: later)
    assert _npz_bytes(**arrays) == first
