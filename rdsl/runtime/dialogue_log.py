"""Dialogue logs: one JSONL format for simulated dialogues and live sessions (docs/serve.md, "Logs").

A log is a file of JSON lines. Its first record says what was played:

    {"record": "dialogue", "format": "rdsl-log", "version": 1, "game": "quiz",
     "source_hash": "…", "structure_hash": "…", "session": "000001", "seed": 0, "channels": "joint", "live": true,
     "policy": "policy.npz" | null, "max_turns": 20}

Then one record per turn, in order:

    {"record": "turn", "turn": 1, "state": 0, "form": "f01", "act": "Ask(Capital)",
     "utterance": "…", "said": ["Answer(Rome)"] | null, "heard": [{"channel": "speech",
     "act": "Answer(Rome)", "confidence": 0.82, "position": 0}, …], "perceived": ["…"],
     "reward": -1.0 | null, "next_state": 3, "next_form": "f02", "done": false, "truncated": false}

`said` is what the user did, where it is known: always in simulation, in a live session
only when a person annotates it. `heard` is every recognition with its channel and
confidence; a simulated channel's false alarm (docs/language.md, section 12), which nobody
said, is at a position after the said acts and has `"false_alarm": true`. A log replays: the game, seed
and channels of its first record and the acts
and recognitions of its turns give the same states again (`Session.resume`)."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rdsl.compiler.game import CompiledGame
from rdsl.errors import RdslUserError
from rdsl.runtime.env import FALSE_ALARM, DialogueEnv, TurnRecord

FORMAT = "rdsl-log"
_FALSE_ALARM = {FALSE_ALARM: {"false_alarm": True}}  # the mark of a recognition nobody said
VERSION = 1


class LogError(RdslUserError):
    """A log that cannot be read or replayed; the message names the file and line."""


def header(game: CompiledGame, *, session: str, seed: int, channels: str, live: bool,
           policy: str | None = None) -> dict:
    return {"record": "dialogue", "format": FORMAT, "version": VERSION, "game": game.name,
            "source_hash": game.source_hash, "structure_hash": game.structure_hash, "session": session, "seed": seed,
            "channels": channels, "live": live, "policy": policy}


def turn_record(env: DialogueEnv, rec: TurnRecord, utterance: str, said: list[str] | None) -> dict:
    """The record of `env`'s last turn (`rec`), which took it to where it stands."""
    m = env.model
    return {
        "record": "turn", "turn": env.turns, "state": rec.state, "form": m.forms[rec.form].name,
        "act": m.system_acts[rec.act].label, "utterance": utterance, "said": said,
        "heard": [{"channel": m.channels[r.channel].name, "act": m.user_acts[r.heard].label,
                   "confidence": r.confidence, "position": r.position, **_FALSE_ALARM.get(r.said, {})}
                  for r in rec.recognitions],
        "perceived": [m.user_acts[u].label for u in rec.perceived],
        "reward": None if math.isnan(rec.reward) else rec.reward,
        "next_state": env.state, "next_form": m.forms[env.form].name, "done": env.done, "truncated": env.truncated,
    }


class LogWriter:
    """Appends records to one file, each flushed and fsynced before `write` returns: a record
    written is a record kept, whatever happens to the process next. With `sync=False`, `write`
    only flushes, and the caller fsyncs (`sync()`) before it tells anyone the turn was taken."""

    def __init__(self, path: Path, sync: bool = True):
        self.path = path
        self.sync_each = sync
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(path, "ab")  # noqa: SIM115  # held for the session's life; close() closes it

    @classmethod
    def create(cls, path: Path, first: dict, sync: bool = True) -> LogWriter:
        """A new log whose first record is `first`: the file appears whole, header and all (written
        aside, fsynced, then linked into place), and never over an existing log."""
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as f:
            f.write(json.dumps(first, sort_keys=True, allow_nan=False).encode("utf-8") + b"\n")
            f.flush()
            os.fsync(f.fileno())
        try:
            os.link(tmp, path)  # fails if a log is there already: it is never overwritten
        except FileExistsError:
            raise LogError(f"{path}: a log is already there") from None
        finally:
            tmp.unlink(missing_ok=True)
        _sync_dir(path.parent)
        return cls(path, sync)

    def write(self, record: dict) -> None:
        self._f.write(json.dumps(record, sort_keys=True, allow_nan=False).encode("utf-8") + b"\n")
        self._f.flush()
        if self.sync_each:
            os.fsync(self._f.fileno())

    def sync(self) -> None:
        if not self._f.closed:
            os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()


@dataclass
class Log:
    path: Path
    header: dict
    turns: list[dict]
    closed: bool = False  # a {"record": "closed"} after the turns: the session was ended by hand

    @property
    def done(self) -> bool:
        return bool(self.turns) and bool(self.turns[-1].get("done"))


def read_log(path: Path, game: CompiledGame | None = None) -> Log:
    """A log's records. A last line cut short (the process died while writing it) is dropped: its
    turn was never answered. Anything else malformed is a LogError naming the line."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise LogError(f"{path}: cannot read ({e.strerror})") from None
    lines = data.split(b"\n")
    if not data.endswith(b"\n"):
        lines.pop()  # a last line without its newline was cut short: its turn was never answered
    records = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise LogError(f"{path}:{n}: not a JSON record") from None
    if not records or not isinstance(records[0], dict) or records[0].get("format") != FORMAT:
        raise LogError(f"{path}:1: not an rdsl log (its first record is not an '{FORMAT}' header)")
    head = records[0]
    if head.get("version") != VERSION:
        raise LogError(f"{path}:1: log format version {head.get('version')!r} is not {VERSION}")
    if game is not None and head.get("source_hash") != game.source_hash:
        raise LogError(f"{path}:1: a log of {head.get('game')!r} as another text was compiled, not of this "
                       f"{game.name!r}")
    turns = [r for r in records[1:] if isinstance(r, dict) and r.get("record") == "turn"]
    for k, r in enumerate(turns, 1):
        if r.get("turn") != k:
            raise LogError(f"{path}: turn records out of order (record {k} says turn {r.get('turn')!r})")
    closed = any(isinstance(r, dict) and r.get("record") == "closed" for r in records[1:])
    return Log(path, head, turns, closed)


def _sync_dir(directory: Path) -> None:
    """The folder's entry for a new file on disk too (POSIX; a no-op where folders cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def iter_logs(directory: Path) -> Iterator[Path]:
    yield from sorted(p for p in directory.glob("*.jsonl") if p.is_file())


def heard_of(record: dict) -> list[dict[str, Any]]:
    return [dict(h) for h in record.get("heard", [])]
