"""Nothing lost, nothing run: limits on game files, damaged or foreign policies, atomic writes."""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from rdsl.compiler.compile import compile_file
from rdsl.compiler.game import _atomic_write, _npz_bytes
from rdsl.runtime import train as T
from rdsl.runtime.agent import Settings

ROOT = Path(__file__).resolve().parent.parent
ARM = ROOT / "games" / "arm_imitation.rdl"


def rdsl(*args):
    return subprocess.run([sys.executable, "-m", "rdsl.cli", *map(str, args)], capture_output=True, text=True)


def test_a_10_mb_file_is_refused_with_a_diagnostic(tmp_path):
    big = tmp_path / "big.rdl"
    big.write_text(ARM.read_text() + "\n// " + "x" * (10 * 1024 * 1024) + "\n")
    r = rdsl("check", big)
    assert r.returncode == 1
    assert f"{big}:1:1: error: the file is larger than the limit of 4 MiB" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    game, _, _ = compile_file(ARM)
    result = T.train(game, Settings.from_game(game, dialogues=60), seed=2)
    path = tmp_path_factory.mktemp("policy") / "policy.npz"
    T.save_policy(path, game, result)
    return game, path


def _rewrite_meta(src: Path, dst: Path, **changes) -> None:
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: np.array(z[k]) for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    meta.update(changes)
    arrays["meta"] = np.array(json.dumps(meta))
    dst.write_bytes(_npz_bytes(**arrays))


def test_a_policy_loads_back_equal(policy):
    game, path = policy
    agent, meta = T.load_policy(path, game)
    assert meta["source_hash"] == game.source_hash and meta["format"] == T.POLICY_FORMAT
    assert agent.q, "the trained values came back"


def test_a_truncated_policy_names_the_file(policy, tmp_path):
    game, path = policy
    cut = tmp_path / "cut.npz"
    cut.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(T.PolicyError, match=r"cut\.npz: not a readable policy"):
        T.load_policy(cut, game)


def test_a_corrupted_policy_names_the_file(policy, tmp_path):
    game, path = policy
    data = bytearray(path.read_bytes())
    data[len(data) // 3: len(data) // 3 + 64] = b"\x00" * 64
    bad = tmp_path / "flipped.npz"
    bad.write_bytes(bytes(data))
    with pytest.raises(T.PolicyError, match=r"flipped\.npz"):
        T.load_policy(bad, game)


def test_a_newer_policy_format_is_refused(policy, tmp_path):
    game, path = policy
    newer = tmp_path / "newer.npz"
    _rewrite_meta(path, newer, version=T.POLICY_VERSION + 1)
    with pytest.raises(T.PolicyError, match=rf"newer\.npz: policy format version {T.POLICY_VERSION + 1}"):
        T.load_policy(newer, game)


def test_a_changed_game_refuses_the_old_policy(policy, tmp_path):
    _, path = policy
    changed = tmp_path / "changed.rdl"
    changed.write_text(ARM.read_text().replace("turn -1", "turn -2"))
    game, _, _ = compile_file(changed)
    with pytest.raises(T.PolicyError, match="trained on another game or another version of it"):
        T.load_policy(path, game)
    r = rdsl("simulate", changed, "--policy", path)
    assert r.returncode == 1 and str(path) in r.stderr and "Traceback" not in r.stderr


def test_policies_hold_no_pickle(policy):
    _, path = policy
    with zipfile.ZipFile(path) as z:
        for name in z.namelist():
            header = z.read(name)[:128]
            assert b"'descr': '|O'" not in header, f"{name} is an object array"
    with np.load(path, allow_pickle=False) as z:  # raises if any member needed pickle
        [np.array(z[k]) for k in z.files]


class Boom(Exception):
    pass


def test_a_write_that_fails_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "policy.npz"
    target.write_bytes(b"the old, complete policy")

    def failing_fsync(fd):
        raise Boom("the disk went away")

    monkeypatch.setattr(os, "fsync", failing_fsync)
    with pytest.raises(Boom):
        _atomic_write(target, b"half of a new policy")
    assert target.read_bytes() == b"the old, complete policy"
    assert [p.name for p in tmp_path.iterdir()] == ["policy.npz"]


def test_game_files_run_no_code():
    import re

    forbidden = re.compile(r"\beval\(|\bexec\(|\bpickle\.(load|dump)|allow_pickle=True|\bimport pickle\b")
    hits = [f"{p}:{i}" for p in (ROOT / "rdsl").rglob("*.py")
            for i, line in enumerate(p.read_text().splitlines(), 1) if forbidden.search(line)]
    assert hits == []
