"""`rdsl.Session`: a learned policy in a live dialogue, turn by turn, against real recognisers.

A robot's dialogue manager (a NAOqi or ROS node, or `rdsl serve`) makes one `Session` per
dialogue:

    session = Session("game.rdl", policy="out/policy.npz")
    step = session.start()                      # the robot's first act: say step.act.utterance
    while not step.done:
        heard = [Recognition("speech", "Answer(yes)", 0.82)]
        step = session.turn(heard)              # what the recognisers reported, or [] for silence

Each call returns a `Step`: the act the robot should perform next (name, arguments,
rendered utterance), the state, the form, the beliefs (per slot: posterior, estimate,
score), the Q-values of the allowed acts and whether the dialogue is over. There is no
simulated user: its model does not run, what only it knows does not exist, and a reward
that reads such a variable is reported as unknown (None).

Without a policy the next act is drawn among the allowed acts as `--random` does; a
wizard names the act the robot performed instead (`turn(heard, act="Confirm(done)")`),
which must be allowed where the dialogue stands. A bad input raises `SessionError`
(a `ValueError`) with a message that says what is wrong, and changes nothing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rdsl.compiler.game import CompiledGame
from rdsl.errors import RdslUserError
from rdsl.runtime import dialogue_log as L
from rdsl.runtime.agent import QAgent
from rdsl.runtime.draws import Draws
from rdsl.runtime.env import DialogueEnv, parse_channels
from rdsl.runtime.env import Recognition as Heard
from rdsl.runtime.simulate import utterance
from rdsl.runtime.train import load_policy, streams


class SessionError(ValueError, RdslUserError):
    """A call a session cannot take: an unknown act or channel, a confidence outside [0, 1], a turn
    after the end. The session is unchanged."""


@dataclass(frozen=True)
class Recognition:
    """What one recogniser reported: its channel, the user act (a label such as `Answer(yes)`,
    or a name with `args`) and its confidence. `position` is the act's place in the user's turn;
    by default a channel's k-th recognition is at position k."""

    channel: str
    act: str
    confidence: float
    args: tuple[Any, ...] | None = None
    position: int | None = None

    @classmethod
    def from_json(cls, doc: Any) -> Recognition:
        if not isinstance(doc, dict):
            raise SessionError(f"a recognition is an object with channel, act and confidence, not {doc!r:.60}")
        # "false_alarm": a log's mark on what a simulated channel heard that nobody said; a recognition all the same
        unknown = set(doc) - {"channel", "act", "confidence", "args", "position", "false_alarm"}
        if unknown:
            raise SessionError(f"a recognition has no field {sorted(unknown)[0]!r}")
        missing = [k for k in ("channel", "act", "confidence") if k not in doc]
        if missing:
            raise SessionError(f"a recognition needs '{missing[0]}'")
        return cls(doc["channel"], doc["act"], doc["confidence"], doc.get("args"), doc.get("position"))


@dataclass(frozen=True)
class Act:
    index: int
    label: str
    name: str
    args: tuple[Any, ...]
    utterance: str

    def to_json(self) -> dict:
        return {"index": self.index, "label": self.label, "name": self.name, "args": list(self.args),
                "utterance": self.utterance}


@dataclass(frozen=True)
class Step:
    """Where the dialogue stands after a call, and what the robot does next (`act`, None when over)."""

    turn: int
    act: Act | None
    state: int
    form: str
    beliefs: dict[str, dict]
    q: dict[str, float] | None  # the policy's values of the allowed acts; None without a policy
    done: bool
    goal: bool
    truncated: bool
    reward: float | None  # this turn's reward; None when it cannot be known live (or at the start)
    perceived: tuple[str, ...] = ()
    fields: dict[str, Any] = field(default_factory=dict)
    allowed: tuple[str, ...] = ()  # the acts the robot may perform now (a wizard picks among them)

    def to_json(self) -> dict:
        return {"turn": self.turn, "act": self.act.to_json() if self.act else None, "state": self.state,
                "form": self.form, "beliefs": self.beliefs, "q": self.q, "done": self.done, "goal": self.goal,
                "truncated": self.truncated, "reward": self.reward, "perceived": list(self.perceived),
                "fields": self.fields, "allowed": list(self.allowed)}


