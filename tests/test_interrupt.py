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
QUIZ = ROOT / "games" / "quiz.rdl"
# long enough on each backend to be stopped part-way: the compiled one runs about 15 times faster
DIALOGUES = {"interp": 6000, "compiled": 120_000}
BACKENDS = ("interp", "compiled")


def args(backend: str) -> list[str]:
    return ["--dialogues", str(DIALOGUES[backend]), "--window", "100", "--seed", "11", "--backend", backend]


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a running process, from /proc (Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rdsl(*args):
    return [sys.executable, "-m", "rdsl.cli", *map(str, args)]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """Per backend: the uninterrupted run's folder, and the CPU seconds a run costs before it trains
    (start-up, compiling the game, and loading the kernel from the cache it has just filled)."""
    runs = {}
    for backend in BACKENDS:
        out = tmp_path_factory.mktemp(f"full-{backend}")
        r = subprocess.run(rdsl("train", GAME, *args(backend), "--out", out, "--json"), capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        before = os.times()
        r = subprocess.run(rdsl("train", GAME, "--dialogues", "1", "--backend", backend), capture_output=True,
                           text=True)
        assert r.returncode == 0, r.stderr
        after = os.times()
        runs[backend] = out, ((after.children_user - before.children_user)
                              + (after.children_system - before.children_system))
    return runs


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_then_resume_is_identical(tmp_path, uninterrupted, sig, code, backend):
    full, start_up = uninterrupted[backend]
    out = tmp_path / "run"
    proc = subprocess.Popen(rdsl("train", GAME, *args(backend), "--out", out, "--json"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    # signal once it is training: start-up costs `start_up` CPU seconds, the training several seconds
    deadline = time.monotonic() + 60
    while proc.poll() is None and cpu_seconds(proc.pid) < start_up + 1.0 and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr
    assert f"resume with: rdsl train {GAME} --resume {out}" in stderr
    assert not (out / "policy.npz").exists(), "an interrupted run must not leave a policy that looks complete"
    with np.load(out / "checkpoint.npz", allow_pickle=False) as z:
        done = json.loads(str(z["meta"]))["done"]
    assert 0 < done < DIALOGUES[backend]

    r = subprocess.run(rdsl("train", GAME, "--resume", out, "--json", "--backend", backend), capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["dialogues"] == DIALOGUES[backend]
    for name in ("policy.npz", "curve.csv", "summary.json"):
        assert (out / name).read_bytes() == (full / name).read_bytes(), name
    assert not (out / "checkpoint.npz").exists(), "a finished run removes its checkpoint"


def test_resume_refuses_another_games_checkpoint(tmp_path, uninterrupted):
    from rdsl.compiler.compile import compile_file
    from rdsl.runtime.agent import Settings
    from rdsl.runtime.train import save_checkpoint, train

    game, _, _ = compile_file(ROOT / "games" / "quiz.rdl")
    stopped = train(game, Settings.from_game(game, dialogues=50), seed=0,
                    should_stop=iter([False] * 5 + [True]).__next__)
    save_checkpoint(tmp_path / "checkpoint.npz", game, stopped)
    r = subprocess.run(rdsl("train", GAME, "--resume", tmp_path), capture_output=True, text=True)
    assert r.returncode == 1
    assert f"{tmp_path / 'checkpoint.npz'}: made for another game" in r.stderr
    assert "Traceback" not in r.stderr


def test_resume_without_a_checkpoint_says_so(tmp_path):
    r = subprocess.run(rdsl("train", GAME, "--resume", tmp_path), capture_output=True, text=True)
    assert r.returncode == 1
    assert "no checkpoint here" in r.stderr


def test_resume_with_other_settings_says_what_it_does(tmp_path, capsys):
    """A flag that would change the run being continued is a usage error that names it; the same value is fine."""
    from rdsl.cli import main
    from rdsl.compiler.compile import compile_file
    from rdsl.runtime.agent import Settings
    from rdsl.runtime.train import save_checkpoint, train

    game = compile_file(QUIZ)[0]
    stop = iter([False] * 10 + [True] * 1000)
    result = train(game, Settings.from_game(game, dialogues=40), seed=2, should_stop=lambda: next(stop))
    save_checkpoint(tmp_path / "checkpoint.npz", game, result, window=5)
    capsys.readouterr()
    assert main(["train", str(QUIZ), "--resume", str(tmp_path), "--seed", "5", "--dialogues", "99"]) == 2
    err = capsys.readouterr().err
    assert "--seed 5, the run's seed is 2" in err and "--dialogues 99, the run's is 40" in err
    assert (tmp_path / "checkpoint.npz").exists()
    assert main(["train", str(QUIZ), "--resume", str(tmp_path), "--seed", "2", "--json"]) == 0
    assert not (tmp_path / "checkpoint.npz").exists()


def test_count_flags_have_the_languages_bounds(capsys):
    from rdsl.cli import main

    for argv, message in ((["train", str(QUIZ), "--dialogues", "1000000000000"], "is more than 100,000,000"),
                          (["train", str(QUIZ), "--max-turns", "2000000"], "is more than 1,000,000"),
                          (["train", str(QUIZ), "--seed", str(2**64)], "a seed is 0 or more, below 2**63"),
                          (["train", str(QUIZ), "--out", ""], "argument --out: an empty value"),
                          (["train", str(QUIZ), "--channels", " "], "argument --channels: an empty value"),
                          (["evaluate", str(QUIZ), "--random", "--seeds", "100000"], "is more than 10,000")):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2 and message in capsys.readouterr().err


def children_of(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        try:
            if d.isdigit() and Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[1] == str(pid):
                out.append(int(d))
        except OSError:
            pass
    return out


def running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("command, backend", [("experiment", "interp"), ("experiment", "compiled"),
                                              ("sweep", "interp")])
def test_on_sigterm_what_finished_is_written_and_no_worker_is_left(tmp_path, command, backend):
    """Issue 15, item 6: the parent used to die with -15, write nothing, and leave its workers at 100% CPU."""
    out = tmp_path / "exp"
    p = subprocess.Popen([sys.executable, "-m", "rdsl.cli", command, str(QUIZ), "--dialogues",
                          "200000" if backend == "compiled" else "20000", "--seeds", "10", "--jobs", "2",
                          "--backend", backend, "--out", str(out), "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    deadline = time.monotonic() + 120
    kids: list[int] = []
    while time.monotonic() < deadline and p.poll() is None:  # until some runs are done: the CPU time says so
        kids = children_of(p.pid) or kids
        if cpu_seconds(p.pid) + sum(cpu_seconds(k) for k in kids if running(k)) > 8:
            break
        time.sleep(0.2)
    assert p.poll() is None, "the experiment finished before it could be stopped"
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143, err
    assert "interrupted after" in err and "Traceback" not in err
    time.sleep(0.5)
    assert not [k for k in kids if running(k)], "a worker is still running"
    doc = json.loads((out / "results.json").read_text())
    assert doc["interrupted"] is True and doc["complete"] is False
    if command == "experiment":
        assert sum(len(c["seeds"]) for c in doc["conditions"].values()) < 30
    else:
        assert doc["finished"] < doc["tasks"] == 30 and not doc["failures"]  # stopped runs are not failures
