"""SIGINT or SIGTERM during `rdsl train` leaves a checkpoint; `--resume` ends byte-identical to an uninterrupted run."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
GAME = ROOT / "games" / "arm_imitation.rdl"
DIALOGUES = 6000
ARGS = ["--dialogues", str(DIALOGUES), "--window", "100", "--seed", "11"]


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a running process, from /proc (Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rdsl(*args):
    return [sys.executable, "-m", "rdsl.cli", *map(str, args)]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    r = subprocess.run(rdsl("train", GAME, *ARGS, "--out", out, "--json"), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_then_resume_is_identical(tmp_path, uninterrupted, sig, code):
    out = tmp_path / "run"
    proc = subprocess.Popen(rdsl("train", GAME, *ARGS, "--out", out, "--json"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    # signal once it is training: compiling costs about 0.5 s of CPU, the training several seconds
    deadline = time.monotonic() + 60
    while proc.poll() is None and cpu_seconds(proc.pid) < 1.5 and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr
    assert f"resume with: rdsl train {GAME} --resume {out}" in stderr
    assert not (out / "policy.npz").exists(), "an interrupted run must not leave a policy that looks complete"
    with np.load(out / "checkpoint.npz", allow_pickle=False) as z:
        done = json.loads(str(z["meta"]))["done"]
    assert 0 < done < DIALOGUES

    r = subprocess.run(rdsl("train", GAME, "--resume", out, "--json"), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["dialogues"] == DIALOGUES
    for name in ("policy.npz", "curve.csv", "summary.json"):
        assert (out / name).read_bytes() == (uninterrupted / name).read_bytes(), name
    assert not (out / "checkpoint.npz").exists(), "a finished run removes its checkpoint"


def test_resume_refuses_another_games_checkpoint(tmp_path, uninterrupted):
    from rdsl.compiler.compile import compile_file
    from rdsl.runtime.agent import Settings
    from rdsl.runtime.train import save_checkpoint, train

    game, _, _ = compile_file(ROOT / "games" / "quiz.rdl")
    stopped = train(game, Settings.from_game(game, dialogues=50), seed=0, should_stop=iter([False] * 5 + [True]).__next__)
    save_checkpoint(tmp_path / "checkpoint.npz", game, stopped)
    r = subprocess.run(rdsl("train", GAME, "--resume", tmp_path), capture_output=True, text=True)
    assert r.returncode == 1
    assert f"{tmp_path / 'checkpoint.npz'}: made for another game" in r.stderr
    assert "Traceback" not in r.stderr


def test_resume_without_a_checkpoint_says_so(tmp_path):
    r = subprocess.run(rdsl("train", GAME, "--resume", tmp_path), capture_output=True, text=True)
    assert r.returncode == 1
    assert "no checkpoint here" in r.stderr
