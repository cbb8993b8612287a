"""The abstract syntax of rdsl: frozen dataclasses, each carrying its source span.

Spans are excluded from equality so that a formatted file parses back to an
equal tree.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Generic, TypeVar

from rdsl.source import NOWHERE, Span  # below the syntax stage, for diagnostics; re-exported


def _span() -> Span:
    return field(default=NOWHERE, compare=False, repr=False)


# ---------------------------------------------------------------- domains
@dataclass(frozen=True)
class EnumDomain:
    values: tuple[str, ...]
    span: Span = _span()


@dataclass(frozen=True)
class RangeDomain:
    low: int | float
    high: int | float
    step: int | float | None = None
    span: Span = _span()


@dataclass(frozen=True)
class SeqDomain:
    element: DomainExpr
    min_length: int
    max_length: int
    span: Span = _span()


@dataclass(frozen=True)
class DomainRef:
    name: str
    span: Span = _span()


DomainExpr = EnumDomain | RangeDomain | SeqDomain | DomainRef


# ------------------------------------------------------------ declarations
@dataclass(frozen=True)
class GameDecl:
    name: str
    title: str | None
    span: Span = _span()


@dataclass(frozen=True)
class ImportDecl:
    path: str
    span: Span = _span()


@dataclass(frozen=True)
class DomainDecl:
    name: str
    domain: DomainExpr
    span: Span = _span()


@dataclass(frozen=True)
class FieldDecl:
    name: str
    domain: DomainExpr
    span: Span = _span()


@dataclass(frozen=True)
class PredicateDecl:
    name: str
    fields: tuple[FieldDecl, ...]
    single: bool  # written `predicate P = {…}`: one field, named `value`
    span: Span = _span()


# ------------------------------------------------------------ formulas
@dataclass(frozen=True)
class ArgName:
    """A value of the field's domain, or the field's own name (which binds it)."""

    name: str
    span: Span = _span()


@dataclass(frozen=True)
class ArgFree:
    span: Span = _span()


@dataclass(frozen=True)
class ArgNumber:
    value: int | float
    span: Span = _span()


LiteralArg = ArgName | ArgFree | ArgNumber


@dataclass(frozen=True)
class Literal:
    predicate: str
    args: tuple[LiteralArg, ...]
    span: Span = _span()


@dataclass(frozen=True)
class FormRef:
    name: str
    span: Span = _span()


@dataclass(frozen=True)
class And:
    parts: tuple[Formula, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Or:
    parts: tuple[Formula, ...]
    span: Span = _span()


Formula = Literal | FormRef | And | Or


@dataclass(frozen=True)
class FormDecl:
    name: str
    formula: Formula
    span: Span = _span()


@dataclass(frozen=True)
class GoalDecl:
    form: str
    span: Span = _span()


# ----------------------------------------------------------------- acts
@dataclass(frozen=True)
class ParamConst:
    value: str
    span: Span = _span()


@dataclass(frozen=True)
class ParamTyped:
    name: str
    domain: DomainRef
    span: Span = _span()


@dataclass(frozen=True)
class InvokeArg:
    """`NAME = EXPR` in an invocation: a value for the invoked game's parameter NAME."""

    name: str
    value: Expr
    span: Span = _span()


@dataclass(frozen=True)
class Invocation:
    """`invokes G(ARG, …) within N` after a system act: the act runs the sub-game G's dialogue."""

    subgame: str
    args: tuple[InvokeArg, ...]
    within: Expr | None  # None: the sub-game's own max_turns
    span: Span = _span()


@dataclass(frozen=True)
class ActDecl:
    side: str  # "system" | "user"
    name: str
    params: tuple[ParamConst | ParamTyped, ...]
    template: str | None
    span: Span = _span()
    invokes: Invocation | None = None


@dataclass(frozen=True)
class PatName:
    """A constant argument, or a variable that binds the act's argument."""

    name: str
    span: Span = _span()


@dataclass(frozen=True)
class PatAny:
    domain: DomainRef | None = None
    span: Span = _span()


@dataclass(frozen=True)
class PatTyped:
    name: str
    domain: DomainRef
    span: Span = _span()


@dataclass(frozen=True)
class PatNumber:
    """A number (`Say(5)`): the acts whose argument there is that value of a range."""

    value: int | float
    span: Span = _span()


PatternArg = PatName | PatAny | PatTyped | PatNumber


ANY_ACT = "_"  # the name of the pattern `_`: every act of its side


@dataclass(frozen=True)
class ActPattern:
    name: str  # ANY_ACT for `_`
    args: tuple[PatternArg, ...]
    span: Span = _span()


