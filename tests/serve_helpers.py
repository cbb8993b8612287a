"""A real `rdsl serve` process for the tests and the benchmark, reached at 127.0.0.1 only, with
every request bounded in time."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ARM_PATH = ROOT / "games" / "arm_imitation.rdl"
TIMEOUT = 10.0  # seconds, for any one request


class Server:
    def __init__(self, *args: str, cwd: Path = ROOT, env: dict | None = None):
        self.args = args
        self.proc = subprocess.Popen([sys.executable, "-m", "rdsl.cli", "serve", *args, "--port", "0"], cwd=cwd,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env={**os.environ, **(env or {})})
        line = self._first_line(30.0)
        m = re.search(r"http://127\.0\.0\.1:(\d+)/", line)
        if m is None:
            self.stop()
            raise RuntimeError(f"rdsl serve did not start: {line!r} {self.proc.stderr.read()[-2000:]}")
        self.url = f"http://127.0.0.1:{m.group(1)}"
        self.banner = line

    def _first_line(self, limit: float) -> str:
        import selectors

        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        if not sel.select(timeout=limit):
            return ""
        return self.proc.stdout.readline()

    def request(self, method: str, path: str, body=None, raw: bytes | None = None, headers: dict | None = None):
        """(status, parsed JSON or text)."""
        data = raw if raw is not None else (json.dumps(body).encode() if body is not None else None)
        req = urllib.request.Request(self.url + path, data=data, method=method,
                                     headers={"Content-Type": "application/json", **(headers or {})})
        try:
            with urllib.request.urlopen(req, timeout=TIMEOUT) as r:
                status, text, kind = r.status, r.read().decode(), r.headers.get("content-type", "")
        except urllib.error.HTTPError as e:
            status, text, kind = e.code, e.read().decode(), e.headers.get("content-type", "")
        return status, (json.loads(text) if kind.startswith("application/json") and text else text)

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=TIMEOUT)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=TIMEOUT)
            except subprocess.TimeoutExpired:
                self.kill()
        for f in (self.proc.stdout, self.proc.stderr):
            f.close()


MOVES = ["LeftArmUp", "LeftArmDown", "RightArmUp", "RightArmDown"]
PLAN = ["Provide(GameInstructions)", "Request(ContinuePlaying)", "Apology(ContinuePlaying)", "Acknowledgement(Play)",
        "Move(NodYes)", "Provide(MyTurn)", "Provide(SequenceAgain)", "Provide(NewMovement)", "Move(*)",
        "Provide(YourTurn)", "Request(Movement)", "Express(Success)", "Provide(GamePerformance)"]


class Child:
    """The arm game's child as a robot's recognisers report it (see tests/test_session.py)."""

    def __init__(self, rng):
        self.seq: list[str] = []
        self.memory: list[str] = []
        self.rng = rng

    def answer(self, act: str, speech: float = 0.9, gesture: float = 0.8) -> list[dict]:
        if act == "Move(NodYes)" or act[5:-1] in MOVES:
            if act[5:-1] in MOVES:
                self.seq.append(act[5:-1])
            self.memory = list(self.seq)
        if act in ("Request(ContinuePlaying)", "Apology(ContinuePlaying)"):
            return [{"channel": "speech", "act": "Confirm(ContinuePlaying)", "confidence": speech}]
        if act not in ("Request(Movement)", "Provide(YourTurn)"):
            return []
        if len(self.seq) == len(self.memory) and len(self.seq) < 7:
            self.seq.append(self.rng.choice(MOVES))
        heard = []
        for m in self.seq:
            heard += [{"channel": "speech", "act": f"Move({m})", "confidence": speech},
                      {"channel": "gesture", "act": f"Move({m})", "confidence": gesture}]
        return heard + [{"channel": "speech", "act": "Provide(YourTurn)", "confidence": speech,
                         "position": len(self.seq)}]


def wizard(allowed: list[str], rng) -> str:
    for p in PLAN:
        moves = [a for a in allowed if a[5:-1] in MOVES]
        if p == "Move(*)" and moves:
            return rng.choice(moves)
        if p in allowed:
            return p
    raise AssertionError(allowed)


def wait_until(predicate, limit: float = TIMEOUT) -> bool:
    end = time.monotonic() + limit
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False
