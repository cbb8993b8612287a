"""A worker that the OOM killer (here: SIGKILL) takes fails only the task it was running; the
tasks that had not started, and those of other workers, run again and give their usual results."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest

from rdsl.runtime.agent import Settings
from rdsl.runtime.experiment import WORKER_DIED, run_local

from runtime_helpers import game

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL (POSIX)")


def killer(workdir: Path, victim: int, stop: threading.Event, kills: list[int]) -> None:
    """SIGKILL whichever worker starts task `victim`, each time one does (polls for 120 s at most)."""
    deadline, seen = time.monotonic() + 120, set()
    while not stop.is_set() and time.monotonic() < deadline:
        for mark in workdir.glob(f"*/started/{victim}"):
            try:
                pid = int(mark.read_text() or 0)
            except (OSError, ValueError):
                continue
            if pid and pid not in seen:
                seen.add(pid)
                try:
                    os.kill(pid, signal.SIGKILL)
                    kills.append(pid)
                except ProcessLookupError:
                    pass
        time.sleep(0.01)


def test_a_killed_worker_fails_only_its_own_task(tmp_path):
    g = game("arm")
    long, short = Settings(dialogues=4000, max_turns=80), Settings(dialogues=150, max_turns=80)
    items = [(long, "joint", 0)] + [(short, c, s) for c in ("joint", "speech") for s in (1, 2, 3)]
    stop, kills = threading.Event(), []
    watcher = threading.Thread(target=killer, args=(tmp_path, 0, stop, kills), daemon=True)
    watcher.start()
    try:
        outcomes = run_local(g, items, jobs=2, workdir=tmp_path, backend="interp")
    finally:
        stop.set()
        watcher.join(5)
    assert len(kills) == 2  # in the pool, and again when it ran alone
    assert outcomes[0].error == WORKER_DIED
    assert all(o.ok for o in outcomes[1:]), [o.error for o in outcomes[1:]]
    # the tasks that were rerun give what they give in a run that lost no worker
    again = run_local(g, items[1:], jobs=1, backend="interp")
    for o, a in zip(outcomes[1:], again):
        assert o.rewards.tobytes() == a.rewards.tobytes() and o.turns.tobytes() == a.turns.tobytes()