@dataclass(frozen=True)
class AllowDecl:
    forms: tuple[str, ...]
    acts: tuple[ActPattern, ...]
    span: Span = _span()
    form_spans: tuple[Span, ...] = field(default=(), compare=False, repr=False)


# ------------------------------------------------------------ expressions
@dataclass(frozen=True)
class Num:
    value: int | float
    span: Span = _span()


@dataclass(frozen=True)
class Str:
    value: str
    span: Span = _span()


@dataclass(frozen=True)
class Name:
    id: str
    span: Span = _span()


@dataclass(frozen=True)
class Call:
    func: str
    args: tuple[Expr, ...]
    span: Span = _span()


@dataclass(frozen=True)
class ListExpr:
    items: tuple[Expr, ...]
    span: Span = _span()


@dataclass(frozen=True)
class TupleExpr:
    items: tuple[Expr, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Index:
    obj: Expr
    index: Expr
    span: Span = _span()


@dataclass(frozen=True)
class Slice:
    obj: Expr
    low: Expr | None
    high: Expr | None
    span: Span = _span()


@dataclass(frozen=True)
class Attr:
    obj: Expr
    name: str
    span: Span = _span()


@dataclass(frozen=True)
class Unary:
    op: str  # "-" | "not"
    operand: Expr
    span: Span = _span()


@dataclass(frozen=True)
class Binary:
    op: str  # + - * / % == != < <= > >= in, not in, and, or
    left: Expr
    right: Expr
    span: Span = _span()


@dataclass(frozen=True)
class IfExpr:
    cond: Expr
    then: Expr
    orelse: Expr
    span: Span = _span()


Expr = Num | Str | Name | Call | ListExpr | TupleExpr | Index | Slice | Attr | Unary | Binary | IfExpr


@dataclass(frozen=True)
class ConstDecl:
    name: str
    value: Expr
    span: Span = _span()


@dataclass(frozen=True)
class TableEntry:
    key: str
    value: Expr
    span: Span = _span()


@dataclass(frozen=True)
class TableDecl:
    """`const name: Key -> Domain = {k: v, …}`: a constant value for each value of an enumeration."""

    name: str
    key: DomainRef
    domain: DomainExpr
    entries: tuple[TableEntry, ...]
    span: Span = _span()


@dataclass(frozen=True)
class VarDecl:
    name: str
    domain: DomainExpr
    init: Expr | None  # None: `var x: D` starts at the first value of D
    span: Span = _span()


@dataclass(frozen=True)
class ParamDecl:
    """`param NAME: DOMAIN = DEFAULT`: a read-only variable whose value the invoking game sets."""

    name: str
    domain: DomainExpr
    default: Expr | None  # None: the first value of the domain
    span: Span = _span()


@dataclass(frozen=True)
class OutcomeDecl:
    """`outcome NAME: DOMAIN = EXPR`: a value the game reports to its invoker when its dialogue ends."""

    name: str
    domain: DomainExpr
    value: Expr
    span: Span = _span()


@dataclass(frozen=True)
class SubgameDecl:
    """`subgame NAME = "PATH"`: a whole game file, one agent, that acts of this game invoke."""

    name: str
    path: str
    span: Span = _span()


# ------------------------------------------------------------- statements
@dataclass(frozen=True)
class Assign:
    target: str
    field: str | None
    value: Expr
    span: Span = _span()


@dataclass(frozen=True)
class If:
    cond: Expr
    then: tuple[Stmt, ...]
    orelse: tuple[Stmt, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Choice:
    probability: Expr
    body: tuple[Stmt, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Choose:
    choices: tuple[Choice, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Maybe:
    """`maybe P { … } else { … }`: a two-way `choose`, the first block with probability P."""

    probability: Expr
    then: tuple[Stmt, ...]
    orelse: tuple[Stmt, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Let:
    """`let NAME = EXPR`: a local value for the rest of the block."""

    name: str
    value: Expr
    span: Span = _span()


@dataclass(frozen=True)
class For:
    var: str
    iterable: Expr
    body: tuple[Stmt, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Say:
    act: str
    args: tuple[Expr, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Reset:
    belief: str
    span: Span = _span()


Stmt = Assign | If | Choose | Maybe | Let | For | Say | Reset


@dataclass(frozen=True)
class TriggerAct:
    side: str
    patterns: tuple[ActPattern, ...]
    span: Span = _span()


@dataclass(frozen=True)
class TriggerTurn:
    span: Span = _span()


@dataclass(frozen=True)
class TriggerStart:
    span: Span = _span()


Trigger = TriggerAct | TriggerTurn | TriggerStart


@dataclass(frozen=True)
class RuleDecl:
    trigger: Trigger
    when: Expr | None
    body: tuple[Stmt, ...]
    span: Span = _span()


# ------------------------------------------------------------ the user
@dataclass(frozen=True)
class Respond:
    patterns: tuple[ActPattern, ...]
    when: Expr | None
    body: tuple[Stmt, ...]
    span: Span = _span()


@dataclass(frozen=True)
class UserModel:
    coherence: float | None
    silence: ActPattern | None
    responses: tuple[Respond, ...]
    otherwise: tuple[Stmt, ...] | None
    on_start: tuple[Stmt, ...]
    span: Span = _span()
    coherence_span: Span = _span()
    variables: tuple[VarDecl, ...] = ()  # what only the simulated user knows
    notices: tuple[Respond, ...] = ()  # `on system ...`: what the user notes of a system act, whatever it answers
    params: tuple[ParamDecl, ...] = ()  # the simulator's side of the parameters


# ------------------------------------------------------------- channels
@dataclass(frozen=True)
class Distribution:
    name: str
    params: tuple[float, ...]
    span: Span = _span()


# a channel's rate: a number as written (a --set parameter), or an expression over the game's state
Rate = int | float | Expr


@dataclass(frozen=True)
class Confidence:
    """`confidence R right, W wrong when COND`: the distributions while COND holds."""

    right: Distribution
    wrong: Distribution
    when: Expr | None  # None only on the way to the channel's plain `right`/`wrong`
    span: Span = _span()


@dataclass(frozen=True)
class FalseAlarm:
    """`false alarm RATE [PATTERNS]`: per user turn, a spurious act the patterns match (default: what it carries)."""

    rate: Rate
    acts: tuple[ActPattern, ...]
    span: Span = _span()
    rate_span: Span = _span()


@dataclass(frozen=True)
class ConfusionTarget:
    act: ActPattern
    probability: float
    span: Span = _span()  # the probability's literal


@dataclass(frozen=True)
class Confusion:
    """`confuse PATTERN as ACT p, …`: a row of the channel's confusion matrix."""

    act: ActPattern
    targets: tuple[ConfusionTarget, ...]
    span: Span = _span()


@dataclass(frozen=True)
class ChannelDecl:
    name: str
    error: Rate | None
    right: Distribution | None
    wrong: Distribution | None
    carries: tuple[ActPattern, ...]
    span: Span = _span()
    error_span: Span = _span()
    miss: Rate | None = None
    miss_span: Span = _span()
    false_alarm: FalseAlarm | None = None
    confusions: tuple[Confusion, ...] = ()
    confidences: tuple[Confidence, ...] = ()  # the ones with `when`, in order: the first that holds is used


# -------------------------------------------------------------- beliefs
@dataclass(frozen=True)
class CptVector:
    values: tuple[float, ...]
    span: Span = _span()


@dataclass(frozen=True)
class CptRow:
    parents: tuple[str | int | float, ...]  # the parents' values: names, or numbers of a range
    values: tuple[float, ...]
    span: Span = _span()


@dataclass(frozen=True)
class CptTable:
    rows: tuple[CptRow, ...]
    span: Span = _span()


@dataclass(frozen=True)
class CptUniform:
    span: Span = _span()


@dataclass(frozen=True)
class CptCall:
    func: str
    arg: float
    span: Span = _span()


Cpt = CptVector | CptTable | CptUniform | CptCall


@dataclass(frozen=True)
class BeliefNode:
    name: str
    domain: DomainRef
    parents: tuple[str, ...]
    cpt: Cpt
    span: Span = _span()


@dataclass(frozen=True)
class Observe:
    node: str
    channel: str
    pattern: ActPattern
    span: Span = _span()
    against: Expr | None = None  # negative evidence: the recognition speaks against this value
    when: Expr | None = None  # a guard: no evidence while it is false


@dataclass(frozen=True)
class ObserveAfter:
    """`observe NODE after G: EXPR`: evidence for NODE, with confidence 1, when an invocation of G ends."""

    node: str
    subgame: str
    value: Expr
    span: Span = _span()


@dataclass(frozen=True)
class ChainDecl:
    node: str
    parent: str
    cpt: Cpt
    span: Span = _span()


@dataclass(frozen=True)
class BeliefDecl:
    name: str
    domain: DomainRef
    slots: Expr | None
    start: Expr | None
    nodes: tuple[BeliefNode, ...]
    observes: tuple[Observe, ...]
    estimate: str | None
    chains: tuple[ChainDecl, ...]
    span: Span = _span()
    estimate_span: Span = _span()
    afters: tuple[ObserveAfter, ...] = ()


# ------------------------------------------------------- reward, learning
@dataclass(frozen=True)
class RewardAct:
    side: str
    patterns: tuple[ActPattern, ...]
    value: Expr
    span: Span = _span()


@dataclass(frozen=True)
class RewardBecomes:
    """`becomes COND: VALUE`: paid at the end of the turn in which COND turns true."""

    condition: Expr
    value: Expr
    span: Span = _span()


@dataclass(frozen=True)
class RewardDecl:
    turn: Expr | None
    goal: Expr | None
    acts: tuple[RewardAct, ...]
    span: Span = _span()
    becomes: tuple[RewardBecomes, ...] = ()


@dataclass(frozen=True)
class Setting:
    name: str
    value: int | float
    decay: int | float | None
    minimum: int | float | None
    span: Span = _span()


@dataclass(frozen=True)
class LearningDecl:
    settings: tuple[Setting, ...]
    span: Span = _span()


# ----------------------------------------------- published results to compare with
@dataclass(frozen=True)
class RefCondition:
    """A condition of the experiment: `joint`, a channel, or a set of channels `{a, b}`."""

    channels: tuple[str, ...]  # ("joint",) for `joint`; one name for a channel; `{a, b}` as written
    written_as_set: bool = False
    span: Span = _span()


@dataclass(frozen=True)
class RefFigure:
    """`A - B = FIGURE`: A's last window less B's; `A: last - first = FIGURE`: A's last less its first."""

    minuend: RefCondition
    subtrahend: RefCondition | None  # None for `A: last - first`
    figure: Expr
    note: str | None
    span: Span = _span()


@dataclass(frozen=True)
class ReferenceDecl:
    """`reference NAME "SOURCE" { … }`: published figures the game's experiment is compared with."""

    name: str
    source: str
    figures: tuple[RefFigure, ...]
    span: Span = _span()


# ------------------------------------------------------------ templates
# Written once, expanded at compile time for every row of a list (rdsl/syntax/expand.py), so that
# the checker sees ordinary declarations; the formatter prints them as written.
@dataclass(frozen=True)
class ListDecl:
    """`list NAME = [ROW, …]`: the rows a template is written over, each one name or a tuple of names."""

    name: str
    rows: tuple[tuple[str, ...], ...]
    span: Span = _span()
    row_spans: tuple[Span, ...] = field(default=(), compare=False, repr=False)


@dataclass(frozen=True)
class Over:
    """`V, W in LIST [before|after|except X]`: the rows a template or a fold runs over, and the names
    that stand for a row's columns."""

    names: tuple[str, ...]
    list: str
    relation: str | None = None  # "before" | "after" | "except"
    anchor: str | None = None  # a variable of an enclosing template over the same list
    span: Span = _span()


@dataclass(frozen=True)
class Template:
    """`for OVER { … }`: the body once for every row. It holds what the place it stands in holds:
    declarations, `respond` or `on system` items of the user model, reward items, or statements."""

    over: Over
    body: tuple
    span: Span = _span()


@dataclass(frozen=True)
class TemplateIf:
    """`if V.first { … } else { … }` (`V.last`, `not …`) in a template: decided for each row."""

    var: str
    test: str  # "first" | "last"
    negated: bool
    then: tuple
    orelse: tuple
    span: Span = _span()


Part = TypeVar("Part")


@dataclass(frozen=True)
class Fold(Generic[Part]):
    """`all OVER: PART` or `any OVER: PART`: PART once per row, joined by ∧, `and` or `,` (all), or by
    ∨, `or` or `|` (any). PART is a formula, an expression or an act pattern."""

    kind: str  # "all" | "any"
    over: Over
    body: Part
    span: Span = _span()


# a formula and an act pattern as written, before rdsl.syntax.expand unrolls their folds
WrittenFormula = Formula | Fold["WrittenFormula"]
WrittenPattern = ActPattern | Fold["WrittenPattern"]


@dataclass(frozen=True)
class BaselineLine:
    """`PATTERN when COND` in a baseline: take a matching allowed act while COND holds."""

    pattern: ActPattern
    when: Expr | None
    span: Span = _span()


@dataclass(frozen=True)
class BaselineDecl:
    """`baseline NAME { LINE … }`: a hand-written policy, the first line that applies."""

    name: str
    lines: tuple[BaselineLine, ...]
    span: Span = _span()


Item = (
    GameDecl | ImportDecl | DomainDecl | PredicateDecl | FormDecl | GoalDecl | ActDecl
    | AllowDecl | ConstDecl | TableDecl | VarDecl | RuleDecl | UserModel | ChannelDecl | BeliefDecl
    | RewardDecl | LearningDecl | ReferenceDecl | ListDecl | Template | TemplateIf
    | SubgameDecl | ParamDecl | OutcomeDecl | BaselineDecl
)


@dataclass(frozen=True)
class Module:
    """One .rdl file as written, before its imports are resolved."""

    path: str
    items: tuple[Item, ...]
