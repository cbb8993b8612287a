"""`rdsl fit GAME LOGS... [-o FITTED.rdl] [--json]`: the simulator's numbers, estimated from logged dialogues.

From dialogue logs (rdsl.runtime.dialogue_log, `rdsl-log` version 1) of a game, this estimates, each
with a 95% interval and the number of observations behind it (docs/fit.md):

- each channel's error rate (`channel.NAME.error`): every recognition of an act the user is known to
  have performed, on a channel that may mishear that act as another (rdsl.compiler.program, Channel
  `confusions`), is right or wrong; Clopper-Pearson interval;
- a channel's miss rate and false alarm rate (`channel.NAME.miss`, `.false_alarm`), where it declares them:
  a said act it carries with no recognition by it at its position is missed; a recognition at a position
  after the said acts is a false alarm (per channel and turn); Clopper-Pearson. Rates written as
  expressions, confusion rows and `confidence … when` are not fitted (nor, beside `confidence … when`,
  the channel's plain pair), each named with the reason;
- each channel's confidence distributions for right and wrong recognitions
  (`channel.NAME.confidence.right`, `.wrong`): Beta by maximum likelihood with Wald intervals from
  the Fisher information (on the log scale of the shapes), Uniform by its minimum and maximum with
  exact intervals; a Fixed confidence has nothing to fit;
- the user model's coherence (`user.coherence`) and the weights of its `choose` statements
  (`user.choose.N.K`): each logged dialogue is replayed on the robot's side (a live DialogueEnv fed
  the logged acts and recognitions, its states checked against the log's), the user model's hidden
  state is kept as a distribution, and for each turn every execution path of the user's notices and
  answer (over its `choose` branches and `draw` values, and the incoherent answer) whose said acts
  are the logged ones is enumerated. While the hidden state is known, a turn's likelihood is a
  polynomial in the coherence and the weights (a factor); where it is not, the turns until it is known
  again are a small hidden Markov model (a segment). EM finds the maximum, and the observed information
  gives the intervals (Wald on the logit scale; a profile likelihood for an estimate on the boundary).

Numbers the logs cannot inform are named with the reason. `-o` writes the game's text with the
fitted literals in place (rdsl.compiler.parameters.rewrite): every other character stays.
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import operator
import os
import sys
from collections import namedtuple
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rdsl.compiler.game import CompiledGame
from rdsl.compiler.parameters import Parameter, choose_statements, literal, parameters, rewrite
from rdsl.errors import RdslUserError
from rdsl.runtime import dialogue_log as L
from rdsl.runtime.env import DialogueEnv, parse_channels
from rdsl.runtime.evaluate import Compiler, Context, GameRuntimeError
from rdsl.runtime.train import streams
from rdsl.semantics import ir as I

EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2
FORMAT, VERSION = "rdsl-fit", 1
Z95 = 1.959963984540054
LR95 = 3.841458820694124 / 2  # half the chi-square(1) 95% point: a profile likelihood's drop

# Bounds on the user model's enumeration: beyond them its numbers are named as not fitted, and why.
MAX_PATHS = 20_000  # execution paths (runs of a statement) of one turn from one hidden state
MAX_HIDDEN = 4_096  # hidden states of the user model at once, in one dialogue
MAX_TRANSITIONS = 50_000  # transitions between the user model's hidden states in one dialogue
MAX_FREE = 512  # paths of a turn listed whatever they say, for reuse by every logged turn that starts alike
MAX_MEMO = 200_000  # turns remembered for reuse (cleared when full)
BITS = 32  # an exponent vector is one integer: BITS bits per atom

PARALLEL_FROM = 2_000  # logs from which the reading and replay are shared among processes


class FitError(RdslUserError):
    """A fit that cannot start or go on: the message is printed after `rdsl: `."""


# ====================================================================== logs
@dataclass
class _Log:
    path: Path
    header: dict
    turns: list[dict]
    lines: list[int]  # the line of each turn record


def log_paths(specs: Iterable[str]) -> list[Path]:
    """The log files that the command line names: files, and the *.jsonl files of folders."""
    out: list[Path] = []
    for spec in specs:
        p = Path(spec)
        if p.is_dir():
            found = list(L.iter_logs(p))
            if not found:
                raise FitError(f"{spec}: no logs in this folder (rdsl-log files end in .jsonl)")
            out.extend(found)
        elif p.is_file():
            out.append(p)
        elif p.exists():
            raise FitError(f"{spec}: not a log file or a folder of them")
        else:
            raise FitError(f"{spec}: no such file or folder")
    seen: set[Path] = set()
    unique = []
    for p in out:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(p)
    return unique


def read(path: Path, game: CompiledGame) -> _Log:
    """One log, refused (LogError naming the file) unless it is of this game: the same text, or the same
    structure with other simulator numbers. A damaged log is read by dialogue_log.read_log, whose
    error names the line."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise L.LogError(f"{path}: cannot read ({e.strerror})") from None
    raw = data.split(b"\n")
    if not data.endswith(b"\n"):
        raw.pop()  # cut short: as read_log, the turn was never answered
    kept = [(n, line) for n, line in enumerate(raw, 1) if line.strip()]
    records = None
    with contextlib.suppress(ValueError):
        records = json.loads(b"[" + b",".join(line for _, line in kept) + b"]")
    if (records is None or len(records) != len(kept) or not records or not isinstance(records[0], dict)
            or records[0].get("format") != L.FORMAT or records[0].get("version") != L.VERSION):
        L.read_log(path)  # raises with the line at fault
        raise L.LogError(f"{path}: not an rdsl log")
    head = records[0]
    turns: list[dict] = []
    lines: list[int] = []
    for (n, _), r in zip(kept[1:], records[1:]):
        if isinstance(r, dict) and r.get("record") == "turn":
            if r.get("turn") != len(turns) + 1:
                raise L.LogError(f"{path}:{n}: turn records out of order (record {len(turns) + 1} says turn "
                                 f"{r.get('turn')!r})")
            turns.append(r)
            lines.append(n)
    if head.get("source_hash") != game.source_hash and head.get("structure_hash") != game.structure_hash:
        other = head.get("game")
        if other != game.name:
            raise L.LogError(f"{path}:1: a log of the game {other!r}, not of {game.name!r}")
        raise L.LogError(f"{path}:1: a log of {other!r} with another structure: its rules, acts, forms or "
                         "constants differ from this game's (only the simulator's numbers may differ)")
    return _Log(path, head, turns, lines)


# ====================================================================== the user model's paths
class _TooLarge(Exception):
    """The enumeration went over a bound; the message says which."""


class _Oracle:
    """Draws that follow a script and record the choices made, so every sequence of draws of a
    statement can be tried in turn (a depth-first walk over its choice points)."""

    __slots__ = ("prob", "script", "trace")

    def __init__(self, script: list[int]):
        self.script, self.prob = script, 1.0
        self.trace: list[tuple[int, int]] = []  # (the choice made, how many there were) at each choice point

    def integers(self, n: int) -> int:
        i = len(self.trace)
        k = self.script[i] if i < len(self.script) else 0
        self.trace.append((k, n))
        self.prob /= n
        return k

    def random(self) -> float:  # only `choose` asks for one, and it is walked as a statement
        raise _TooLarge("a random number drawn where the enumeration cannot follow it")

    def following(self) -> list[int] | None:
        trace = self.trace
        while trace and trace[-1][0] + 1 >= trace[-1][1]:
            trace.pop()
        if not trace:
            return None
        return [k for k, _ in trace[:-1]] + [trace[-1][0] + 1]


class _Path(Context):
    """One execution path of the user model: the state it reads and writes, the exponents of its
    probability's atoms (one integer), its constant factor, how much of the logged turn it has said,
    and the fitted chooses it ran (a bit mask)."""

    __slots__ = ("coef", "exps", "pos", "touched")
    exps: int
    coef: float
    pos: int
    touched: int

    def fork(self) -> _Path:
        p = _Path.__new__(_Path)
        p.fields, p.vars, p.locals = self.fields[:], dict(self.vars), dict(self.locals)
        p.beliefs, p.rng, p.conf = self.beliefs, None, self.conf
        p.said = self.said[:] if self.said is not None else None
        p.exps, p.coef, p.pos, p.touched = self.exps, self.coef, self.pos, self.touched
        return p


_NO_LOCALS: dict = {}
_MISSING = object()
_SIMPLE, _DRAWS, _WALK = 0, 1, 2


