"""The lowered program: one immutable object that says everything a turn does, built once.

`lower(model, space)` turns the checked model into tables indexed the way the runtime
reads them: the rules and user responses that answer each act, in the order they run;
each channel's confusions; the reward items of each act; the form index; the learning
settings. Expressions stay `rdsl.semantics.ir` nodes, with their spans. Both backends
execute this object: the interpreter (`rdsl.runtime.evaluate`) as closures, the compiled
backend (`rdsl.runtime.native`) as generated code. It is plain data, saved with the
compiled game as tagged JSON: it is not a pickle.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rdsl.compiler.statespace import StateSpace
from rdsl.semantics import ir as I
from rdsl.semantics import model as M
from rdsl.semantics.ir import Block, Node
from rdsl.semantics.work import DEFAULT_MAX_TURNS
from rdsl.syntax.ast import NOWHERE, Span


@dataclass(frozen=True)
class Handler:
    """One rule or user response: the acts it answers (an act may occur more than once, from
    several patterns), the values its patterns bind for each, its guard and its body."""

    acts: tuple[int, ...]
    binds: tuple[tuple[tuple[str, Any], ...], ...]  # per entry of `acts`: pattern variable -> value
    when: Node | None
    body: Block
    span: Span = field(default=NOWHERE, compare=False)


@dataclass(frozen=True)
class Rules:
    """The game's rules, in declaration order, by what triggers them."""

    on_system: tuple[Handler, ...]
    on_user: tuple[Handler, ...]
    on_turn: tuple[Handler, ...]  # at the end of every turn
    on_start: tuple[Handler, ...]  # at the start of a dialogue (their guards are not read)


@dataclass(frozen=True)
class User:
    """The simulated user: with probability `coherence` the first response whose guard holds
    answers (else `otherwise`); otherwise one user act uniformly."""

    coherence: float
    silence: int | None  # the user act perceived when nothing is recognised
    responses: tuple[Handler, ...]  # tried in order: the first that answers the act and whose guard holds
    otherwise: Block
    on_start: Block
    notices: tuple[Handler, ...] = ()  # what the user notes of a system act before it answers, always


@dataclass(frozen=True)
class Distribution:
    """A confidence distribution: `Beta(a, b)`, `Uniform(lo, hi)` or `Fixed(c)`."""

    kind: str
    params: tuple[float, ...]


PERFECT = Distribution("Fixed", (1.0,))


@dataclass(frozen=True)
class ConfidenceWhen:
    """`confidence R right, W wrong when COND`: the channel's distributions while COND holds."""

    when: Node
    right: Distribution
    wrong: Distribution


@dataclass(frozen=True)
class Channel:
    name: str
    error: float
    right: Distribution  # the confidence of a right recognition
    wrong: Distribution  # the confidence of a wrong one
    carries: tuple[int, ...]  # user act indices
    confusions: tuple[tuple[int, ...], ...]  # per user act: what it may be misheard as (empty when not carried)
    # a rate that is an expression is read at each recognition; the number beside it is then 0 and unused
    error_expr: Node | None = None
    miss: float = 0.0  # the probability that an act said is not heard at all
    miss_expr: Node | None = None
    false_alarm: float = 0.0  # per user turn, the probability that a spurious act is heard
    false_alarm_expr: Node | None = None
    false_alarms: tuple[int, ...] = ()  # what a false alarm may be, drawn uniformly
    rows: tuple[tuple[tuple[int, float], ...], ...] = ()  # per user act: its confusion row, empty for none
    confidences: tuple[ConfidenceWhen, ...] = ()  # tried in order before `right`/`wrong`

    def plain(self, act: int) -> bool:
        """Whether recognising `act` is what it was before misses, confusion rows and state-dependent
        rates: a constant error, never a miss, one pair of confidence distributions."""
        return self.error_expr is None and self.miss == 0 and self.miss_expr is None and not self.confidences \
            and not (self.rows and self.rows[act])

    @property
    def alarms(self) -> bool:
        """Whether the channel may hear a spurious act."""
        return bool(self.false_alarms) and (self.false_alarm > 0 or self.false_alarm_expr is not None)


@dataclass(frozen=True)
class Becomes:
    """A reward paid when `condition` turns true."""

    condition: Node
    value: Node


@dataclass(frozen=True)
class ActReward:
    """`value` paid for each occurrence of an act in `acts` (system or user acts, by `side`)."""

    side: str
    acts: tuple[int, ...]
    value: Node


@dataclass(frozen=True)
class Reward:
    turn: Node | None
    goal: Node | None
    acts: tuple[ActReward, ...]  # in declaration order: an act's amounts are added in this order
    becomes: tuple[Becomes, ...]


@dataclass(frozen=True)
class FormIndex:
    """How the current form and state id are found: the most specific form that holds, tried
    in `order`; it depends only on the `constrained` fields. A form's state id is its offset
    plus its bound fields' value indices times their `weights`."""

    constrained: tuple[int, ...]
    terms: tuple[tuple[tuple[tuple[int, tuple[int, ...]], ...], ...], ...]  # per form: DNF of (field, values)
    order: tuple[int, ...]
    offsets: tuple[int, ...]
    weights: tuple[tuple[tuple[int, int], ...], ...]  # per form: (field, weight)
    goal: int | None


@dataclass(frozen=True)
class Setting:
    name: str
    value: float
    decay: float | None
    minimum: float | None