class Session:
    """One live dialogue of a compiled game; see the module's docstring."""

    def __init__(self, game: CompiledGame | str | Path, policy: QAgent | str | Path | None = None,
                 channels: str | None = "joint", seed: int = 0, max_turns: int | None = None,
                 log: str | Path | None = None, name: str = "session", policy_id: str | None = None,
                 sync: bool = True):
        """`log`: a file every turn is appended to (docs/serve.md, "Logs"), flushed and fsynced per turn.
        `policy_id` names the policy in the log (a path or a hash), so a resumed session can check it."""
        self.game = game if isinstance(game, CompiledGame) else _load_game(Path(game))
        from rdsl.runtime.command import hierarchy_refusal

        refused = hierarchy_refusal(self.game, "a live Session")
        if refused:
            raise SessionError(refused)
        if isinstance(policy, (str, Path)):
            policy_id = policy_id or str(policy)
            policy = load_policy(Path(policy), self.game)[0]
        self.agent = policy
        self.policy_id = policy_id if policy is not None else None
        self.name = name
        self.log_path = Path(log) if log is not None else None
        self.sync = sync  # False: the caller fsyncs the log (sync_log) before it answers
        self._log: L.LogWriter | None = None
        self.channels = channels or "joint"
        self.max_turns = max_turns
        try:
            self.channel_set = parse_channels(self.game, channels)
        except ValueError as e:
            raise SessionError(str(e)) from None
        self.seed = int(seed)
        self.env = DialogueEnv(self.game, self.channel_set, max_turns=max_turns, trace=True, live=True)
        m = self.game.model
        self.channel_index = {c.name: i for i, c in enumerate(m.channels)}
        self.user_index = {a.label: i for i, a in enumerate(m.user_acts)}
        self.system_index = {a.label: i for i, a in enumerate(m.system_acts)}
        self.system_labels = [a.label for a in m.system_acts]
        self.user_labels = [a.label for a in m.user_acts]
        self._next: int | None = None
        self._agent_rng: Draws | None = None  # the agent's stream, from start()
        self._started = False
        self.closed = False
        self.records: list[dict] = []

    # ------------------------------------------------------------ the API
    def start(self) -> Step:
        if self.log_path is not None and self._started:
            raise SessionError("a logged session plays one dialogue: make a new session for the next")
        env_rng, self._agent_rng = streams(self.seed)
        self.env.reset(env_rng)
        self._started = True
        self._next = self._propose()
        self.records = [self.header()]  # the log so far, as it is written
        if self.log_path is not None:
            try:
                self._log = L.LogWriter.create(self.log_path, self.records[0], sync=self.sync)
            except L.LogError as e:
                raise SessionError(str(e)) from None
        return self._step(None)

    def header(self) -> dict:
        head = L.header(self.game, session=self.name, seed=self.seed, channels=self.channels, live=True,
                        policy=self.policy_id)
        head["max_turns"] = self.env.max_turns
        return head

    def turn(self, heard: Sequence[Recognition | dict] = (), act: str | int | None = None,
             said: Sequence[str] | None = None, simulate: bool = False) -> Step:
        """The robot performed `act` (default: the act the last step proposed) and the recognisers
        reported `heard` (empty: silence); returns the next step. `said`, when a person knows it,
        is what the user actually did (user act labels): it goes into the log. With `simulate`, the
        game's channels hear `said` instead, drawing errors and confidences as the simulator does."""
        if not self._started:
            raise SessionError("the session has not started: call start() first")
        if self.closed:
            raise SessionError("the session is closed")
        if self.env.done:
            raise SessionError("the dialogue is over; start() begins a new one")
        performed = self._next if act is None else self._check_act(act)
        assert performed is not None  # start() proposed an act, and the dialogue is not over
        recognitions = self._check_heard(heard)
        said = self._check_said(said)
        if simulate and (said is None or heard):
            raise SessionError("a simulated turn takes what the user said ('said'), and no recognitions")
        spoken = utterance(self.env, "system", performed)
        if simulate:
            assert said is not None  # refused above when missing
            _, reward, done = self.env.step(performed, user_acts=[self.user_index[s] for s in said])
        else:
            _, reward, done = self.env.step(performed, heard=recognitions)
        record = L.turn_record(self.env, self.env.history[-1], spoken, said)
        if simulate:
            record["simulated"] = True  # the channels were the game's: a replay draws them again
        self.records.append(record)
        if self._log is not None:
            self._log.write(record)
        self._next = None if done else self._propose()
        return self._step(None if math.isnan(reward) else reward)

    def current(self) -> Step:
        """Where the dialogue stands, as the last call returned it."""
        last = self.env.history[-1].reward if self.env.history else math.nan
        return self._step(None if math.isnan(last) else last)

    @classmethod
    def resume(cls, path: str | Path, game: CompiledGame, policy: QAgent | None = None,
               policy_id: str | None = None, sync: bool = True) -> Session:
        """The session a log records, replayed turn by turn to where it stood, its log appended to from
        there. The log must be of this game, and of this policy."""
        path = Path(path)
        log = L.read_log(path, game)
        h = log.header
        if (h.get("policy") or None) != (policy_id if policy is not None else None):
            raise L.LogError(f"{path}:1: the session was played with policy {h.get('policy')!r}, not {policy_id!r}")
        try:
            session = cls(game, policy, channels=h.get("channels"), seed=int(h.get("seed", 0)),
                          max_turns=h.get("max_turns"), name=str(h.get("session", path.stem)), policy_id=policy_id)
            session.start()
            for r in log.turns:
                if r.get("simulated"):
                    step = session.turn([], act=r.get("act"), said=r.get("said"), simulate=True)
                else:
                    step = session.turn(r.get("heard", []), act=r.get("act"), said=r.get("said"))
                if step.state != r.get("next_state"):
                    raise L.LogError(f"{path}: turn {r['turn']} replays to state {step.state}, the log says "
                                     f"{r.get('next_state')!r}")
        except (SessionError, TypeError, ValueError) as e:
            raise L.LogError(f"{path}: does not replay: {e}") from None
        _truncate_partial_line(path)
        session.log_path = path
        session.sync = sync
        session._log = L.LogWriter(path, sync=sync)
        return session

    def sync_log(self) -> None:
        """Put what the log holds on disk (a session made with sync=False)."""
        if self._log is not None:
            self._log.sync()

    def close(self, record: bool = False) -> None:
        """No more turns. With `record`, the log says the session was closed (a restarted server
        leaves it closed)."""
        self.closed = True
        if self._log is not None:
            if record:
                self._log.write({"record": "closed", "turn": self.env.turns})
                self._log.sync()
            self._log.close()
            self._log = None

    @property
    def done(self) -> bool:
        return self._started and self.env.done

    def allowed(self) -> list[str]:
        labels = self.system_labels
        return [labels[a] for a in self.env.allowed()] if self._started and not self.env.done else []

    # ------------------------------------------------------------ checking what comes in
    def _check_act(self, act: str | int) -> int:
        if isinstance(act, bool) or not isinstance(act, (str, int)):
            raise SessionError(f"an act is a label such as {self.game.system_acts[0]!r} or an index, not {act!r:.60}")
        index = self.system_index.get(act) if isinstance(act, str) else act
        if index is None or not 0 <= index < len(self.game.system_acts):
            raise SessionError(f"unknown system act {act!r}")
        if not self.env.mask[index]:
            form = self.game.form_names[self.env.form]
            raise SessionError(f"{self.game.system_acts[index]} is not allowed in form {form}; allowed: "
                               f"{', '.join(self.allowed())}")
        return index

    def _check_heard(self, heard: Sequence[Recognition | dict]) -> list[Heard]:
        if isinstance(heard, (str, bytes, dict)) or not isinstance(heard, Sequence):
            raise SessionError("what was heard is a list of recognitions (empty for silence)")
        m, out = self.game.model, []
        counts: dict[int, int] = {}  # per channel: the recognitions so far, the next one's position
        for k, h in enumerate(heard):
            h = Recognition.from_json(h) if isinstance(h, dict) else h
            if not isinstance(h, Recognition):
                raise SessionError(f"recognition {k}: not a recognition: {h!r:.60}")
            ci = self.channel_index.get(h.channel) if isinstance(h.channel, str) else None
            if ci is None:
                raise SessionError(f"recognition {k}: unknown channel {h.channel!r}; the game's channels are "
                                   f"{', '.join(self.channel_index) or 'none'}")
            u = self._user_act(k, h)
            if u not in m.channels[ci].carries:
                raise SessionError(f"recognition {k}: channel {h.channel} does not carry {m.user_acts[u].label}")
            c = h.confidence
            if isinstance(c, bool) or not isinstance(c, (int, float)) or not 0.0 <= c <= 1.0:  # NaN fails too
                raise SessionError(f"recognition {k}: the confidence {c!r} is not a number in [0, 1]")
            position = counts.get(ci, 0) if h.position is None else h.position
            if isinstance(position, bool) or not isinstance(position, int) or not 0 <= position < 10_000:
                raise SessionError(f"recognition {k}: the position {position!r} is not a whole number from 0")
            counts[ci] = counts.get(ci, 0) + 1
            out.append(Heard(ci, -1, u, float(c), position))
        return out

    def _check_said(self, said: Sequence[str] | None) -> list[str] | None:
        if said is None:
            return None
        if isinstance(said, (str, bytes)) or not isinstance(said, Sequence):
            raise SessionError("what the user said is a list of user act labels")
        for k, label in enumerate(said):
            if not isinstance(label, str) or label not in self.user_index:
                raise SessionError(f"said {k}: unknown user act {label!r:.60}")
        return list(said)

    def _user_act(self, k: int, h: Recognition) -> int:
        if not isinstance(h.act, str):
            raise SessionError(f"recognition {k}: the act is a label such as {self.game.user_acts[0]!r}")
        args = h.args
        if args is not None and (not isinstance(args, (list, tuple)) or not all(
                isinstance(a, (str, int, float)) and not isinstance(a, bool) for a in args)):
            raise SessionError(f"recognition {k}: args is a list of the act's arguments (names or numbers), "
                               f"not {args!r:.60}")
        label = h.act if args is None else f"{h.act}({', '.join(map(str, args))})"
        u = self.user_index.get(label)
        if u is None and h.args is None and "(" not in label:
            u = self.user_index.get(label + "()")
        if u is None:
            from rdsl.diagnostics import suggest

            hint = suggest(label, list(self.user_index))
            raise SessionError(f"recognition {k}: unknown user act {label!r}" + (f"; {hint}" if hint else ""))
        return u

    # ------------------------------------------------------------ what goes out
    def _propose(self) -> int:
        env = self.env
        assert self._agent_rng is not None  # made by start()
        if self.agent is not None:
            return int(self.agent.choose(env.state, env.form, self._agent_rng, explore=False))
        acts = env.allowed()
        return int(acts[self._agent_rng.integers(len(acts))])

    def _step(self, reward: float | None) -> Step:
        env, g = self.env, self.game
        act = None
        if self._next is not None:
            a = g.model.system_acts[self._next]
            act = Act(self._next, a.label, a.name, a.args, utterance(env, "system", self._next))
        q = None
        if self.agent is not None and not env.done:
            values = self.agent.q.get(env.state)
            allowed = self.agent.allowed[env.form]
            q = {self.system_labels[a]: (float(values[i]) if values is not None else 0.0)
                 for i, a in enumerate(allowed)}
        last = env.history[-1] if env.history else None
        perceived = tuple(self.user_labels[u] for u in last.perceived) if last else ()
        return Step(env.turns, act, env.state, g.form_names[env.form], beliefs(env), q, env.done,
                    env.done and not env.truncated, env.truncated, reward, perceived, fields(env),
                    tuple(self.allowed()))