class UserPaths:
    """The user model of a game, ready to enumerate: what it hides from the robot, which of its numbers
    can be fitted, and, per turn, the paths that say what a log says."""

    def __init__(self, game: CompiledGame, params: tuple[Parameter, ...], chooses: tuple):
        p = game.program
        self.program = p
        self.c = Compiler(p)
        self.n_user = len(p.user_acts)
        self.problems: list[str] = []  # why the user model's numbers cannot be fitted at all
        user_blocks = [p.user.on_start, p.user.otherwise] + [h.body for h in p.user.notices + p.user.responses]
        user_guards = [h.when for h in p.user.notices + p.user.responses if h.when is not None]
        user_nodes = [n for root in user_blocks + user_guards for n in I.walk(root)]
        robot = p.rules.on_system + p.rules.on_user + p.rules.on_turn + p.rules.on_start
        robot_roots = [h.body for h in robot] + [h.when for h in robot if h.when is not None]
        robot_roots += [b.start for b in p.beliefs if b.start is not None]
        robot_nodes = [n for root in robot_roots for n in I.walk(root)]
        variables = {v.name: v for v in p.variables}
        self.hidden_vars = tuple(dict.fromkeys(n.name for n in user_nodes if isinstance(n, I.AssignVar)))
        self.hidden_fields = tuple(dict.fromkeys(f for n in user_nodes if isinstance(n, I.AssignFields)
                                                 for f in n.fields))
        hv, hf = set(self.hidden_vars), set(self.hidden_fields)
        where: dict[str, Any] = {}  # a variable -> the first robot rule that reads or changes it
        for h in robot:
            for root in (h.body, h.when):
                for n in I.walk(root) if root is not None else ():
                    if isinstance(n, (I.Var, I.AssignVar)):
                        where.setdefault(n.name, h.span)
        robot_vars = {n.name for n in robot_nodes if isinstance(n, (I.Var, I.AssignVar))}
        robot_fields = {n.field for n in robot_nodes if isinstance(n, I.FieldValue)}
        robot_fields |= {f for n in robot_nodes if isinstance(n, I.AssignFields) for f in n.fields}
        robot_fields |= set(p.forms.constrained) | {f for w in p.forms.weights for f, _ in w}
        labels = [f.label for f in p.fields]
        for name in sorted(hv & robot_vars):
            at = where.get(name)
            self.problems.append(f"the user model changes '{name}', which the robot's side also reads or changes"
                                 + (f" (at {at.file}:{at.line})" if at is not None else "")
                                 + ": a replayed log cannot know its value")
        for f in sorted(hf & robot_fields):
            self.problems.append(f"the user model changes the field {labels[f]}, which the robot's forms or rules "
                                 "read: a replayed log cannot know its value")
        for n in user_nodes:
            if isinstance(n, I.Reset):
                self.problems.append(f"the user model resets the belief '{n.belief}' (at {n.span.file}:{n.span.line}), "
                                     "which a replayed log cannot follow")
                break
        # what the user model reads of the robot's side: the key under which a turn's paths are reused
        self.read_vars = tuple(dict.fromkeys(n.name for n in user_nodes if isinstance(n, I.Var) and n.name not in hv))
        self.read_fields = tuple(dict.fromkeys(n.field for n in user_nodes
                                               if isinstance(n, I.FieldValue) and n.field not in hf))
        self.read_beliefs = tuple(dict.fromkeys(n.belief for n in user_nodes if isinstance(n, I.BeliefEstimate)))
        self.read_scores = tuple(dict.fromkeys(n.belief for n in user_nodes if isinstance(n, I.BeliefScore)))
        # the robot's own draws after the start: a simulated log's replay cannot draw what it drew
        self.robot_draws = next((n.span for h in p.rules.on_system + p.rules.on_user + p.rules.on_turn
                                 for root in (h.body, h.when) if root is not None
                                 for n in I.walk(root) if isinstance(n, (I.Draw, I.Choose))), None)
        self.robot_random = any(isinstance(n, (I.Draw, I.Choose)) for n in robot_nodes)
        self.initial = tuple(variables[n].init for n in self.hidden_vars) + tuple(0 for _ in self.hidden_fields)

        # the atoms of a path's probability: coherence, its complement, then each fitted choose's branches
        self.atoms: list[str] = ["c", "1-c"]
        self.fitted: list[dict] = []  # per fitted choose: number, branch parameters, first atom, span
        self.choose_of: dict[tuple, int] = {}  # a choose's place -> its index in `fitted`
        self.unfitted_chooses: dict[int, str] = {}  # choose number -> why its weights are not fitted
        by_name = {q.name: q for q in params}
        for number, st in enumerate(chooses, 1):
            found = [by_name.get(f"user.choose.{number}.{k}") for k in range(1, len(st.choices) + 1)]
            branch = [q for q in found if q is not None and q.literal]
            if len(branch) < len(found):  # a weight that is no parameter, or not a literal one
                bad = next((q for q in found if q is not None and not q.literal), None)
                self.unfitted_chooses[number] = (f"its choose has a weight written as an expression ({bad.text})"
                                                 if bad is not None else "its choose is not a literal one")
                continue
            if len(branch) < 2:
                self.unfitted_chooses[number] = "a choose of one branch: its weight is 1"
                continue
            self.choose_of[(st.span.file, st.span.line, st.span.column)] = len(self.fitted)
            self.fitted.append({"number": number, "params": branch, "atom": len(self.atoms), "span": st.span})
            self.atoms.extend(q.name for q in branch)
        self.unit = [1 << (BITS * a) for a in range(len(self.atoms))]

        self.notices = self._table(p.user.notices, len(p.system_acts))
        self.responses = self._table(p.user.responses, len(p.system_acts))
        self.says: dict[int, Any] = {}
        self.kinds: dict[int, int] = {}
        self.procs: dict[int, Any] = {}
        self.fns: dict[int, tuple[Any, bool]] = {}
        for root in user_blocks:
            for st in root:
                self._classify(st)
        self.key = self._key()
        self.pure = [self._pure(a) for a in range(len(p.system_acts))]
        self.memo: dict = {}
        self.free: dict = {}
        self.runs, self.limit = 0, MAX_PATHS

    @staticmethod
    def _table(handlers, n_acts: int) -> list[list[tuple[dict, Any, tuple]]]:
        table: list[list] = [[] for _ in range(n_acts)]
        for h in handlers:
            for act, binds in zip(h.acts, h.binds):
                table[act].append((dict(binds), h.when, h.body))
        return table

    def _classify(self, st) -> int:
        """How a statement is run: as its closure (no choose, say or draw in it), as its closure once
        per sequence of draws (draws, but no choose or say), or walked here."""
        key = id(st)
        kind = self.kinds.get(key)
        if kind is not None:
            return kind
        nodes = list(I.walk(st))
        if isinstance(st, I.Say) and not any(isinstance(n, I.Draw) for n in nodes):
            self.says[key] = self._say(st)
        if any(isinstance(n, (I.Choose, I.Say)) for n in nodes):
            kind = _WALK
            if isinstance(st, I.Choose):
                for ch in st.choices:
                    for s in ch.body:
                        self._classify(s)
            elif isinstance(st, I.IfStmt):
                for s in st.then + st.orelse:
                    self._classify(s)
            elif isinstance(st, I.For):
                for s in st.body:
                    self._classify(s)
        else:
            kind = _DRAWS if any(isinstance(n, I.Draw) for n in nodes) else _SIMPLE
            self.procs[key] = self.c.stmt(st)
        self.kinds[key] = kind
        return kind

    def _pure(self, act: int):
        """For an act whose answer (notes, responses, `otherwise`) changes nothing the user hides, a closure
        of (context, hidden state) giving just what that answer reads: its turns are remembered under
        that alone, and leave the hidden state as it was. None for an act whose answer changes it."""
        roots = [n for rules in (self.notices[act], self.responses[act]) for _, when, body in rules
                 for n in (when, body) if n is not None] + [self.program.user.otherwise]
        nodes = [n for root in roots for n in I.walk(root)]
        hv, hf = set(self.hidden_vars), set(self.hidden_fields)
        if any(isinstance(n, I.AssignVar) and n.name in hv for n in nodes) or any(
                isinstance(n, I.AssignFields) and hf & set(n.fields) for n in nodes):
            return None
        names = tuple(dict.fromkeys(n.name for n in nodes if isinstance(n, I.Var) and n.name not in hv))
        fields = tuple(dict.fromkeys(n.field for n in nodes if isinstance(n, I.FieldValue) and n.field not in hf))
        beliefs = tuple(dict.fromkeys(n.belief for n in nodes if isinstance(n, I.BeliefEstimate)))
        scores = tuple(dict.fromkeys(n.belief for n in nodes if isinstance(n, I.BeliefScore)))
        read = {n.name for n in nodes if isinstance(n, I.Var)} | {n.field for n in nodes if isinstance(n, I.FieldValue)}
        positions = tuple(i for i, name in enumerate(self.hidden_vars) if name in read)
        nv = len(self.hidden_vars)
        positions += tuple(nv + j for j, f in enumerate(self.hidden_fields) if f in read)

        if not (fields or beliefs or scores):  # the usual cases, without a tuple built for nothing
            if not names and not positions:
                return lambda ctx, hidden: ()
            if not names:
                if len(positions) == 1:
                    (i,) = positions
                    return lambda ctx, hidden: hidden[i]
                return lambda ctx, hidden: tuple([hidden[i] for i in positions])
            if not positions and len(names) == 1:
                (name,) = names
                return lambda ctx, hidden: ctx.vars[name]

        def key(ctx: Context, hidden: tuple) -> tuple:
            return (tuple(ctx.vars[n] for n in names), tuple(ctx.fields[f] for f in fields),
                    tuple(ctx.beliefs[b].estimate() for b in beliefs), tuple(ctx.beliefs[b].score() for b in scores),
                    tuple(hidden[i] for i in positions))
        return key

    def _say(self, st: I.Say):
        """The act a `say` without draws says, as a closure (None when it names no user act)."""
        index, name = self.c.user_act_index, st.act
        if not st.args:
            act = index.get((name, ()))
            return lambda p: act
        fns = [self.c.expr(a) for a in st.args]
        if len(fns) == 1:
            (f,) = fns
            by_value = {k[1][0]: i for k, i in index.items() if k[0] == name and len(k[1]) == 1}

            def say_one(p):
                try:
                    return by_value.get(f(p))
                except TypeError:
                    return None
            return say_one
        return lambda p: index.get((name, tuple(f(p) for f in fns)))

    def _fn(self, node):
        hit = self.fns.get(id(node))
        if hit is None:
            hit = self.fns[id(node)] = (self.c.expr(node), any(isinstance(n, I.Draw) for n in I.walk(node)))
        return hit

    # ------------------------------------------------------------ running
    def _key(self):
        """What the user model reads of the robot's side, where a turn starts, as a closure of the context."""
        names, fields, estimates, scores = self.read_vars, self.read_fields, self.read_beliefs, self.read_scores
        if not (fields or estimates or scores):
            if not names:
                return lambda ctx: ()
            if len(names) == 1:
                (name,) = names
                return lambda ctx: (ctx.vars[name],)
            get = operator.itemgetter(*names)
            return lambda ctx: get(ctx.vars)

        def key(ctx: Context) -> tuple:
            out = [ctx.vars[n] for n in names]
            out += [ctx.fields[f] for f in fields]
            out += [ctx.beliefs[b].estimate() for b in estimates]
            out += [ctx.beliefs[b].score() for b in scores]
            return tuple(out)
        return key

    def _path(self, ctx: Context, hidden: tuple) -> _Path:
        p = _Path.__new__(_Path)
        p.fields, p.vars = ctx.fields[:], dict(ctx.vars)
        nv = len(self.hidden_vars)
        for name, v in zip(self.hidden_vars, hidden):
            p.vars[name] = v
        for f, v in zip(self.hidden_fields, hidden[nv:]):
            p.fields[f] = v
        p.locals, p.beliefs, p.rng, p.said, p.conf = _NO_LOCALS, ctx.beliefs, None, None, ctx.conf
        p.exps, p.coef, p.pos, p.touched = 0, 1.0, 0, 0
        return p

    def hidden_of(self, p: _Path) -> tuple:
        return tuple(p.vars[n] for n in self.hidden_vars) + tuple(p.fields[f] for f in self.hidden_fields)

    def _summaries(self, paths: list[_Path]) -> list[tuple]:
        return [(self.hidden_of(p), p.exps, p.coef, p.touched) for p in paths]

    def start(self, ctx: Context) -> tuple:
        """The user's `on start` from its initial hidden state, grouped as `turn` groups a turn's paths."""
        key = ("start", self.key(ctx))
        hit = self.memo.get(key)
        if hit is None:
            self.runs, self.limit = 0, MAX_PATHS
            paths = self._block(self.program.user.on_start, [self._path(ctx, self.initial)], None)
            hit = self.memo[key] = self._grouped(self._summaries(paths), None)
        return hit

    def turn(self, act: int, ctx: Context, hidden: tuple, target: tuple | None, key: tuple | None = None) -> tuple:
        """The paths of one turn from one hidden state that say `target` (any, when None), grouped by where
        they leave the hidden state (`_grouped`). Two memos: the grouped answer by the logged turn, and,
        below it, every path of the turn by what it says, which many logged turns share."""
        pure = self.pure[act]
        if pure is not None:  # the hidden state stays as it is: remembered by what the answer reads alone
            pure_key = ("pure", act, pure(ctx, hidden), target)
            hit = self.memo.get(pure_key)
            if hit is not None:
                trans, dest, fkey, touched = hit
                if dest is None:
                    return hit
                return [(hidden, e, c, t) for _, e, c, t in trans], hidden, fkey, touched
            hit = self.memo[pure_key] = self._turn(act, ctx, hidden, target, key or self.key(ctx), remember=False)
            return hit
        if key is None:
            key = self.key(ctx)
        memo_key = (act, key, hidden, target)
        hit = self.memo.get(memo_key)
        if hit is None:
            hit = self.memo[memo_key] = self._turn(act, ctx, hidden, target, key)
        return hit

    def _turn(self, act: int, ctx: Context, hidden: tuple, target, key: tuple, remember: bool = True) -> tuple:
        if len(self.memo) >= MAX_MEMO:
            self.memo.clear()
            self.free.clear()
        free_key = (act, key, hidden)
        free = self.free.get(free_key, _MISSING)
        if free is _MISSING:
            free = self._free(act, ctx, hidden)
            if remember:
                self.free[free_key] = free
        nc = self.unit[1]
        if free is None:  # too many paths to list them all: only those that say the logged acts
            summaries = self._summaries(self._constrained(act, ctx, hidden, target))
        else:
            by_said, noticed = free
            if target is None:
                summaries = [x for group in by_said.values() for x in group]
                summaries += [(h, e + nc, c, t) for h, e, c, t in noticed]
            else:
                summaries = list(by_said.get(target, ()))
                if len(target) == 1:  # the incoherent user says one act, any of them alike
                    summaries += [(h, e + nc, c / self.n_user, t) for h, e, c, t in noticed]
        return self._grouped(summaries, target)

    def _noticed(self, act: int, ctx: Context, hidden: tuple) -> list[_Path]:
        """The paths after the user's notes of the act (its `on system` rules), which run whatever it answers."""
        paths = [self._path(ctx, hidden)]
        for binds, when, body in self.notices[act]:
            nxt: list[_Path] = []
            for p in paths:
                p.locals = binds
                for holds, q in self._split(when, p):
                    nxt.extend(self._block(body, [q], None) if holds else [q])
            paths = nxt
            for p in paths:
                p.locals = _NO_LOCALS
        return paths

    def _free(self, act: int, ctx: Context, hidden: tuple):
        """Every path of a turn, by the acts it says: ({said: summaries of the coherent paths}, summaries of
        the paths after the notes, for the incoherent answer); None beyond MAX_FREE paths."""
        self.runs, self.limit = 0, MAX_FREE
        try:
            noticed = self._noticed(act, ctx, hidden)
            by_said: dict[tuple, list] = {}
            c_unit = self.unit[0]
            for p in noticed:
                q = p.fork()
                q.exps += c_unit
                q.said = []
                for r in self._answer(act, [q], 0, None):
                    assert r.said is not None  # q's, set above (its forks copy it)
                    by_said.setdefault(tuple(r.said), []).append((self.hidden_of(r), r.exps, r.coef, r.touched))
        except _TooLarge:
            return None
        finally:
            self.limit = MAX_PATHS
        return by_said, self._summaries(noticed)

    def _constrained(self, act: int, ctx: Context, hidden: tuple, target) -> list[_Path]:
        self.runs, self.limit = 0, MAX_PATHS
        paths = self._noticed(act, ctx, hidden)
        out = []
        c_unit, nc_unit = self.unit[0], self.unit[1]
        for p in paths:
            q = p.fork()
            q.exps += c_unit
            out.extend(self._answer(act, [q], 0, target))
            if target is None:
                p.exps += nc_unit
                out.append(p)
            elif len(target) == 1:
                p.exps += nc_unit
                p.coef /= self.n_user
                p.pos = 1
                out.append(p)
        if target is not None:
            out = [p for p in out if p.pos == len(target)]
        return out

    def _grouped(self, summaries: list[tuple], target) -> tuple:
        """(transitions, the one hidden state they all lead to or None, the key of their summed polynomial
        when they do (None when it says nothing), the fitted chooses they ran). A transition, as a path's
        summary, is (hidden state, exponents, factor, chooses run)."""
        groups: dict[tuple, list] = {}
        for h, e, c, t in summaries:
            if c <= 0.0:
                continue
            k = (h, e)
            g = groups.get(k)
            if g is None:
                groups[k] = [c, t]
            else:
                g[0] += c
                g[1] |= t
        trans = [(h, e, c, t) for (h, e), (c, t) in groups.items()]
        dests = {h for h, _, _, _ in trans}
        touched = 0
        for _, _, _, t in trans:
            touched |= t
        if len(dests) != 1:
            return trans, None, None, touched
        dest = trans[0][0]
        if target is None:  # nothing observed and one place to go: the paths' probabilities sum to 1
            return [(dest, 0, 1.0, 0)], dest, None, 0
        return trans, dest, poly_key({e: c for _, e, c, _ in trans}), touched

    def _count(self, n: int = 1) -> None:
        self.runs += n
        if self.runs > self.limit:
            raise _TooLarge(f"a turn has more than {self.limit:,} execution paths of the user model")

    def _split(self, node, p: _Path):
        """(value, path) for each value an expression may take on path p (a fork per value, its probability
        folded in); a guard of None holds."""
        if node is None:
            return [(True, p)]
        fn, draws = self._fn(node)
        if not draws:
            try:
                return [(fn(p), p)]
            except GameRuntimeError:
                return []
        values = self._values(node, p)
        if len(values) == 1:
            v, prob = values[0]
            p.coef *= prob
            return [(v, p)]
        out = []
        for v, prob in values:
            q = p.fork()
            q.coef *= prob
            out.append((v, q))
        return out

    def _values(self, node, p: _Path) -> list[tuple[Any, float]]:
        fn, draws = self._fn(node)
        if not draws:
            try:
                return [(fn(p), 1.0)]
            except GameRuntimeError:
                return []
        found: dict = {}
        unhashable = []
        script: list[int] | None = []
        while script is not None:
            self._count()
            oracle = _Oracle(script)
            p.rng = oracle
            try:
                v = fn(p)
            except GameRuntimeError:
                pass
            else:
                try:
                    found[v] = found.get(v, 0.0) + oracle.prob
                except TypeError:
                    unhashable.append((v, oracle.prob))
            script = oracle.following()
        p.rng = None
        return list(found.items()) + unhashable

    def _answer(self, act: int, paths: list[_Path], i: int, target) -> list[_Path]:
        """The first response to `act` whose guard holds, from the i-th on; else `otherwise`."""
        rules = self.responses[act]
        if i == len(rules):
            for p in paths:
                p.locals = _NO_LOCALS
            return self._block(self.program.user.otherwise, paths, target)
        binds, when, body = rules[i]
        yes: list[_Path] = []
        no: list[_Path] = []
        for p in paths:
            p.locals = binds
            for holds, q in self._split(when, p):
                (yes if holds else no).append(q)
        out = self._block(body, yes, target) if yes else []
        if no:
            out.extend(self._answer(act, no, i + 1, target))
        return out

    def _block(self, stmts: tuple, paths: list[_Path], target) -> list[_Path]:
        for st in stmts:
            if not paths:
                return paths
            kind = self.kinds[id(st)]
            if kind == _SIMPLE:
                proc, kept = self.procs[id(st)], []
                for p in paths:
                    try:
                        proc(p)
                    except GameRuntimeError:  # a path the simulator could not have taken
                        continue
                    kept.append(p)
                paths = kept
            elif kind == _DRAWS:
                proc, kept = self.procs[id(st)], []
                for p in paths:
                    script: list[int] | None = []
                    while script is not None:
                        self._count()
                        q = p.fork()
                        oracle = _Oracle(script)
                        q.rng = oracle
                        try:
                            proc(q)
                        except GameRuntimeError:
                            pass
                        else:
                            q.rng = None
                            q.coef *= oracle.prob
                            kept.append(q)
                        script = oracle.following()
                paths = kept
            else:
                paths = self._walk(st, paths, target)
            if len(paths) > self.limit:
                raise _TooLarge(f"a turn has more than {self.limit:,} execution paths of the user model")
        return paths

    def _walk(self, st, paths: list[_Path], target) -> list[_Path]:
        out: list[_Path] = []
        if isinstance(st, I.Say):
            fast = self.says.get(id(st))
            if fast is not None:
                pairs = []
                for p in paths:
                    try:
                        pairs.append((fast(p), p))
                    except GameRuntimeError:
                        continue
            else:
                index = self.c.user_act_index
                pairs = [(index.get((st.act, args)), q) for p in paths for args, q in self._args(st.args, p)]
            for act, q in pairs:
                if act is None:  # not a user act: the simulator would have stopped
                    continue
                if target is not None:
                    if q.pos >= len(target) or target[q.pos] != act:
                        continue
                    q.pos += 1
                elif q.said is not None:
                    q.said.append(act)
                out.append(q)
            return out
        if isinstance(st, I.IfStmt):
            for p in paths:
                for holds, q in self._split(st.cond, p):
                    out.extend(self._block(st.then if holds else st.orelse, [q], target))
            return out
        if isinstance(st, I.Choose):
            at = self.choose_of.get((st.span.file, st.span.line, st.span.column))
            for p in paths:
                if at is not None:
                    spec = self.fitted[at]
                    for k, choice in enumerate(st.choices):
                        q = p.fork() if k < len(st.choices) - 1 else p
                        q.exps += self.unit[spec["atom"] + k]
                        q.touched |= 1 << at
                        out.extend(self._block(choice.body, [q], target))
                    continue
                weights = []
                for choice in st.choices:
                    vals = self._values(choice.probability, p)
                    if len(vals) != 1:
                        raise _TooLarge("a choose weight that draws a random number")
                    weights.append(float(vals[0][0]))
                lo, acc, probs = 0.0, 0.0, []
                for w in weights:  # as the simulator: the first branch whose running sum passes u ~ U[0, 1)
                    acc += w
                    hi = min(max(acc, lo), 1.0)
                    probs.append(hi - lo)
                    lo = hi
                probs[-1] += 1.0 - lo  # and the last branch when none does
                live = [(k, pr) for k, pr in enumerate(probs) if pr > 0]
                for j, (k, pr) in enumerate(live):
                    q = p.fork() if j < len(live) - 1 else p
                    q.coef *= pr
                    out.extend(self._block(st.choices[k].body, [q], target))
            return out
        if isinstance(st, I.For):
            for p in paths:
                for seq, q in self._split(st.iterable, p):
                    outer = q.locals
                    q.locals = dict(outer)
                    current = [q]
                    try:
                        items = list(seq)
                    except TypeError:
                        continue
                    for v in items:
                        for c in current:
                            c.locals[st.var] = v
                        current = self._block(st.body, current, target)
                        if not current:
                            break
                    for c in current:
                        c.locals = outer if c is q else dict(outer)
                    out.extend(current)
            return out
        raise _TooLarge(f"a statement the enumeration cannot follow ({st.op})")

    def _args(self, args: tuple, p: _Path) -> list[tuple[tuple, _Path]]:
        if not args:
            return [((), p)]
        if len(args) == 1:
            return [((v,), q) for v, q in self._split(args[0], p)]
        combos: list[tuple[tuple, _Path]] = [((), p)]
        for a in args:
            nxt = []
            for done, q in combos:
                for v, r in self._split(a, q):
                    nxt.append(((*done, v), r))
            combos = nxt
        return combos


