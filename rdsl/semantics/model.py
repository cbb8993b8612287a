"""The checked model: every name resolved, every value an index or a constant.

Expressions and statements are trees of `rdsl.semantics.ir` nodes, each with its span
(docs/architecture.md, "Expression IR"); nothing is `eval`ed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rdsl.semantics.domains import Domain, EnumDomain, RangeDomain
from rdsl.semantics.ir import Node
from rdsl.syntax.ast import NOWHERE, Span

IR = Node


@dataclass(frozen=True)
class Field:
    predicate: str
    name: str
    domain: Domain

    @property
    def label(self) -> str:
        return self.predicate if self.name == "value" else f"{self.predicate}.{self.name}"


@dataclass(frozen=True)
class Predicate:
    name: str
    fields: tuple[int, ...]
    single: bool


@dataclass(frozen=True)
class Act:
    side: str
    name: str
    args: tuple[Any, ...]
    params: tuple[str | None, ...]  # the parameter name of each argument, for templates
    template: str | None

    @property
    def label(self) -> str:
        return f"{self.name}({', '.join(str(a) for a in self.args)})"


@dataclass(frozen=True)
class Form:
    name: str
    terms: tuple[tuple[tuple[int, tuple[int, ...]], ...], ...]  # DNF over fields
    bound: tuple[int, ...]
    span: Span = field(default=NOWHERE, compare=False)


@dataclass(frozen=True)
class Variable:
    name: str
    domain: Domain
    init: Any
    owner: str = "game"  # "user": declared in the user model, what only the simulated user knows
    role: str = "var"  # "var" | "param" (set when the game is invoked) | "outcome" (a sub-game's, set when it ends)


@dataclass(frozen=True)
class Table:
    """A constant table: `values[i]` belongs to the i-th value of `key`. Expressions that
    read it carry it whole in their IR ("table", ...), so the model needs no copy."""

    name: str
    key: EnumDomain
    domain: Domain
    values: tuple[Any, ...]


@dataclass(frozen=True)
class Rule:
    trigger: str  # "system" | "user" | "turn" | "start"
    acts: tuple[int, ...]  # indices into system_acts or user_acts
    binds: tuple[tuple[tuple[str, Any], ...], ...]  # per matched act: pattern variable -> value
    when: IR | None
    body: tuple[IR, ...]
    span: Span = field(default=NOWHERE, compare=False)


@dataclass(frozen=True)
class UserSpec:
    coherence: float
    silence: int | None  # user act perceived when nothing is recognised
    responses: tuple[Rule, ...]  # trigger "system"
    otherwise: tuple[IR, ...]
    on_start: tuple[IR, ...]
    notices: tuple[Rule, ...] = ()  # trigger "system": what the user notes of a system act, whatever it answers


@dataclass(frozen=True)
class ChannelSpec:
    name: str
    error: float
    right: tuple[str, tuple[float, ...]]
    wrong: tuple[str, tuple[float, ...]]
    carries: tuple[int, ...]  # user act indices
    # closer to a real recogniser (docs/language.md, section 12); each rate is a number, or an expression
    # over the game's state read at each recognition (then the number is 0 and unused)
    error_expr: IR | None = None
    miss: float = 0.0  # an act said is not heard at all on this channel
    miss_expr: IR | None = None
    false_alarm: float = 0.0  # per user turn, a spurious act is heard
    false_alarm_expr: IR | None = None
    false_alarms: tuple[int, ...] = ()  # the user acts a false alarm may be (sorted)
    confusions: tuple[tuple[int, tuple[tuple[int, float], ...]], ...] = ()  # per act with a row: ((heard as, p), …)
    confidences: tuple[tuple[IR, tuple[str, tuple[float, ...]], tuple[str, tuple[float, ...]]], ...] = ()  # when, r, w


@dataclass(frozen=True)
class ObserveSpec:
    node: str
    channel: int
    acts: tuple[int, ...]
    values: tuple[int, ...]  # for each act, the index of its argument among the node's states (0 with `against`)
    when: IR | None = None  # the guard: a recognition is no evidence while it is false
    against: IR | None = None  # a variable or field: the recognition is evidence against its value
    against_states: tuple[int, ...] = ()  # per value of `against`'s domain, its index among the node's states


@dataclass(frozen=True)
class NodeDef:
    name: str
    states: tuple[str | int | float, ...]  # names, or the numbers of a range
    parents: tuple[str, ...]
    cpt: tuple[tuple[float, ...], ...]  # rows: child state; columns: parent combinations


@dataclass(frozen=True)
class AfterSpec:
    """`observe NODE after G: EXPR`: when an invocation of sub-game `subgame` (an index into
    Model.subgames) ends, EXPR (an enumeration value, read in the root's context) is evidence on NODE with
    confidence 1; `states[i]` is the NODE state of EXPR's i-th possible value (`values[i]`)."""

    node: str
    subgame: int
    value: IR
    states: tuple[int, ...]
    values: tuple[str, ...] = ()
    span: Span = field(default=NOWHERE, compare=False)


@dataclass(frozen=True)
class BeliefSpec:
    name: str
    element: EnumDomain | RangeDomain  # a belief estimates a sequence over an enumeration or a range
    slots: int
    start: IR | None
    nodes: tuple[NodeDef, ...]
    observes: tuple[ObserveSpec, ...]
    estimate: str
    to_element: tuple[int, ...]  # estimate node state -> element value index, -1 when dropped
    chains: tuple[tuple[str, str, tuple[tuple[float, ...], ...]], ...]
    afters: tuple[AfterSpec, ...] = ()  # `observe NODE after G: EXPR`: evidence when sub-game G's dialogue ends


@dataclass(frozen=True)
class RewardSpec:
    turn: IR | None
    goal: IR | None
    acts: tuple[tuple[str, tuple[int, ...], IR], ...]
    becomes: tuple[tuple[IR, IR], ...] = ()  # (condition, value): paid when the condition turns true


@dataclass(frozen=True)
class ReferenceFigure:
    """A published figure: `minuend`'s `windows[0]` less `subtrahend`'s `windows[1]`, paired by seed.

    Conditions are named canonically: "joint" for every channel, otherwise the channels' names in
    the order the game declares them, joined by "," (rdsl.semantics.references.condition_name)."""

    minuend: str
    subtrahend: str
    windows: tuple[str, str]  # ("last", "last") for `A - B`; ("last", "first") for `A: last - first`
    figure: float
    note: str | None = None
    span: Span = field(default=NOWHERE, compare=False)


@dataclass(frozen=True)
class Reference:
    """`reference NAME "SOURCE" { … }`: what a game's experiment is compared with. It takes no part in
    learning: the program, the kernel and the hashes leave it out (docs/language.md, section 19)."""

    name: str
    source: str
    figures: tuple[ReferenceFigure, ...]
    span: Span = field(default=NOWHERE, compare=False)


@dataclass(frozen=True)
class Model:
    name: str
    title: str
    domains: tuple[Domain, ...]
    fields: tuple[Field, ...]
    predicates: tuple[Predicate, ...]
    forms: tuple[Form, ...]
    goal: int | None
    system_acts: tuple[Act, ...]
    user_acts: tuple[Act, ...]
    allowed: tuple[tuple[int, ...], ...]  # per form: system act indices
    consts: tuple[tuple[str, Any], ...]
    variables: tuple[Variable, ...]
    rules: tuple[Rule, ...]
    user: UserSpec
    channels: tuple[ChannelSpec, ...]
    beliefs: tuple[BeliefSpec, ...]
    reward: RewardSpec
    learning: tuple[tuple[str, tuple[float, float | None, float | None]], ...]
    act_spans: tuple[Span, ...] = field(default=(), compare=False)  # system acts, for warnings
    goal_span: Span = field(default=NOWHERE, compare=False)
    references: tuple[Reference, ...] = ()  # published results to compare the experiment with
    outcomes: tuple[OutcomeSpec, ...] = ()  # `outcome NAME: DOMAIN = EXPR`: what the game reports when it ends
    subgames: tuple[SubgameSpec, ...] = ()  # the games it invokes (docs/design/hierarchy.md), in declaration order
    invocations: tuple[InvocationSpec | None, ...] = ()  # per system act; () when no act invokes
    baselines: tuple[BaselineSpec, ...] = ()  # hand-written policies (`baseline NAME { … }`)


@dataclass(frozen=True)
class OutcomeSpec:
    """`outcome NAME: DOMAIN = EXPR`: evaluated in the game's final context when its dialogue ends, in
    declaration order; the game that invokes it reads it as `G.NAME`."""

    name: str
    domain: Domain
    value: IR
    span: Span = field(default=NOWHERE, compare=False)


@dataclass(frozen=True)
class SubgameSpec:
    """`subgame NAME = "FILE"`: a whole game this one invokes, compiled as if alone."""

    name: str
    path: str  # as the diagnostics name it
    game: str  # its game's name
    source_hash: str
    max_turns: int
    span: Span = field(default=NOWHERE, compare=False)


@dataclass(frozen=True)
class InvocationSpec:
    """What a system act invokes: sub-game `subgame` (an index into Model.subgames) with `args`
    (parameter name, value in the invoker's context, in written order) and at most `limit` turns;
    `binds` are the act's typed parameters (as a rule's pattern binds them), which the args may read."""

    subgame: int
    args: tuple[tuple[str, IR], ...]
    binds: tuple[tuple[str, Any], ...]
    limit: int
    span: Span = field(default=NOWHERE, compare=False)


@dataclass(frozen=True)
class BaselineSpec:
    """`baseline NAME { PATTERN [when COND] … }`: per line, the system acts its pattern matches and its guard."""

    name: str
    lines: tuple[tuple[tuple[int, ...], IR | None], ...]
    span: Span = field(default=NOWHERE, compare=False)