def beliefs(env: DialogueEnv) -> dict[str, dict]:
    """Per belief: each slot's posterior over its estimate node's states (None before evidence), the
    estimate and the score."""
    out = {}
    for name, tracker in env.trackers.items():
        node = next(n for n in tracker.spec.nodes if n.name == tracker.spec.estimate)
        slots: list[dict | None] = []
        for post in tracker.posteriors():
            if post is None:
                slots.append(None)
                continue
            best = int(np.argmax(post))
            slots.append({"posterior": {s: float(p) for s, p in zip(node.states, post)},
                          "estimate": node.states[best], "score": float(post[best])})
        out[name] = {"slots": slots, "estimate": list(tracker.estimate()), "score": float(tracker.score())}
    return out


def fields(env: DialogueEnv) -> dict[str, Any]:
    """The predicates' values, by field label (a sequence as a list)."""
    m = env.model
    out = {}
    assert env.ctx is not None  # a started session's environment
    for f, k in zip(m.fields, env.ctx.fields):
        v = f.domain.value(int(k))
        out[f.label] = list(v) if isinstance(v, tuple) else v
    return out


def _truncate_partial_line(path: Path) -> None:
    """Drop a last line the process did not finish writing, so the next record starts on its own line."""
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with open(path, "r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


def _load_game(path: Path) -> CompiledGame:
    if path.is_dir():
        return CompiledGame.load(path)
    from rdsl.compiler.compile import compile_file

    return compile_file(path)[0]