# ====================================================================== replay
class _Replay(DialogueEnv):
    """A live environment that replays a log: the robot's side only, the logged recognitions entered as
    live ones. Before each user turn is perceived it hands the robot's state to `hook`. An act that no
    channel carries is perceived exactly in simulation (it has no recognitions): with `said` known,
    such acts are perceived at their positions as the simulator perceived them."""

    hook: Callable[[Context], None] | None = None
    said: tuple | None = None

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.uncarried = frozenset(u for u, c in enumerate(self.run.carriers) if not c)  # perceived exactly

    def _reset(self, seed) -> int:
        state = super()._reset(seed)
        self.scored = False  # rewards play no part in a replay
        self._held = []
        return state

    def _perceive_heard(self, heard, rec):
        if self.hook is not None:
            assert self.ctx is not None  # made by reset()
            self.hook(self.ctx)
        said = self.said
        if not said or self.uncarried.isdisjoint(said):
            return super()._perceive_heard(heard, rec)
        if heard:
            super()._perceive_heard(heard, rec)  # the beliefs take the recognitions
        best: dict[int, tuple[int, float]] = {}
        for h in heard:
            if h.position not in best or h.confidence > best[h.position][1]:
                best[h.position] = (h.heard, h.confidence)
        perceived, confidences = [], []
        for pos, u in enumerate(said):
            act, conf = best.get(pos, (u, 1.0))
            perceived.append(act)
            confidences.append(conf)
        self._confidences = confidences
        if rec is not None:
            rec.perceived = perceived
        return perceived


