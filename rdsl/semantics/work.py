"""How much one turn and one dialogue of a game may compute: a bound from the checked model.

Both backends ask whether to stop (Ctrl-C, SIGTERM) between dialogues, so a bound on a
dialogue's work is a bound on how long a signal waits. The unit is one statement run (an
assignment, a `say`, a test of `if` or of a rule's `when`, one pass through a loop's body
counts what that body runs). A loop runs its body at most as many times as its sequence
can be long, which the checker knows from the sequence's domain, the belief's slots or the
constant's length. Expressions count as part of their statement: none of them loops over
more than a sequence.

The bound of a turn adds what the robot's act may set off, what the simulated user may run
to answer, what each act the user may say in that turn sets off, and the `on turn` rules.
A dialogue's bound is its start plus `max_turns` turns. docs/language.md, "Limits", gives
both limits and docs/robustness.md what they guarantee.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from rdsl.errors import RdslUserError
from rdsl.semantics import domains as D
from rdsl.semantics import ir as I
from rdsl.semantics.model import Model, Rule
from rdsl.syntax.ast import NOWHERE, Span

TURN_LIMIT = 100_000  # statements in one turn
DIALOGUE_LIMIT = 10_000_000  # statements in one dialogue: its start and max_turns turns
DEFAULT_MAX_TURNS = 100  # the learning block's max_turns when it names none


class WorkLimitError(ValueError, RdslUserError):
    """Dialogues of so many turns could compute more than DIALOGUE_LIMIT allows."""


@dataclass(frozen=True)
class Work:
    """The most statements one turn (and a dialogue's start) may run, and where most of it is."""

    turn: int
    start: int
    says: int  # the most user acts the simulated user may say in one turn
    heaviest: Span = NOWHERE  # the statement (most often a loop) that may run the most
    heaviest_runs: int = 0  # what that statement may run, in statements

    def dialogue(self, max_turns: int) -> int:
        return self.start + max_turns * self.turn

    def max_turns_within(self) -> int:
        """The largest max_turns whose dialogues stay within DIALOGUE_LIMIT."""
        return max(0, (DIALOGUE_LIMIT - self.start) // max(1, self.turn))

    def to_json(self) -> dict:
        return {"turn": self.turn, "start": self.start, "says": self.says}


def bound(model: Model) -> Work:
    """The work bound of the game (one pass over its statements)."""
    return _Counter(model).work()


def dialogue_problem(work: Work, max_turns: int) -> str | None:
    """Why dialogues of `max_turns` turns are refused, or None."""
    total = work.dialogue(max_turns)
    if total <= DIALOGUE_LIMIT:
        return None
    return (f"one dialogue may run up to {total:,} statements ({max_turns:,} turns of up to {work.turn:,}), over "
            f"the limit of {DIALOGUE_LIMIT:,}; max_turns may be at most {work.max_turns_within():,} for this game")


def session_problem(work: Work, max_turns: int, invoked: int) -> str | None:
    """Why sessions of a root of `max_turns` turns are refused, or None; `invoked` is the most an invoking act's
    sub-game dialogue may run (rdsl.semantics.interface.SubgameInterface.dialogue_work)."""
    turn = work.turn + invoked
    total = work.start + max_turns * turn
    if total <= DIALOGUE_LIMIT:
        return None
    return (f"one session may run up to {total:,} statements ({max_turns:,} turns of up to {turn:,}, with the "
            f"dialogue of the sub-game an act invokes), over the limit of {DIALOGUE_LIMIT:,}")


def turn_problem(work: Work) -> str | None:
    if work.turn <= TURN_LIMIT:
        return None
    return (f"one turn may run up to {work.turn:,} statements, over the limit of {TURN_LIMIT:,}; this statement "
            f"may run {work.heaviest_runs:,} of them")


class _Counter:
    """Statement counts of blocks, with the longest each sequence expression can be."""

    def __init__(self, model: Model):
        self.model = model
        self.fields = model.fields
        self.variables = {v.name: v.domain for v in model.variables}
        self.slots = {b.name: b.slots for b in model.beliefs}
        self.domains = {d.name: d for d in model.domains}
        self.longest = max([64] + [len(v) for _, v in model.consts if isinstance(v, tuple)])
        self.heaviest: tuple[int, Span] = (0, NOWHERE)

    # ------------------------------------------------------------ the game
    def work(self) -> Work:
        m = self.model
        by = _by_trigger(m.rules)
        system = max((self.rules(by["system"].get(a, ())) for a in range(len(m.system_acts))), default=0)
        user = max((self.rules(by["user"].get(a, ())) for a in range(len(m.user_acts))), default=0)
        answer, says = self.answer()
        turn = 1 + system + answer + max(1, says) * (1 + user) + self.rules(by["turn"].get(None, ()))
        start = 1 + self.rules(by["start"].get(None, ())) + self.block(m.user.on_start, {})
        start += sum(1 for b in m.beliefs if b.start is not None)
        runs, where = self.heaviest
        return Work(turn=turn, start=start, says=says, heaviest=where, heaviest_runs=runs)

    def answer(self) -> tuple[int, int]:
        """The most the simulated user may run to answer one system act, and the most acts it may say."""
        u = self.model.user
        notices, responses = _by_act(u.notices), _by_act(u.responses)
        otherwise = self.block(u.otherwise, {})
        otherwise_says = self.says(u.otherwise, {})
        cost, says = 1, 1  # an incoherent user says one act
        for a in range(len(self.model.system_acts)):
            rules = responses.get(a, ())
            bodies = [self.block(r.body, _binds(r)) for r in rules]
            said = [self.says(r.body, _binds(r)) for r in rules]
            cost = max(cost, self.rules(notices.get(a, ())) + len(rules) + max([*bodies, otherwise]))
            says = max(says, *said, otherwise_says)
        return cost, says

    def rules(self, rules: Iterable[Rule]) -> int:
        return sum(1 + self.block(r.body, _binds(r)) for r in rules)

    # ------------------------------------------------------------ blocks
    def block(self, body: tuple[I.Node, ...], env: dict[str, int]) -> int:
        return sum(self.stmt(s, env) for s in body)

    def stmt(self, s: I.Node, env: dict[str, int]) -> int:
        if isinstance(s, I.IfStmt):
            return 1 + max(self.block(s.then, env), self.block(s.orelse, env))
        if isinstance(s, I.Choose):
            return 1 + max((self.block(c.body, env) for c in s.choices), default=0)
        if isinstance(s, I.Let):
            return 1 + self.block(s.body, {**env, s.var: self.length(s.value, env)})
        if isinstance(s, I.For):
            runs = self.length(s.iterable, env) * self.block(s.body, {**env, s.var: self.longest})
            if runs > self.heaviest[0]:
                self.heaviest = (runs, s.span)
            return 1 + runs
        return 1

    def says(self, body: tuple[I.Node, ...], env: dict[str, int]) -> int:
        """The most `say` statements a block may run."""
        total = 0
        for s in body:
            if isinstance(s, I.Say):
                total += 1
            elif isinstance(s, I.IfStmt):
                total += max(self.says(s.then, env), self.says(s.orelse, env))
            elif isinstance(s, I.Choose):
                total += max((self.says(c.body, env) for c in s.choices), default=0)
            elif isinstance(s, I.Let):
                total += self.says(s.body, {**env, s.var: self.length(s.value, env)})
            elif isinstance(s, I.For):
                total += self.length(s.iterable, env) * self.says(s.body, {**env, s.var: self.longest})
        return total

    # ------------------------------------------------------------ sequences
    def length(self, e: I.Node, env: dict[str, int]) -> int:
        """The longest sequence `e` can be (0 for what is not a sequence)."""
        if isinstance(e, I.Const):
            return len(e.value) if isinstance(e.value, (tuple, list)) else 0
        if isinstance(e, I.ListOf):
            return len(e.items)
        if isinstance(e, I.Local):
            return env.get(e.name, self.longest)
        if isinstance(e, I.FieldValue):
            return _max_length(self.fields[e.field].domain)
        if isinstance(e, I.Var):
            return _max_length(self.variables.get(e.name))
        if isinstance(e, I.Draw):
            return _max_length(self.domains.get(e.domain))
        if isinstance(e, I.TableEntry):
            return max((len(v) for v in e.values if isinstance(v, (tuple, list))), default=0)
        if isinstance(e, I.BeliefEstimate):
            return self.slots.get(e.belief, self.longest)
        if isinstance(e, I.Slice):
            return self.length(e.obj, env)
        if isinstance(e, I.Binary):
            return self.length(e.left, env) + self.length(e.right, env) if e.operator == "+" else 0
        if isinstance(e, I.Cond):
            return max(self.length(e.then, env), self.length(e.orelse, env))
        if isinstance(e, I.Call):
            return max((self.length(a, env) for a in e.args), default=0) if e.fn in ("min", "max") else 0
        if isinstance(e, I.Index):
            return self.longest  # an element of a sequence of sequences
        return 0


def _max_length(domain: D.Domain | None) -> int:
    return domain.max_length if isinstance(domain, D.SeqDomain) else 0


def _binds(rule: Rule) -> dict[str, int]:
    """Pattern variables bound to sequences: the longest value each takes over the matched acts."""
    out: dict[str, int] = {}
    for binds in rule.binds:
        for name, value in binds:
            if isinstance(value, (tuple, list)):
                out[name] = max(out.get(name, 0), len(value))
    return out


def _by_act(rules: Iterable[Rule]) -> dict[int, list[Rule]]:
    out: dict[int, list[Rule]] = {}
    for r in rules:
        for a in r.acts:
            out.setdefault(a, []).append(r)
    return out


def _by_trigger(rules: Iterable[Rule]) -> dict[str, dict]:
    out: dict[str, dict] = {"system": {}, "user": {}, "turn": {}, "start": {}}
    for r in rules:
        if r.trigger in ("turn", "start"):
            out[r.trigger].setdefault(None, []).append(r)
        else:
            for a in r.acts:
                out[r.trigger].setdefault(a, []).append(r)
    return out
