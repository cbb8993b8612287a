"""Files we load are bounded and validated (issue 15, item 8): policies and checkpoints read only the
members their format names, each bounded before it is inflated; every field of a checkpoint is
checked; a random stream's bit generator comes from an allow-list; a tampered compiled game is a
GameFileError wherever it is loaded. And files take the user's umask (item 7)."""

from __future__ import annotations

import copy
import json
import os
import random
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from rdsl.cli import main
from rdsl.compiler.compile import compile_file
from rdsl.compiler.game import GameFileError
from rdsl.runtime.agent import Settings
from rdsl.runtime.train import PolicyError, load_checkpoint, load_policy, save_checkpoint, save_policy, train

ROOT = Path(__file__).resolve().parent.parent
QUIZ = ROOT / "games" / "quiz.rdl"


@pytest.fixture(scope="module")
def quiz():
    return compile_file(QUIZ)[0]


@pytest.fixture(scope="module")
def policy(quiz, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("policy") / "policy.npz"
    save_policy(path, quiz, train(quiz, Settings.from_game(quiz, dialogues=50), seed=0))
    return path


def with_zeros(src: Path, dst: Path, name: str, mib: int) -> None:
    """`src` with one more member of `mib` MiB of zeros, deflated: written a MiB at a time, never held whole."""
    shutil.copy(src, dst)
    chunk = b"\0" * (1 << 20)
    with zipfile.ZipFile(dst, "a", compression=zipfile.ZIP_DEFLATED) as zf, zf.open(name, "w", force_zip64=True) as f:
        for _ in range(mib):
            f.write(chunk)


def peak_rss_mb(code: str) -> float:
    out = subprocess.run([sys.executable, "-c", code + "\nimport resource\nprint(resource.getrusage("
                          "resource.RUSAGE_SELF).ru_maxrss / 1024)"], capture_output=True, text=True, cwd=ROOT,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return float(out.stdout.strip().splitlines()[-1])


def test_an_extra_member_is_never_inflated(policy, tmp_path):
    bomb = tmp_path / "bomb.npz"
    with_zeros(policy, bomb, "extra.npy", 400)  # 400 MiB of zeros, about 0.4 MB deflated
    assert bomb.stat().st_size < 2 << 20
    load = (f"from pathlib import Path\nfrom rdsl.compiler.compile import compile_file\n"
            f"from rdsl.runtime.train import load_policy\ng = compile_file({str(QUIZ)!r})[0]\n")
    base = peak_rss_mb(load + f"load_policy(Path({str(policy)!r}), g)")
    bombed = peak_rss_mb(load + f"load_policy(Path({str(bomb)!r}), g)")
    assert bombed - base < 50, (base, bombed)


def test_a_named_member_larger_than_the_game_allows_is_refused_before_it_is_read(policy, quiz, tmp_path):
    big = tmp_path / "big.npz"
    with zipfile.ZipFile(policy) as src, zipfile.ZipFile(big, "w", compression=zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if info.filename != "q.npy":
                dst.writestr(info, src.read(info))
        dst.writestr("q.npy", b"\0" * (64 << 20))
    with pytest.raises(PolicyError, match=r"big.npz: not a readable policy: its 'q' holds 67,108,864 bytes, more than"):
        load_policy(big, quiz)


@pytest.fixture
def checkpoint(quiz, tmp_path) -> Path:
    stop = iter([False] * 20 + [True] * 1000)
    result = train(quiz, Settings.from_game(quiz, dialogues=100), seed=0, should_stop=lambda: next(stop),
                   backend="interp")
    assert not result.complete
    save_checkpoint(tmp_path / "checkpoint.npz", quiz, result, window=10)
    return tmp_path / "checkpoint.npz"


def rewrite(path: Path, meta=None, **arrays) -> None:
    with np.load(path, allow_pickle=False) as z:
        members = {k: np.array(z[k]) for k in z.files}
    if meta is not None:
        members["meta"] = np.array(json.dumps(meta))
    members.update(arrays)
    np.savez(path.with_suffix(".tmp.npz"), **members)
    os.replace(path.with_suffix(".tmp.npz"), path)


def meta_of(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return json.loads(str(z["meta"]))


CRAFTED = {
    "alpha NaN": (lambda m: m["settings"].update(alpha=float("nan")), "alpha nan is not a number in [0, 1]"),
    "max_turns 0": (lambda m: m["settings"].update(max_turns=0), "max_turns 0 is not a whole number from 1"),
    "a setting too many": (lambda m: m["settings"].update(beta=1), "settings must have exactly the fields"),
    "done past the dialogues": (lambda m: m.update(done=10 ** 9), "done 1000000000 is not a count of dialogues"),
    "a negative seed": (lambda m: m.update(seed=-3), "seed -3 is not a whole number from 0"),
    "unknown channels": (lambda m: m.update(channels="telepathy"), "telepathy"),
    "a callable by name": (lambda m: m["env_draws"]["bit_generator"].update(bit_generator="seterr"),
                           "'seterr' is not one of numpy's bit generators"),
    "a stream position out of range": (lambda m: m["agent_draws"].update(i=10 ** 6), "position is out of range"),
    "a draw outside [0, 1]": (lambda m: m["env_draws"]["u"].__setitem__(0, 7.5) if m["env_draws"]["u"] else
                              m["env_draws"].update(u=[7.5], i=0), "7.5 is not a draw in [0, 1]"),
}


@pytest.mark.parametrize("case", sorted(CRAFTED))
def test_every_field_of_a_checkpoint_is_checked(case, quiz, checkpoint, capsys):
    change, message = CRAFTED[case]
    meta = meta_of(checkpoint)
    change(meta)
    rewrite(checkpoint, meta)
    with pytest.raises(PolicyError) as e:
        load_checkpoint(checkpoint, quiz)
    assert str(checkpoint) in str(e.value) and message in str(e.value)
    assert main(["train", str(QUIZ), "--resume", str(checkpoint.parent)]) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.parametrize("change, message", [
    (lambda z: {"rewards": np.zeros(3)}, "rewards and turns do not hold one number for each"),
    (lambda z: {"q": np.zeros((2, 2))}, "q has the shape"),
    (lambda z: {"states": z["states"][::-1].copy()}, "states are not distinct state ids of the game, in order"),
    (lambda z: {"turns": np.full(len(z["turns"]), 10 ** 7)}, "a dialogue's turns lie outside 1 to max_turns"),
    (lambda z: {"trace_codes": np.full(len(z["trace_codes"]), 10 ** 6)}, "the trace names states or acts"),
])
def test_every_array_of_a_checkpoint_is_checked(change, message, quiz, checkpoint):
    with np.load(checkpoint, allow_pickle=False) as z:
        arrays = change({k: np.array(z[k]) for k in z.files})
    rewrite(checkpoint, None, **arrays)
    with pytest.raises(PolicyError, match=message):
        load_checkpoint(checkpoint, quiz)


def test_a_policy_with_a_non_finite_value_is_refused(policy, quiz, tmp_path):
    bad = tmp_path / "policy.npz"
    shutil.copy(policy, bad)
    with np.load(bad, allow_pickle=False) as z:
        q, states = np.array(z["q"]), np.array(z["states"])
    form = quiz.space.forms_of(states[:1])[0]
    q[0, np.flatnonzero(quiz.mask[form])[0]] = np.inf
    rewrite(bad, None, q=q)
    with pytest.raises(PolicyError, match="a value of an allowed act is not finite"):
        load_policy(bad, quiz)


def test_a_tampered_compiled_game_is_a_game_file_error_wherever_it_is_loaded(quiz, tmp_path):
    """60 compiled games, each with one value of game.json replaced at random: each loads and runs a few
    turns, or is refused with a GameFileError; nothing else escapes."""
    pytest.importorskip("gymnasium")
    from rdsl.envs import DialogueGymEnv

    quiz.save(tmp_path / "good")
    doc = json.loads((tmp_path / "good" / "game.json").read_text())

    def leaves(x, path=()):
        if isinstance(x, dict):
            for k, v in x.items():
                yield from leaves(v, path + (k,))
        elif isinstance(x, list):
            for i, v in enumerate(x):
                yield from leaves(v, path + (i,))
        else:
            yield path

    paths = list(leaves(doc))
    rng = random.Random(15)
    refused = 0
    for k in range(60):
        d = copy.deepcopy(doc)
        where = rng.choice(paths)
        node = d
        for key in where[:-1]:
            node = node[key]
        node[where[-1]] = rng.choice(["zz", -5, 10 ** 6, None, [1, 2], {"@": "Span"}, 0.5, True])
        folder = tmp_path / f"t{k}"
        folder.mkdir()
        (folder / "game.json").write_text(json.dumps(d))
        shutil.copy(tmp_path / "good" / "game.npz", folder / "game.npz")
        try:
            env = DialogueGymEnv(str(folder))
            env.reset(seed=0)
            for _ in range(5):
                _, _, done, cut, _ = env.step(int(np.flatnonzero(env.action_masks())[0]))
                if done or cut:
                    break
        except GameFileError:
            refused += 1
    assert refused > 20  # most single changes are caught on loading; the others change nothing that runs


def test_files_take_the_users_umask(quiz, tmp_path):
    code = ("import os; os.umask(0o022)\nfrom rdsl.cli import main\n"
            f"raise SystemExit(main(['train', {str(QUIZ)!r}, '--dialogues', '20', '--out', {str(tmp_path / 'o')!r},"
            " '--json']))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    for name in ("policy.npz", "curve.csv", "summary.json"):
        assert (tmp_path / "o" / name).stat().st_mode & 0o777 == 0o644, name


def test_a_set_of_outputs_written_half_way_is_never_taken_for_one_run(tmp_path, capsys):
    """Item 7: the last file of a set (summary.json, results.json, evaluation.json) carries the hashes of the
    others; a folder with a new policy.npz beside an old curve.csv and summary.json is refused by name."""
    from rdsl.faces.report import ReportError, build

    out = tmp_path / "run"
    assert main(["train", str(QUIZ), "--dialogues", "60", "--seed", "1", "--out", str(out), "--json"]) == 0
    old = {name: (out / name).read_bytes() for name in ("curve.csv", "summary.json")}
    build(out)  # one run's set: reported
    # a second run dies after its policy: the new policy.npz sits beside the old curve and summary
    assert main(["train", str(QUIZ), "--dialogues", "60", "--seed", "2", "--out", str(tmp_path / "other"),
                 "--json"]) == 0
    shutil.copy(tmp_path / "other" / "policy.npz", out / "policy.npz")
    assert {name: (out / name).read_bytes() for name in old} == old
    with pytest.raises(ReportError, match=r"policy.npz is not the file summary.json was written with"):
        build(out)
    recorded = json.loads((out / "summary.json").read_text())["files"]
    assert set(recorded) == {"policy.npz", "curve.csv", "policy_usage.npz"}