# ====================================================================== one pass over the logs
@dataclass
class Tally:
    """What one pass over some logs found, merged across processes."""

    logs: int = 0
    turns: int = 0
    annotated: int = 0  # turns whose `said` is known
    errors: list = field(default_factory=list)  # per channel: [trials, wrong]
    misses: list = field(default_factory=list)  # per channel: [said acts it carries, not heard at all]
    alarms: list = field(default_factory=list)  # per channel: [annotated turns, turns it heard an act nobody said]
    right: list = field(default_factory=list)  # per channel: the confidences of its right recognitions
    wrong: list = field(default_factory=list)  # ... and of its wrong ones
    unaligned: int = 0  # recognitions at a position the annotation has no act for, or of an act not carried
    polys: dict = field(default_factory=dict)  # a factor of a likelihood (a polynomial) -> how many times
    segments: list = field(default_factory=list)  # stretches with the user's hidden state unknown: layers
    user_turns: int = 0  # annotated turns that informed the user model
    choose_turns: dict = field(default_factory=dict)  # fitted choose index -> turns it ran in
    unreplayed: list = field(default_factory=list)  # (path, why) of logs that do not replay
    impossible: list = field(default_factory=list)  # (path, turn) of logs the user model cannot produce
    user_dialogues: int = 0
    too_large: str | None = None  # why the user model could not be enumerated
    simulated: int = 0  # logs with "live": false
    drawn: int = 0  # simulated logs of a game whose robot draws during a dialogue: not replayed
    echoed: int = 0  # live turns the game's own channels heard ("simulated": true): not the channels' evidence

    @classmethod
    def of(cls, n_channels: int) -> Tally:
        return cls(errors=[[0, 0] for _ in range(n_channels)], misses=[[0, 0] for _ in range(n_channels)],
                   alarms=[[0, 0] for _ in range(n_channels)], right=[[] for _ in range(n_channels)],
                   wrong=[[] for _ in range(n_channels)])

    def merge(self, other: Tally) -> None:
        for name in ("logs", "turns", "annotated", "unaligned", "user_turns", "user_dialogues", "simulated", "drawn",
                     "echoed"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        for mine, theirs in zip(self.errors + self.misses + self.alarms, other.errors + other.misses + other.alarms):
            mine[0] += theirs[0]
            mine[1] += theirs[1]
        for mine, theirs in zip(self.right + self.wrong, other.right + other.wrong):
            mine.extend(theirs)
        for key, n in other.polys.items():
            self.polys[key] = self.polys.get(key, 0) + n
        self.segments += other.segments
        for k, n in other.choose_turns.items():
            self.choose_turns[k] = self.choose_turns.get(k, 0) + n
        self.unreplayed += other.unreplayed
        self.impossible += other.impossible
        self.too_large = self.too_large or other.too_large


class _Scanner:
    """Reads logs, checks them, counts the channels' recognitions and builds each dialogue's likelihood."""

    def __init__(self, game: CompiledGame, user: UserPaths | None):
        self.game = game
        m = game.model
        self.user = user
        self.channel_index = {c.name: i for i, c in enumerate(m.channels)}
        self.user_index = {a.label: i for i, a in enumerate(m.user_acts)}
        self.system_index = {a.label: i for i, a in enumerate(m.system_acts)}
        chans = game.program.channels
        # `error` is what an act without a confusion row may be misheard by
        self.may_err = [[bool(ch.confusions[u]) and not (ch.rows and ch.rows[u]) for u in range(len(m.user_acts))]
                        for ch in chans]
        self.carries = [set(ch.carries) for ch in chans]
        # what a recognition after the said acts may be: a false alarm of a channel that declares one
        self.alarm_acts = [set(ch.false_alarms) if ch.alarms else set() for ch in chans]
        self.names = [ch.name for ch in chans]
        self.envs: dict = {}

    def scan(self, paths: list[Path]) -> Tally:
        """The pass over `paths`. The cyclic garbage collector is paused meanwhile: the pass makes millions
        of short-lived objects (every record of every log) and no cycles, so reference counting frees them,
        and the collector's sweeps over a growing heap would cost more than half the pass."""
        t = Tally.of(len(self.names))
        paused = gc.isenabled()
        gc.disable()
        try:
            for path in paths:
                self.one(read(path, self.game), t)
        finally:
            if paused:
                gc.enable()
        return t

    def one(self, log: _Log, t: Tally) -> None:
        t.logs += 1
        if not log.header.get("live", False):
            t.simulated += 1
        turns = [self._turn(log.path, n, r, t) for r, n in zip(log.turns, log.lines)]
        t.turns += len(turns)
        user = self.user
        if user is None or t.too_large is not None or all(tr[1] is None for tr in turns):
            return
        if user.robot_draws is not None and not log.header.get("live", False):
            t.drawn += 1  # what the robot's rules drew in simulation, a replay cannot know
            return
        self._user(user, log, turns, t)

    def _turn(self, path, n, r, t: Tally):
        """One turn record, checked: (act, said, recognitions, state, next state); the channels' counts."""
        act = self.system_index.get(r.get("act"))
        if act is None:
            raise L.LogError(f"{path}:{n}: {r.get('act')!r:.60} is not a system act of {self.game.name!r}")
        said = r.get("said")
        users = self.user_index
        if said is not None:
            try:
                said = tuple([users[label] for label in said])
            except (KeyError, TypeError):
                if not isinstance(said, list):
                    raise L.LogError(f"{path}:{n}: 'said' is a list of user acts or null, not {said!r:.60}") from None
                bad = next(x for x in said if not isinstance(x, str) or x not in users)
                raise L.LogError(f"{path}:{n}: said {bad!r:.60} is not a user act of {self.game.name!r}") from None
            t.annotated += 1
        heard = r.get("heard", [])
        if not isinstance(heard, list):
            raise L.LogError(f"{path}:{n}: 'heard' is a list of recognitions, not {heard!r:.60}")
        recs = []
        channels, carries, may_err, right, wrong, errors = (self.channel_index, self.carries, self.may_err,
                                                            t.right, t.wrong, t.errors)
        n_said = len(said) if said is not None else 0
        heard_at: set[tuple[int, int]] = set()  # (channel, position) of every recognition
        if said is not None and r.get("simulated"):  # the game's own channels heard it: nothing to learn of them
            t.echoed += 1
            n_said = 0
            said_for_channels = None
        else:
            said_for_channels = said
        for h in heard:
            try:
                ci, u, conf, pos = channels[h["channel"]], users[h["act"]], h["confidence"], h.get("position", 0)
            except (KeyError, TypeError, AttributeError):
                raise L.LogError(f"{path}:{n}: {self._bad(h)}") from None
            if not ((conf.__class__ is float or conf.__class__ is int) and 0.0 <= conf <= 1.0
                    and pos.__class__ is int and pos >= 0):
                raise L.LogError(f"{path}:{n}: {self._bad(h)}")
            recs.append(_Heard(ci, -1, u, conf, pos))
            heard_at.add((ci, pos))
            if pos >= n_said:
                if said_for_channels is not None and u not in self.alarm_acts[ci]:
                    t.unaligned += 1  # heard after the said acts, and no false alarm of this channel
                continue
            truth = said[pos]
            carried = carries[ci]
            if truth not in carried or u not in carried:
                t.unaligned += 1
                continue
            if truth == u:
                right[ci].append(conf)
            else:
                wrong[ci].append(conf)
            if may_err[ci][truth]:
                e = errors[ci]
                e[0] += 1
                e[1] += truth != u
        if said_for_channels is not None:
            self._misses_and_alarms(said_for_channels, heard_at, t)
        return act, said, recs, r.get("state"), r.get("next_state"), bool(r.get("simulated"))

    def _misses_and_alarms(self, said: tuple[int, ...], heard_at: set[tuple[int, int]], t: Tally) -> None:
        """An annotated turn: each said act a channel carries is heard by it at its position or missed; a
        recognition at a position after the said acts is a false alarm (at most one per channel and turn)."""
        for ci, carried in enumerate(self.carries):
            miss = t.misses[ci]
            for pos, truth in enumerate(said):
                if truth in carried:
                    miss[0] += 1
                    miss[1] += (ci, pos) not in heard_at
            alarm = t.alarms[ci]
            alarm[0] += 1
            alarm[1] += any(c == ci and pos >= len(said) for c, pos in heard_at)

    def _bad(self, h) -> str:
        """What is wrong with a recognition that did not pass."""
        if not isinstance(h, dict):
            return f"a recognition is an object, not {h!r:.60}"
        if h.get("channel") not in self.channel_index:
            return f"{h.get('channel')!r:.60} is not a channel of {self.game.name!r}"
        if not isinstance(h.get("act"), str) or h.get("act") not in self.user_index:
            return f"heard {h.get('act')!r:.60} is not a user act of {self.game.name!r}"
        conf, pos = h.get("confidence"), h.get("position", 0)
        if isinstance(conf, bool) or not isinstance(conf, (int, float)) or not 0.0 <= conf <= 1.0:
            return f"the confidence {conf!r:.60} is not a number in [0, 1]"
        return f"the position {pos!r:.60} is not a whole number from 0"

    def _env(self, head: dict, path: Path) -> _Replay:
        try:
            chans = parse_channels(self.game, head.get("channels"))
        except (ValueError, AttributeError) as e:
            raise L.LogError(f"{path}:1: channels: {e}") from None
        mt = head.get("max_turns")
        if mt is not None and (isinstance(mt, bool) or not isinstance(mt, int) or mt < 1):
            raise L.LogError(f"{path}:1: max_turns {mt!r} is not a whole number from 1")
        key = (chans, mt)
        env = self.envs.get(key)
        if env is None:
            env = self.envs[key] = _Replay(self.game, chans, max_turns=mt, trace=False, live=True)
        return env

    def _user(self, user: UserPaths, log: _Log, turns: list, t: Tally) -> None:
        """The dialogue's likelihood, by a forward pass over the user model's hidden states along the replayed
        robot's side. While the hidden state is known, each turn is one factor of the likelihood, kept as a
        polynomial in the atoms (most turns of most games). Where it is not, the turns until it is known again
        form a segment, kept as layers of transitions between hidden states (a small hidden Markov model)."""
        path, head = log.path, log.header
        seed = head.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise L.LogError(f"{path}:1: the seed {seed!r} is not a whole number from 0")
        env = self._env(head, path)
        factors: dict = {}
        segments: list = []
        counts: dict[int, int] = {}  # fitted choose -> annotated turns in which it ran on a path that fits
        state: dict = {"impossible": None, "annotated": 0, "seg": None, "entries": 0}
        turn = user.turn

        def layer(per: list) -> list:
            """A segment's next layer from each of its states' transitions; its states after."""
            index: dict = {}
            src, dst, exps, coefs = [], [], [], []
            for i, trans in per:
                for h2, e, c, _ in trans:
                    j = index.get(h2)
                    if j is None:
                        j = index[h2] = len(index)
                    src.append(i)
                    dst.append(j)
                    exps.append(e)
                    coefs.append(c)
            if len(index) > MAX_HIDDEN:
                raise _TooLarge(f"more than {MAX_HIDDEN:,} hidden states of the user model at once")
            state["entries"] += len(src)
            if state["entries"] > MAX_TRANSITIONS:
                raise _TooLarge(f"more than {MAX_TRANSITIONS:,} transitions between the user model's hidden "
                                "states in one dialogue")
            if src:
                state["seg"].append((src, dst, exps, coefs))
            return list(index)

        def step(per: list) -> None:
            states = layer(per)
            if not states:
                state["impossible"] = state.get("turn", 0)
            elif len(states) == 1:  # known again: the segment is closed
                segments.append(state["seg"])
                state["seg"], state["h"] = None, states[0]
            else:
                state["states"] = states

        def hook(ctx):
            act, target = state["act"], state["said"]
            if target is not None:
                state["annotated"] += 1
            if state["seg"] is None:
                trans, dest, fkey, touched = turn(act, ctx, state["h"], target)
                if touched and target is not None:
                    _count_bits(touched, counts)
                if dest is not None:
                    if fkey is not None:
                        factors[fkey] = factors.get(fkey, 0) + 1
                    state["h"] = dest
                    return
                state["seg"] = []
                step([(0, trans)])
                return
            per, seen = [], 0
            key = user.key(ctx)
            for i, h in enumerate(state["states"]):
                trans, _, _, touched = turn(act, ctx, h, target, key)
                seen |= touched
                per.append((i, trans))
            if seen and target is not None:
                _count_bits(seen, counts)
            step(per)

        try:
            env.hook = None
            env.said = None
            env.reset(streams(seed)[0] if user.robot_random else None)
            assert env.ctx is not None  # made by reset()
            trans, dest, fkey, touched = user.start(env.ctx)
            if touched:
                _count_bits(touched, counts)
            if dest is not None:
                state["h"] = dest
                if fkey is not None:
                    factors[fkey] = 1
            else:
                state["seg"] = []
                step([(0, trans)])
            env.hook = hook
            live = bool(head.get("live", False))
            for k, (act, said, recs, s, nxt, simulated) in enumerate(turns, 1):
                if env.state != s:
                    t.unreplayed.append((str(path), f"turn {k} starts in state {env.state}, the log says {s!r}"))
                    return
                state["act"], state["said"], state["turn"] = act, said, k
                # what the simulator perceived of an act no channel carries (a live recogniser cannot)
                env.said = said if (simulated or not live) else None
                env.step(act, heard=recs)
                if state["impossible"] is not None:
                    t.impossible.append((str(path), state["impossible"]))
                    return
                if env.state != nxt:
                    t.unreplayed.append((str(path), f"turn {k} replays to state {env.state}, the log says {nxt!r}"))
                    return
        except _TooLarge as e:
            t.too_large = f"{e} ({path}, turn {state.get('turn', 0)})"
            return
        except (GameRuntimeError, ValueError, RuntimeError) as e:
            t.unreplayed.append((str(path), f"the replay stops: {e}"))
            return
        except Exception as e:  # a construct the enumeration mishandles: said, and the rest goes on
            t.unreplayed.append((str(path), f"the replay stops: {type(e).__name__}: {e}"))
            return
        finally:
            env.hook = None
            env.said = None
        if state["seg"]:
            segments.append(state["seg"])
        for fk, m in factors.items():
            t.polys[fk] = t.polys.get(fk, 0) + m
        t.segments.extend(segments)
        t.user_dialogues += 1
        t.user_turns += state["annotated"]
        for i, m in counts.items():
            t.choose_turns[i] = t.choose_turns.get(i, 0) + m


_Heard = namedtuple("_Heard", "channel said heard confidence position")  # env.Recognition's fields, built faster


def poly_key(poly: dict) -> tuple | None:
    """A factor of the likelihood as a key: its terms with their factors relative to the largest (a constant
    factor does not move the maximum); None for a constant, which says nothing."""
    top = max(poly.values(), default=0.0)
    if top <= 0.0:
        return None
    if len(poly) == 1:
        (e,) = poly
        return None if e == 0 else ((e, 1.0),)
    return tuple(sorted((e, float(f"{c / top:.12g}")) for e, c in poly.items()))


def _count_bits(mask: int, counts: dict[int, int]) -> None:
    i = 0
    while mask:
        if mask & 1:
            counts[i] = counts.get(i, 0) + 1
        mask >>= 1
        i += 1


# ====================================================================== estimates
def clopper_pearson(k: int, n: int) -> tuple[float, float]:
    """The exact 95% interval of a binomial proportion: Beta quantiles (scipy.special: scipy.stats alone
    takes a second to import)."""
    from scipy.special import betaincinv

    lo = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, 0.025))
    hi = 1.0 if k == n else float(betaincinv(k + 1, n - k, 0.975))
    return lo, hi