@dataclass(frozen=True)
class Invocation:
    """A system act that invokes a sub-game: `subgame` indexes CompiledGame.children (and Model.subgames);
    `args` are (parameter name, value in the invoker's context) in written order, evaluated with `binds`
    (the act's typed parameters); the child's dialogue runs at most `limit` turns."""

    subgame: int
    args: tuple[tuple[str, Node], ...]
    binds: tuple[tuple[str, Any], ...]
    limit: int


@dataclass(frozen=True)
class Baseline:
    """A hand-written policy: per line, the system acts it matches and its guard (None: always)."""

    name: str
    lines: tuple[tuple[tuple[int, ...], Node | None], ...]


@dataclass(frozen=True)
class Program:
    fields: tuple[M.Field, ...]
    variables: tuple[M.Variable, ...]
    domains: tuple[Any, ...]
    system_acts: tuple[M.Act, ...]
    user_acts: tuple[M.Act, ...]
    rules: Rules
    user: User
    channels: tuple[Channel, ...]
    beliefs: tuple[M.BeliefSpec, ...]
    reward: Reward
    forms: FormIndex
    learning: tuple[Setting, ...]
    max_turns: int
    invocations: tuple[Invocation | None, ...] = ()  # per system act; () when no act invokes a sub-game
    baselines: tuple[Baseline, ...] = ()
    params: tuple[str, ...] = ()  # the game's own parameters (read-only variables set when it is invoked), in order
    outcomes: tuple[tuple[str, Node], ...] = ()  # (name, value) of its declared outcomes, evaluated when it ends

    def setting(self, name: str, default: float | None = None) -> float | None:
        return next((s.value for s in self.learning if s.name == name), default)


def lower(model: M.Model, space: StateSpace) -> Program:
    """The program of a checked model whose state space is `space`."""
    learning = tuple(Setting(name, value, decay, minimum) for name, (value, decay, minimum) in model.learning)
    max_turns = next((int(s.value) for s in learning if s.name == "max_turns"), DEFAULT_MAX_TURNS)
    return Program(
        fields=model.fields, variables=model.variables, domains=model.domains,
        system_acts=model.system_acts, user_acts=model.user_acts,
        rules=Rules(*(_handlers(model.rules, trigger) for trigger in ("system", "user", "turn", "start"))),
        user=User(model.user.coherence, model.user.silence, _handlers(model.user.responses, "system"),
                  model.user.otherwise, model.user.on_start, _handlers(model.user.notices, "system")),
        channels=tuple(_channel(model, ch) for ch in model.channels),
        beliefs=model.beliefs,
        reward=Reward(model.reward.turn, model.reward.goal,
                      tuple(ActReward(side, acts, value) for side, acts, value in model.reward.acts),
                      tuple(Becomes(c, v) for c, v in model.reward.becomes)),
        forms=_form_index(model, space),
        learning=learning,
        max_turns=max_turns,
        invocations=tuple(None if v is None else Invocation(v.subgame, v.args, v.binds, v.limit)
                          for v in model.invocations),
        baselines=tuple(Baseline(b.name, b.lines) for b in model.baselines),
        params=tuple(v.name for v in model.variables if v.role == "param"),
        outcomes=tuple((o.name, o.value) for o in model.outcomes),
    )


def reads_user_variables(program: Program) -> bool:
    """Whether the reward reads what only the simulated user knows: then it is unknown in a live dialogue."""
    private = {v.name for v in program.variables if v.owner == "user"}
    r = program.reward
    roots = [r.turn, r.goal, *(a.value for a in r.acts), *(b.condition for b in r.becomes),
             *(b.value for b in r.becomes)]
    return any(isinstance(n, I.Var) and n.name in private for root in roots if root is not None for n in I.walk(root))


def _handlers(rules: tuple[M.Rule, ...], trigger: str) -> tuple[Handler, ...]:
    return tuple(Handler(r.acts, r.binds, r.when, r.body, r.span) for r in rules if r.trigger == trigger)


def _channel(model: M.Model, ch: M.ChannelSpec) -> Channel:
    """A carried act may be misheard as another act of the same name (`Tell(red)` as `Tell(blue)`),
    or, when it has no such sibling, as any other act the channel carries."""
    acts = model.user_acts
    confusions: list[tuple[int, ...]] = [() for _ in acts]
    for u in ch.carries:
        same = tuple(v for v in ch.carries if v != u and acts[v].name == acts[u].name)
        confusions[u] = same or tuple(v for v in ch.carries if v != u)
    rows: list[tuple[tuple[int, float], ...]] = [() for _ in acts]
    for u, row in ch.confusions:
        rows[u] = row
    return Channel(ch.name, ch.error, Distribution(*ch.right), Distribution(*ch.wrong), ch.carries, tuple(confusions),
                   ch.error_expr, ch.miss, ch.miss_expr, ch.false_alarm, ch.false_alarm_expr, ch.false_alarms,
                   tuple(rows) if ch.confusions else (),
                   tuple(ConfidenceWhen(w, Distribution(*r), Distribution(*x)) for w, r, x in ch.confidences))


def _form_index(model: M.Model, space: StateSpace) -> FormIndex:
    sizes = [f.domain.size for f in model.fields]
    weights = []
    for form in model.forms:
        row, w = [], 1
        for f in reversed(form.bound):
            row.append((f, w))
            w *= sizes[f]
        weights.append(tuple(reversed(row)))
    return FormIndex(
        constrained=tuple(sorted({f for form in model.forms for term in form.terms for f, _ in term})),
        terms=tuple(tuple(tuple((f, tuple(sorted(v))) for f, v in term) for term in form.terms)
                    for form in model.forms),
        order=tuple(int(i) for i in space.order),
        offsets=tuple(int(x) for x in space.offsets),
        weights=tuple(weights),
        goal=model.goal,
    )