def fit_beta(x: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Beta(a, b) by maximum likelihood (Newton on the sufficient statistics, from the moments), and the
    inverse of the Fisher information, n·[[ψ1(a)−ψ1(a+b), −ψ1(a+b)], [−ψ1(a+b), ψ1(b)−ψ1(a+b)]]."""
    from scipy.special import digamma, polygamma

    n = len(x)
    s1, s2 = float(np.mean(np.log(x))), float(np.mean(np.log1p(-x)))
    m, v = float(np.mean(x)), float(np.var(x))
    common = m * (1 - m) / v - 1 if v > 0 else 100.0
    a, b = max(m * common, 1e-3), max((1 - m) * common, 1e-3)
    for _ in range(200):
        g = np.array([s1 - digamma(a) + digamma(a + b), s2 - digamma(b) + digamma(a + b)])
        t = polygamma(1, a + b)
        h = np.array([[polygamma(1, a) - t, -t], [-t, polygamma(1, b) - t]])
        step = np.linalg.solve(h, g)  # -Hessian of the mean log-likelihood is h: Newton's step is h⁻¹ g
        scale = 1.0
        while a + scale * step[0] <= 0 or b + scale * step[1] <= 0:
            scale /= 2
        a, b = a + scale * step[0], b + scale * step[1]
        if abs(step[0]) < 1e-12 * a and abs(step[1]) < 1e-12 * b:
            break
    t = polygamma(1, a + b)
    info = n * np.array([[polygamma(1, a) - t, -t], [-t, polygamma(1, b) - t]])
    return float(a), float(b), np.linalg.inv(info)


def uniform_interval(x: np.ndarray) -> tuple[float, float, tuple[float, float], tuple[float, float]]:
    """Uniform(lo, hi) by maximum likelihood (the least and the greatest value) and exact 95% intervals
    for each end: with R the range, P((min − lo)/R > t) = (1 + t)^−(n−1), and likewise for the top."""
    n = len(x)
    lo, hi = float(np.min(x)), float(np.max(x))
    t = 0.05 ** (-1.0 / (n - 1)) - 1.0
    r = hi - lo
    return lo, hi, (max(0.0, lo - t * r), lo), (hi, min(1.0, hi + t * r))


@dataclass
class Estimate:
    name: str
    kind: str  # "probability" | "distribution" | "weight"
    value: Any  # a float, or (distribution, parameters)
    interval: Any  # (lo, hi), or per distribution parameter (lo, hi)
    n: int
    method: str
    parameter: Parameter | None  # the literal it replaces; None when the game gives none (a default)
    declared: str
    note: str | None = None  # why it is not written back, when it is not

    written: str | None = None  # the literal as -o writes it (a choose's weights are rounded together)

    def text(self) -> str:
        if self.written is not None:
            return self.written
        if self.kind == "distribution":
            return literal("distribution", self.value)
        return literal("probability", self.value)

    def interval_text(self) -> str:
        if self.kind == "distribution":
            names = _DIST_PARAMS.get(self.value[0], ())
            return ", ".join(f"{p} {_num(lo)}–{_num(hi)}" for p, (lo, hi) in zip(names, self.interval))
        return f"{_num(self.interval[0])}–{_num(self.interval[1])}"


@dataclass
class Unfitted:
    name: str
    declared: str
    parameter: Parameter | None
    why: str


_DIST_PARAMS = {"Beta": ("a", "b"), "Uniform": ("lo", "hi"), "Fixed": ("c",)}


def _num(x: float) -> str:
    return f"{x:.4g}"


def _decode(exps: list[int], n_atoms: int) -> np.ndarray:
    mask = (1 << BITS) - 1
    out = np.array([[(e >> (BITS * p)) & mask for p in range(n_atoms)] for e in exps], dtype=float)
    return out.reshape(len(exps), n_atoms)


def _log_atoms(q: np.ndarray, E: np.ndarray) -> np.ndarray:
    """E @ log q per row, −inf for a row that uses an atom at 0."""
    out = E @ np.log(np.maximum(q, 1e-300))
    zero = q <= 0
    if zero.any() and len(E):
        out = np.where((E[:, zero] > 0).any(axis=1), -np.inf, out)
    return out


class Factors:
    """Σ_f m_f log Σ_i coef_i · Π_p q_p^E_ip over the likelihood's factors (each with its multiplicity),
    where q holds the atoms: the coherence c, 1 − c and each fitted choose's weights."""

    def __init__(self, polys: dict, n_atoms: int):
        terms, groups, mult = [], [], []
        for g, (key, m) in enumerate(sorted(polys.items())):
            for e, c in key:
                terms.append((e, c))
                groups.append(g)
            mult.append(m)
        self.n_atoms = n_atoms
        self.E = _decode([e for e, _ in terms], n_atoms)
        self.logcoef = np.log(np.array([c for _, c in terms], dtype=float))
        self.group = np.array(groups, dtype=np.int64)
        self.mult = np.array(mult, dtype=float)
        self.starts = (np.flatnonzero(np.r_[True, self.group[1:] != self.group[:-1]]) if len(groups)
                       else np.array([], int))

    def weights(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        """Each term's share of its factor, and the log-likelihood."""
        if not len(self.E):
            return np.zeros(0), 0.0
        lt = self.logcoef + _log_atoms(q, self.E)
        top = np.maximum.reduceat(lt, self.starts)
        top = np.where(np.isfinite(top), top, -1e300)
        w = np.exp(lt - top[self.group])
        s = np.maximum(np.add.reduceat(w, self.starts), 1e-300)
        return w / s[self.group], float(np.sum(self.mult * (top + np.log(s))))

    def counts(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        """The expected count of each atom given the logs, and the log-likelihood."""
        a, ll = self.weights(q)
        if not len(a):
            return np.zeros(self.n_atoms), 0.0
        return (a * self.mult[self.group]) @ self.E, ll

    def hessian(self, q: np.ndarray) -> np.ndarray:
        """d² log L / dq_p dq_s = Σ_f m_f [Σ_i a_i (A_ip A_is − δ_ps E_ip / q_p²) − ā_fp ā_fs], A = E / q."""
        P = self.n_atoms
        if not len(self.E):
            return np.zeros((P, P))
        active = q > 0
        keep = ~((self.E[:, ~active] > 0).any(axis=1)) if (~active).any() else np.ones(len(self.E), bool)
        a, _ = self.weights(q)
        m = self.mult[self.group]
        qs = np.where(active, q, 1.0)
        A = self.E / qs
        A[~keep] = 0.0
        a = np.where(keep, a, 0.0)
        first = (A * (a * m)[:, None]).T @ A
        first -= np.diag(((a * m)[:, None] * self.E / qs**2).sum(axis=0))
        abar = np.add.reduceat(A * a[:, None], self.starts, axis=0)
        return first - (abar * self.mult[:, None]).T @ abar


class Segments:
    """The stretches of dialogues in which the user's hidden state is unknown, each a chain of layers of
    transitions (from a state, to a state, exponents, factor) starting from one state. They are batched by
    depth, so that one forward-backward pass over all of them costs a few array operations per depth."""

    def __init__(self, segments: list, n_atoms: int):
        self.n_atoms = n_atoms
        self.S = len(segments)
        unique: dict[int, int] = {}
        depth_entries: list[list] = []
        sizes: list[list[int]] = []  # per depth: the number of states of each segment present
        ends = []
        for si, seg in enumerate(segments):
            ends.append(len(seg))
            n_states = [1]
            for k, (src, dst, exps, coefs) in enumerate(seg):
                n_states.append(max(dst) + 1)
                while len(depth_entries) <= k:
                    depth_entries.append([])
                depth_entries[k].append((si, src, dst, [unique.setdefault(e, len(unique)) for e in exps], coefs))
            for k, n in enumerate(n_states):
                while len(sizes) <= k:
                    sizes.append([0] * len(segments))
                sizes[k][si] = n
        self.ends = np.array(ends, dtype=np.int64)
        self.E = _decode(list(unique), n_atoms)
        self.seg_of: list[np.ndarray] = []  # per depth: each state's segment
        offsets = []
        for states_per_segment in sizes:
            per = np.array(states_per_segment, dtype=np.int64)
            offsets.append(np.r_[0, np.cumsum(per)[:-1]])
            self.seg_of.append(np.repeat(np.arange(len(per)), per))
        self.layers = []
        for k, entries in enumerate(depth_entries):
            src = np.concatenate([offsets[k][si] + np.asarray(a, dtype=np.int64) for si, a, _, _, _ in entries])
            dst = np.concatenate([offsets[k + 1][si] + np.asarray(b, dtype=np.int64) for si, _, b, _, _ in entries])
            eidx = np.concatenate([np.asarray(e, dtype=np.int64) for _, _, _, e, _ in entries])
            logc = np.log(np.concatenate([np.asarray(c, dtype=float) for _, _, _, _, c in entries]))
            seg = np.concatenate([np.full(len(a), si, dtype=np.int64) for si, a, _, _, _ in entries])
            self.layers.append((src, dst, eidx, logc, seg))

    def counts(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        if not self.S:
            return np.zeros(self.n_atoms), 0.0
        elog = _log_atoms(q, self.E)
        K = len(self.layers)
        alphas = [np.ones(len(self.seg_of[0]))]
        scales, weights = [], []
        ll = np.zeros(self.S)
        for k, (src, dst, eidx, logc, _) in enumerate(self.layers):
            w = np.exp(logc + elog[eidx])
            weights.append(w)
            nxt = np.bincount(dst, alphas[k][src] * w, minlength=len(self.seg_of[k + 1]))
            s = np.bincount(self.seg_of[k + 1], nxt, minlength=self.S)
            present = self.ends > k
            s = np.where(present, np.maximum(s, 1e-300), 1.0)
            ll += np.log(s)
            alphas.append(nxt / s[self.seg_of[k + 1]])
            scales.append(s)
        xi_by_e = np.zeros(len(self.E))
        beta = np.ones(len(self.seg_of[K]))
        for k in range(K - 1, -1, -1):
            src, dst, eidx, logc, seg = self.layers[k]
            contrib = weights[k] * beta[dst] / scales[k][seg]
            b = np.bincount(src, contrib, minlength=len(self.seg_of[k]))
            beta = np.where(self.ends[self.seg_of[k]] == k, 1.0, b)
            xi_by_e += np.bincount(eidx, alphas[k][src] * contrib, minlength=len(self.E))
        return xi_by_e @ self.E, float(ll.sum())


class Model:
    """The likelihood of every informative turn: its factors and its segments."""

    def __init__(self, polys: dict, segments: list, n_atoms: int):
        self.n_atoms = n_atoms
        self.factors = Factors(polys, n_atoms)
        self.segments = Segments(segments, n_atoms)

    def used(self) -> np.ndarray:
        """The atoms some term or transition has (the others are not in the likelihood)."""
        out = np.zeros(self.n_atoms, bool)
        for E in (self.factors.E, self.segments.E):
            if len(E):
                out |= E.sum(axis=0) > 0
        return out

    def counts(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        c1, l1 = self.factors.counts(q)
        c2, l2 = self.segments.counts(q)
        return c1 + c2, l1 + l2


def em(model: Model, groups: list[list[int]], q0: np.ndarray, fixed: tuple[int, float] | None = None,
       tol: float = 1e-10, limit: int = 5_000) -> tuple[np.ndarray, float, int]:
    """The maximum of the likelihood over the atoms, each group of which (coherence and its complement;
    a choose's branches) sums to 1; `fixed` holds one atom at a value (a profile). EM (each term or path
    is a complete account of its turns, with its counts of each atom), accelerated by SQUAREM (Varadhan
    and Roland 2008): two EM steps give a direction, a step along it is taken when the likelihood gains."""

    def step(q: np.ndarray) -> tuple[np.ndarray, float]:
        C, ll = model.counts(q)
        new = q.copy()
        for g in groups:
            if fixed is not None and fixed[0] in g:
                rest = [a for a in g if a != fixed[0]]
                total = C[rest].sum()
                new[fixed[0]] = fixed[1]
                new[rest] = (1.0 - fixed[1]) * (C[rest] / total if total > 0 else np.full(len(rest), 1 / len(rest)))
                continue
            total = C[g].sum()
            if total > 0:
                new[g] = C[g] / total
        return new, ll

    def valid(q: np.ndarray) -> bool:
        return bool(np.all(q >= 0) and np.all(q <= 1)) and all(abs(q[g].sum() - 1) < 1e-9 for g in groups)

    q = q0.copy()
    evaluations = 0
    while evaluations < limit:
        q1, _ = step(q)
        q2, ll1 = step(q1)
        evaluations += 2
        if float(np.max(np.abs(q2 - q1))) < tol:
            q = q2
            break
        r, v = q1 - q, q2 - 2 * q1 + q
        nv = float(np.sqrt(v @ v))
        best = q2
        if nv > 0:
            alpha = -float(np.sqrt(r @ r)) / nv
            if alpha < -1:  # a longer step than EM's along the same direction
                cand = q - 2 * alpha * r + alpha * alpha * v
                if valid(cand):
                    after, ll_c = step(cand)
                    evaluations += 1
                    if ll_c >= ll1:  # no worse than EM's first step: keep it, and EM's step from it
                        best = after
        change = float(np.max(np.abs(best - q)))
        q = best
        if change < tol:
            break
    return q, model.counts(q)[1], evaluations


def information(model: Model, q: np.ndarray, free: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """The observed information in free coordinates, each (atom, its complement): the atom up by one, the
    complement down by one (a group's last active atom is what the others leave). The factors' part is
    exact; the segments' part is differences of their score, E[count_p] / q_p (Fisher's identity)."""
    P = model.n_atoms
    J = np.zeros((P, len(free)))
    for k, (p, comp) in enumerate(free):
        J[p, k] += 1.0
        J[comp, k] -= 1.0
    H = J.T @ model.factors.hessian(q) @ J
    if model.segments.S:
        def score(x: np.ndarray) -> np.ndarray:
            C, _ = model.segments.counts(x)
            return J.T @ np.where(x > 0, C / np.where(x > 0, x, 1.0), 0.0)

        cols = []
        for k, (p, comp) in enumerate(free):
            h = min(1e-5, q[p] / 10, q[comp] / 10)
            cols.append((score(q + h * J[:, k]) - score(q - h * J[:, k])) / (2 * h))
        Hs = np.array(cols).T
        H = H + (Hs + Hs.T) / 2
    return -H, J


def logit_interval(p: float, se: float) -> tuple[float, float]:
    """A Wald interval on the logit scale, mapped back: inside (0, 1) whatever the error."""
    if not 0.0 < p < 1.0 or not math.isfinite(se):
        return 0.0, 1.0
    z = math.log(p / (1 - p))
    s = se / (p * (1 - p))
    return 1 / (1 + math.exp(-(z - Z95 * s))), 1 / (1 + math.exp(-(z + Z95 * s)))


def profile_bound(lik: Model, groups, q_hat: np.ndarray, ll_hat: float, atom: int, upward: bool) -> float:
    """Where the profile likelihood of one atom falls 1.92 below its maximum, on one side of the estimate."""
    from scipy.optimize import brentq

    here = float(q_hat[atom])
    end = 1.0 - 1e-9 if upward else 1e-9
    if (upward and here >= end) or (not upward and here <= end):
        return 1.0 if upward else 0.0

    def drop(psi: float) -> float:
        q0 = q_hat.copy()
        return ll_hat - em(lik, groups, q0, fixed=(atom, psi), tol=1e-9, limit=5_000)[1] - LR95

    if drop(end) < 0:
        return 1.0 if upward else 0.0
    lo, hi = (here, end) if upward else (end, here)
    return float(brentq(drop, lo, hi, xtol=1e-7))


@dataclass
class Result:
    game: str
    file: str
    logs: int
    turns: int
    annotated: int
    estimates: list[Estimate]
    unfitted: list[Unfitted]
    notes: list[str]
    seconds: float = 0.0
    user_dialogues: int = 0
    stretches: int = 0  # stretches of turns in which the user's hidden state was not known
    output: str | None = None
    not_written: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        def where(p: Parameter | None):
            return {"file": p.span.file, "line": p.span.line, "column": p.span.column} if p is not None else None

        def value(e: Estimate):
            if e.kind == "distribution":
                return {"distribution": e.value[0], "parameters": list(e.value[1]),
                        "intervals": {k: list(iv) for k, iv in zip(_DIST_PARAMS[e.value[0]], e.interval)}}
            return e.value

        return _finite({
            "format": FORMAT, "version": VERSION, "game": self.game, "file": self.file, "logs": self.logs,
            "turns": self.turns, "annotated_turns": self.annotated, "user_dialogues": self.user_dialogues,
            "hidden_stretches": self.stretches,
            "fitted": [{"name": e.name, "kind": e.kind, "declared": e.declared, "fitted": e.text(),
                        "value": value(e), "interval": (list(e.interval) if e.kind != "distribution" else None),
                        "n": e.n, "method": e.method, "where": where(e.parameter), "note": e.note,
                        "written": e.parameter is not None and e.note is None}
                       for e in self.estimates],
            "not_fitted": [{"name": u.name, "declared": u.declared, "where": where(u.parameter), "why": u.why}
                           for u in self.unfitted],
            "notes": list(self.notes), "output": self.output, "not_written": list(self.not_written),
            "seconds": round(self.seconds, 3),
        })


def _finite(doc):
    """The document with every number that is not finite as null: the JSON has no NaN or Infinity."""
    if isinstance(doc, dict):
        return {k: _finite(v) for k, v in doc.items()}
    if isinstance(doc, (list, tuple)):
        return [_finite(v) for v in doc]
    if isinstance(doc, float) and not math.isfinite(doc):
        return None
    return doc


def fit(game: CompiledGame, program, paths: list[Path], jobs: int | None = None) -> Result:
    """Every estimate the logs at `paths` allow for `game` (compiled from `program`)."""
    import time

    started = time.perf_counter()
    texts = program.sources.texts
    params = parameters(program.items, texts)
    by_name = {p.name: p for p in params}
    user = UserPaths(game, params, choose_statements(program.items))
    tally = scan(game, user if not user.problems else None, paths, jobs)
    user.memo.clear()  # what the pass remembered is no longer needed (and the collector need not sweep it)
    user.free.clear()
    if tally.logs == 0:
        raise FitError("no logs to fit")
    if tally.annotated == 0:
        raise FitError(f"no annotated turn in {tally.logs:,} log{'s' if tally.logs != 1 else ''}: every turn's "
                       "'said' is null, so no recognition can be called right or wrong and no user turn is known "
                       "(annotate what the user did: Session.turn(..., said=[...]), or the console)")
    estimates: list[Estimate] = []
    unfitted: list[Unfitted] = []
    notes: list[str] = []
    root = program.path

    def declared(name: str, default: str) -> tuple[Parameter | None, str]:
        p = by_name.get(name)
        return (p, p.text) if p is not None else (None, f"{default} (default)")

    # ---------------------------------------------------------------- channels
    for ci, ch in enumerate(game.program.channels):
        rates = [("error", "0", tally.errors[ci], f"no annotated recognition by '{ch.name}' of an act it may "
                  "mishear as another")]
        rates += [(key, "0", counts, why) for key, counts, why in (
            ("miss", tally.misses[ci], f"no annotated act that '{ch.name}' carries"),
            ("false_alarm", tally.alarms[ci], "no annotated turn")) if f"channel.{ch.name}.{key}" in by_name]
        for key, default, (n, k), why in rates:  # a miss or false alarm rate only where the channel declares it
            name = f"channel.{ch.name}.{key}"
            p, text = declared(name, default)
            if p is not None and not p.literal:
                unfitted.append(Unfitted(name, text, p, "written as an expression: it depends on the state"))
            elif n == 0:
                unfitted.append(Unfitted(name, text, p, why))
            else:
                estimates.append(Estimate(name, "probability", k / n, clopper_pearson(k, n), n, "Clopper-Pearson", p,
                                          text, None if p is not None else f"not written: channel '{ch.name}' gives "
                                          f"no {key.replace('_', ' ')} (add one to have it written)"))
        for side, dist, xs in (("right", ch.right, tally.right[ci]), ("wrong", ch.wrong, tally.wrong[ci])):
            name = f"channel.{ch.name}.confidence.{side}"
            p, text = declared(name, "Fixed(1)")
            if ch.confidences:  # which pair a recognition drew from depends on the state the log does not keep
                unfitted.append(Unfitted(name, text, p, f"channel '{ch.name}' has 'confidence … when': its "
                                         "recognitions' confidences come from more than one distribution"))
                continue
            est, why = _confidence(name, dist.kind, np.array(xs, dtype=float), side, ch.name, p, text)
            if est is not None:
                estimates.append(est)
            else:
                unfitted.append(Unfitted(name, text, p, why))

    # ---------------------------------------------------------------- the user model
    user_names = [q.name for q in params if q.name == "user.coherence" or q.name.startswith("user.choose.")]
    if "user.coherence" not in user_names:
        user_names.insert(0, "user.coherence")
    why_not = None
    if user.problems:
        why_not = user.problems[0]
    elif tally.too_large:
        why_not = f"the enumeration of the user model's paths stops: {tally.too_large}"
    elif tally.drawn and tally.user_dialogues == 0:
        s = user.robot_draws
        assert s is not None  # `drawn` counts only logs of a game whose robot draws (_Scanner.one)
        why_not = (f"the robot's own rules draw random numbers during a dialogue (at {s.file}:{s.line}): a "
                   f"replay of the {tally.drawn:,} simulated logs cannot know what they drew (live logs can be "
                   "replayed)")
    elif tally.user_dialogues == 0:
        why_not = "no annotated dialogue replayed (see the notes)"
    if why_not is not None:
        for name in user_names:
            p, text = declared(name, "1" if name == "user.coherence" else "")
            unfitted.append(Unfitted(name, text, p, why_not))
    else:
        _fit_user(user, tally, declared, estimates, unfitted)
    done = {e.name for e in estimates} | {u.name for u in unfitted}
    for q in params:
        if q.name in done:
            continue
        number = int(q.name.split(".")[2]) if q.name.startswith("user.choose.") else None
        if q.kind == "constant" and q.name.startswith("param."):
            unfitted.append(Unfitted(q.name, q.text, q, "a parameter: its invoker sets it (the default applies to "
                                     "the game alone), not one of the simulator's numbers"))
        elif q.kind == "constant":
            unfitted.append(Unfitted(q.name, q.text, q, "a constant: part of the game's structure, not one of the "
                                     "simulator's numbers"))
        elif not q.literal:
            unfitted.append(Unfitted(q.name, q.text, q, "written as an expression"))
        elif q.name.startswith("channel.") and ".confuse." in q.name:
            unfitted.append(Unfitted(q.name, q.text, q, "rdsl fit does not estimate confusion rows"))
        elif q.name.startswith("channel.") and ".confidence." in q.name:
            unfitted.append(Unfitted(q.name, q.text, q, "a 'confidence … when' distribution: which recognitions "
                                     "drew from it depends on the state, which the log does not keep"))
        elif number in user.unfitted_chooses:
            unfitted.append(Unfitted(q.name, q.text, q, user.unfitted_chooses[number]))
        else:
            unfitted.append(Unfitted(q.name, q.text, q, "the logs do not inform it"))

    # ---------------------------------------------------------------- notes
    if tally.unaligned:
        notes.append(f"{tally.unaligned:,} recognitions at a position the annotation has no act for, or of an act "
                     "their channel does not carry, are left out of the channels' estimates")
    if tally.echoed:
        notes.append(f"{tally.echoed:,} turn(s) were heard by the game's own channels (\"simulated\": true, the "
                     "console's noisy mode): their recognitions are left out of the channels' estimates")
    if tally.drawn and tally.user_dialogues:
        notes.append(f"{tally.drawn:,} simulated log(s) are left out of the user model's estimates: the robot's "
                     "rules draw random numbers during a dialogue, which a replay cannot know")
    if tally.unreplayed:
        path, why = tally.unreplayed[0]
        notes.append(f"{len(tally.unreplayed):,} log(s) do not replay to their recorded states, and their user "
                     f"turns are left out (first: {path}: {why})")
    if tally.impossible:
        path, turn = tally.impossible[0]
        notes.append(f"{len(tally.impossible):,} log(s) have a turn the user model cannot produce, and are left "
                     f"out of its estimates (first: {path}, turn {turn})")
    for e in estimates:
        if e.parameter is not None and e.parameter.span.file != root and e.note is None:
            e.note = f"not written: it is in the imported file {e.parameter.span.file}"
    chooses: dict[str, list[Estimate]] = {}
    for e in estimates:
        if e.kind == "weight":
            chooses.setdefault(e.name.rsplit(".", 1)[0], []).append(e)
    for group in chooses.values():
        for e, text in zip(group, simplex_texts([e.value for e in group])):
            e.written = text
    order = {q.name: i for i, q in enumerate(params)}
    estimates.sort(key=lambda e: order.get(e.name, -1))
    unfitted.sort(key=lambda u: order.get(u.name, -1))
    return Result(game.name, root, tally.logs, tally.turns, tally.annotated, estimates, unfitted, notes,
                  time.perf_counter() - started, tally.user_dialogues, len(tally.segments))


def _confidence(name: str, kind: str, x: np.ndarray, side: str, channel: str, p, text):
    """An estimate of one confidence distribution, or why there is none."""
    n = len(x)
    what = f"{side} recognition{'s' if n != 1 else ''} by '{channel}'"
    if kind == "Beta":
        if n < 2:
            return None, f"{'no' if n == 0 else 'one'} annotated {what}: a Beta needs at least two"
        if np.any((x <= 0) | (x >= 1)):
            k = int(np.sum((x <= 0) | (x >= 1)))
            return None, f"{k:,} of the {n:,} confidences of {what} are exactly 0 or 1, which no Beta gives"
        if np.var(x) == 0:
            return None, f"the {n:,} confidences of {what} are all {x[0]:g}: no Beta fits them"
        try:
            a, b, cov = fit_beta(x)
        except (np.linalg.LinAlgError, FloatingPointError, ValueError):
            a = b = math.nan
            cov = np.full((2, 2), math.nan)
        if not all(math.isfinite(v) and v > 0 for v in (a, b, cov[0, 0], cov[1, 1])):
            return None, f"the Beta fit of the {n:,} confidences of {what} did not converge"
        ia = _log_wald(a, math.sqrt(cov[0, 0]))
        ib = _log_wald(b, math.sqrt(cov[1, 1]))
        return Estimate(name, "distribution", ("Beta", (a, b)), (ia, ib), n,
                        "maximum likelihood; Wald from the Fisher information (log scale)", p, text,
                        None if p is not None else "not written: the channel declares no distribution"), None
    if kind == "Uniform":
        if n < 2:
            return None, f"{'no' if n == 0 else 'one'} annotated {what}: a Uniform needs at least two"
        lo, hi, ilo, ihi = uniform_interval(x)
        if hi <= lo:
            return None, f"the {n:,} confidences of {what} are all {lo:g}: no Uniform of two ends fits them"
        return Estimate(name, "distribution", ("Uniform", (lo, hi)), (ilo, ihi), n,
                        "maximum likelihood (least and greatest); exact intervals", p, text,
                        None if p is not None else "not written: the channel declares no distribution"), None
    seen = f"; the logs' {n:,} {what} lie in {float(np.min(x)):.4g}–{float(np.max(x)):.4g}" if n else ""
    return None, f"a {kind} confidence has no shape to fit{seen}"


def _log_wald(x: float, se: float) -> tuple[float, float]:
    s = se / x
    return x * math.exp(-Z95 * s), x * math.exp(Z95 * s)


def _fit_user(user: UserPaths, tally: Tally, declared, estimates: list, unfitted: list) -> None:
    lik = Model(tally.polys, tally.segments, len(user.atoms))
    present = lik.used()
    groups = [[0, 1]]
    specs: list[dict] = []  # the fitted chooses of groups[1:]
    for spec in user.fitted:
        atoms = list(range(spec["atom"], spec["atom"] + len(spec["params"])))
        if present[atoms].any():
            groups.append(atoms)
            specs.append(spec)
        else:
            for q in spec["params"]:
                unfitted.append(Unfitted(q.name, q.text, q, "no annotated turn ran this choose on a path that "
                                         "explains what the user did"))
    q0 = np.zeros(len(user.atoms))
    pc, text_c = declared("user.coherence", "1")
    c = float(user.program.user.coherence)
    q0[0] = 0.5 * c + 0.25
    q0[1] = 1 - q0[0]
    for spec in user.fitted:
        ws = np.array([q.value for q in spec["params"]], dtype=float)
        k = len(ws)
        q0[spec["atom"]:spec["atom"] + k] = 0.5 * ws / max(ws.sum(), 1e-12) + 0.5 / k
    q, ll, _ = em(lik, groups, q0)
    # EM creeps towards a boundary (a branch the logs never need) and stops short of it: an atom left small
    # is set to 0 when the likelihood loses nothing by it, and its interval is then a profile likelihood's
    for g in groups:
        for a in sorted(g, key=lambda a: q[a]):
            if q[a] >= 1e-3 or sum(1 for b in g if q[b] > 0) < 2:
                break
            trial = q.copy()
            trial[a] = 0.0
            trial[g] /= trial[g].sum()
            snapped, ll_snapped, _ = em(lik, groups, trial, tol=1e-12)
            if ll_snapped >= ll - 1e-9 and snapped[a] == 0.0:
                q, ll = snapped, max(ll, ll_snapped)
    free = []
    for g in groups:
        active = [a for a in g if q[a] > 0]
        free += [(a, active[-1]) for a in active[:-1]]
    cov = None
    flat: set[int] = set()
    if free:
        info, J = information(lik, q, free)
        vals, vecs = np.linalg.eigh(info)
        limit = 1e-9 * max(1.0, float(np.max(np.abs(vals))))
        for v, vec in zip(vals, vecs.T):
            if v <= limit:
                flat |= {free[k][0] for k in range(len(free)) if abs(vec[k]) > 0.3}
                flat |= {free[k][1] for k in range(len(free)) if abs(vec[k]) > 0.3}
        keep = [k for k in range(len(free)) if free[k][0] not in flat and free[k][1] not in flat]
        if keep:
            sub = info[np.ix_(keep, keep)]
            cov = np.zeros_like(info)
            try:
                cov[np.ix_(keep, keep)] = np.linalg.inv(sub)
            except np.linalg.LinAlgError:
                cov = None

    def interval(atom: int) -> tuple[float, float]:
        value = float(q[atom])
        if value <= 0.0 or value >= 1.0 or cov is None:
            return (profile_bound(lik, groups, q, ll, atom, upward=False) if value > 0 else 0.0,
                    profile_bound(lik, groups, q, ll, atom, upward=True) if value < 1 else 1.0)
        var = float(J[atom] @ cov @ J[atom])
        return logit_interval(value, math.sqrt(max(var, 0.0)))

    def unclear(atoms) -> bool:
        return any(a in flat for a in atoms)

    method = "EM; Wald on the logit scale from the observed information"
    if unclear([0, 1]):
        unfitted.append(Unfitted("user.coherence", text_c, pc, "the logs do not tell coherent answers from "
                                 "incoherent ones"))
    else:
        estimates.append(Estimate("user.coherence", "probability", float(q[0]), interval(0), tally.user_turns,
                                  method if 0 < q[0] < 1 else "EM; profile likelihood (on the boundary)", pc, text_c,
                                  None if pc is not None else "not written: the user model gives no coherence "
                                  "(add 'coherence 1' to have it written)"))
    for gi, spec in zip(range(1, len(groups)), specs):
        atoms = groups[gi]
        n = tally.choose_turns.get(user.fitted.index(spec), 0)
        if unclear(atoms):
            for qp in spec["params"]:
                unfitted.append(Unfitted(qp.name, qp.text, qp, "the logs do not tell this choose's branches apart"))
            continue
        for a, qp in zip(atoms, spec["params"]):
            estimates.append(Estimate(qp.name, "weight", float(q[a]), interval(a), n,
                                      method if 0 < q[a] < 1 else "EM; profile likelihood (on the boundary)",
                                      qp, qp.text))


# ====================================================================== the pass, in processes
_WORK: dict = {}


def scan(game: CompiledGame, user: UserPaths | None, paths: list[Path], jobs: int | None = None) -> Tally:
    """One pass over the logs: in this process, or shared among processes (forked: they inherit the
    game) for many logs on a machine with more than one core. The result is the same either way."""
    if jobs is None:
        jobs = _cores() if len(paths) >= PARALLEL_FROM else 1
    jobs = max(1, min(jobs, len(paths) // 500 or 1))
    if jobs > 1 and "fork" in _start_methods():
        import multiprocessing as mp

        size = -(-len(paths) // jobs)  # contiguous chunks, merged in order: the serial pass's order exactly
        chunks = [paths[i:i + size] for i in range(0, len(paths), size)]
        _WORK["game"], _WORK["user"] = game, user
        try:
            with mp.get_context("fork").Pool(len(chunks)) as pool:
                parts = pool.map(_scan_chunk, [[str(p) for p in c] for c in chunks])
        finally:
            _WORK.clear()
        total = Tally.of(len(game.program.channels))
        for part in parts:
            if isinstance(part, BaseException):
                raise part
            total.merge(part)
        return total
    return _Scanner(game, user).scan(paths)


def _scan_chunk(paths: list[str]):
    try:
        return _Scanner(_WORK["game"], _WORK["user"]).scan([Path(p) for p in paths])
    except L.LogError as e:
        return L.LogError(str(e))


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _start_methods() -> list[str]:
    import multiprocessing as mp

    return mp.get_all_start_methods()


# ====================================================================== output
def table_text(r: Result) -> str:
    lines = [f"{r.game}: {r.logs:,} log{'s' if r.logs != 1 else ''}, {r.turns:,} turns ({r.annotated:,} annotated); "
             f"the user model from {r.user_dialogues:,} dialogue{'s' if r.user_dialogues != 1 else ''}"]
    rows = [("number", "declared", "fitted", "95% interval", "n", "where")]
    for e in r.estimates:
        where = f"{e.parameter.span.file}:{e.parameter.span.line}" if e.parameter is not None else "(no literal)"
        rows.append((e.name, e.declared, e.text(), e.interval_text(), f"{e.n:,}", where))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines.append("")
    for k, row in enumerate(rows):
        cells = [row[i].ljust(widths[i]) if i != 4 else row[i].rjust(widths[i]) for i in range(len(row))]
        lines.append("  ".join(cells).rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    marked = [e for e in r.estimates if e.note]
    if marked:
        lines.append("")
        for e in marked:
            lines.append(f"{e.name}: {e.note}")
    if r.unfitted:
        lines.append("")
        lines.append("not fitted (left as declared):")
        for u in r.unfitted:
            where = f" ({u.parameter.span.file}:{u.parameter.span.line})" if u.parameter is not None else ""
            shown = f" {u.declared}" if u.declared else ""
            lines.append(f"  {u.name}{shown}{where}: {u.why}")
    for note in r.notes:
        lines.append(f"note: {note}")
    if r.output:
        lines.append("")
        lines.append(f"wrote {r.output}")
    for w in r.not_written:
        lines.append(f"note: {w}")
    return "\n".join(lines)


def simplex_texts(values: list[float], digits: int = 4) -> list[str]:
    """Weights rounded to `digits` decimals that sum to exactly 1 (the largest remainders round up)."""
    scale = 10 ** digits
    raw = [max(0.0, v) * scale for v in values]
    total = sum(raw) or 1.0
    raw = [x * scale / total for x in raw]
    floors = [math.floor(x) for x in raw]
    short = scale - sum(floors)
    order = sorted(range(len(raw)), key=lambda i: raw[i] - floors[i], reverse=True)
    for i in order[:short]:
        floors[i] += 1
    out = []
    for k in floors:
        whole, frac = divmod(k, scale)
        text = f"{whole}" if frac == 0 else f"{whole}.{frac:0{digits}d}".rstrip("0")
        out.append(text)
    return out


def changes(r: Result, root: str) -> tuple[dict, list[str]]:
    """The literals to write in the root file, and what is not written (in imported files)."""
    out: dict = {}
    skipped: list[str] = []
    for e in r.estimates:
        p = e.parameter
        if p is None:
            continue
        if p.span.file != root:
            skipped.append(f"{e.name} is in the imported file {p.span.file}: FITTED.rdl holds the root file only, "
                           f"so its fitted value {e.text()} is not written")
            continue
        if e.note is not None:
            continue
        out[p.span] = e.text()
    return out, skipped


def write_fitted(r: Result, program, game: CompiledGame, args) -> str | None:
    """FITTED.rdl: the root file's text with the fitted literals; checked to compile to the same structure
    before it is written (atomically). Returns an error message, or None."""
    from rdsl.compiler.compile import compile_file
    from rdsl.compiler.game import _atomic_write
    from rdsl.diagnostics import RdslError

    root = program.path
    edits, skipped = changes(r, root)
    texts = rewrite(program.sources.texts, edits)
    try:
        fitted, _, _ = compile_file(root, replaced={root: texts[root]},
                                    import_path=tuple(getattr(args, "import_path", ()) or ()))
    except RdslError as e:
        first = e.diagnostics[0].message if e.diagnostics else "error"
        return f"the fitted game does not compile ({first}); nothing written (please report this)"
    if fitted.structure_hash != game.structure_hash:
        return "the fitted game's structure differs from the game's; nothing written (please report this)"
    out = Path(args.output)
    try:
        _atomic_write(out, texts[root].encode("utf-8"))
    except OSError as e:
        return f"cannot write {out}: {e.strerror or e}"
    r.output = str(out)
    r.not_written = skipped
    imports = [f for f in program.sources.texts if f != root]
    if imports and out.resolve().parent != Path(root).resolve().parent:
        r.not_written.append(f"{out} imports its files relative to its own folder ({', '.join(imports)} are "
                             f"beside {root})")
    return None


def run(args) -> int:
    from rdsl.runtime.command import game_of, hierarchy_refusal

    game = game_of(args)
    if game is None:
        return EXIT_ERROR
    refused = hierarchy_refusal(game, "rdsl fit")
    if refused:
        print(f"rdsl: {refused}", file=sys.stderr)
        return EXIT_USAGE
    try:
        program = _program(args)
        paths = log_paths(args.logs)
        result = fit(game, program, paths)
    except (FitError, L.LogError) as e:
        print(f"rdsl: {e}", file=sys.stderr)
        return EXIT_ERROR
    if args.output:
        problem = write_fitted(result, program, game, args)
        if problem is not None:
            print(f"rdsl: {problem}", file=sys.stderr)
            return EXIT_ERROR
    if args.json:
        print(json.dumps(result.to_json(), indent=2, allow_nan=False))
    else:
        print(table_text(result))
    return EXIT_OK


def _program(args):
    """The game's syntax (its parameters' spans and texts), read as the game was."""
    from rdsl.syntax.parser import load_program

    return load_program(args.file, None, tuple(getattr(args, "import_path", ()) or ()))
