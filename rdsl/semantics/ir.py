"""The expression IR: what the checker lowers expressions and statements to.

Each construct is its own frozen dataclass, read by field name, never by position,
and each carries the span of the source text it came from, so that the runtime can
say where a failing expression is written. Spans take no part in equality: two
programs that differ only in layout are the same program. `op` names the construct
for the backends' per-type dispatch (`e_<op>`, `s_<op>`). docs/architecture.md,
"Expression IR", lists them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

from rdsl.syntax.ast import NOWHERE, Span


@dataclass(frozen=True, slots=True)
class Node:
    op: ClassVar[str] = "node"
    span: Span = field(default=NOWHERE, compare=False, repr=False, kw_only=True)


# ------------------------------------------------------------ expressions
@dataclass(frozen=True, slots=True)
class Const(Node):
    """A number, string, truth value or tuple known when the game is checked."""
    op: ClassVar[str] = "const"
    value: Any


@dataclass(frozen=True, slots=True)
class Sym(Node):
    """An enumeration value."""
    op: ClassVar[str] = "sym"
    name: str


@dataclass(frozen=True, slots=True)
class Var(Node):
    op: ClassVar[str] = "var"
    name: str


@dataclass(frozen=True, slots=True)
class Local(Node):
    """A pattern variable or a `for` variable."""
    op: ClassVar[str] = "local"
    name: str


@dataclass(frozen=True, slots=True)
class FieldValue(Node):
    """Predicate field `field` (an index into the model's fields), decoded."""
    op: ClassVar[str] = "field"
    field: int


@dataclass(frozen=True, slots=True)
class BeliefEstimate(Node):
    op: ClassVar[str] = "belief"
    belief: str


@dataclass(frozen=True, slots=True)
class BeliefScore(Node):
    """`belief(name)`: how sure the belief is of its estimate."""
    op: ClassVar[str] = "belief_score"
    belief: str


@dataclass(frozen=True, slots=True)
class Draw(Node):
    """`draw(D)`: a value of domain D, uniformly."""
    op: ClassVar[str] = "draw"
    domain: str


@dataclass(frozen=True, slots=True)
class Confidence(Node):
    """`confidence()`: the confidence of the user act being perceived."""
    op: ClassVar[str] = "confidence"


@dataclass(frozen=True, slots=True)
class Call(Node):
    """`len`, `min`, `max` or `abs`."""
    op: ClassVar[str] = "call"
    fn: str
    args: tuple[Node, ...]


@dataclass(frozen=True, slots=True)
class Binary(Node):
    """Arithmetic, comparison, `and`/`or` (short-circuit), `in`/`not in`."""
    op: ClassVar[str] = "bin"
    operator: str
    left: Node
    right: Node


@dataclass(frozen=True, slots=True)
class Not(Node):
    op: ClassVar[str] = "not"
    operand: Node


@dataclass(frozen=True, slots=True)
class Neg(Node):
    op: ClassVar[str] = "neg"
    operand: Node


@dataclass(frozen=True, slots=True)
class Cond(Node):
    """`if cond then then else orelse`."""
    op: ClassVar[str] = "if"
    cond: Node
    then: Node
    orelse: Node


@dataclass(frozen=True, slots=True)
class Index(Node):
    op: ClassVar[str] = "index"
    obj: Node
    index: Node


@dataclass(frozen=True, slots=True)
class Slice(Node):
    """`obj[low:high]`; either bound may be None."""
    op: ClassVar[str] = "slice"
    obj: Node
    low: Node | None
    high: Node | None


@dataclass(frozen=True, slots=True)
class ListOf(Node):
    op: ClassVar[str] = "list"
    items: tuple[Node, ...]


@dataclass(frozen=True, slots=True)
class TupleOf(Node):
    op: ClassVar[str] = "tuple"
    items: tuple[Node, ...]


@dataclass(frozen=True, slots=True)
class TableEntry(Node):
    """`table[key]`: the table travels whole, keys in their domain's order."""
    op: ClassVar[str] = "table"
    table: str
    keys: tuple[str, ...]
    values: tuple[Any, ...]
    key: Node


@dataclass(frozen=True, slots=True)
class Invalid(Node):
    """What an expression that was already reported lowers to: later checks ignore it, so one
    mistake gives one diagnostic. It never reaches the runtime (the check fails)."""
    op: ClassVar[str] = "invalid"


# ------------------------------------------------------------ statements
@dataclass(frozen=True, slots=True)
class AssignVar(Node):
    op: ClassVar[str] = "assign_var"
    name: str
    value: Node


@dataclass(frozen=True, slots=True)
class AssignFields(Node):
    """One field, or several from a tuple (`Pair := (a, b)`)."""
    op: ClassVar[str] = "assign_fields"
    fields: tuple[int, ...]
    value: Node


@dataclass(frozen=True, slots=True)
class IfStmt(Node):
    op: ClassVar[str] = "if"
    cond: Node
    then: tuple[Node, ...]
    orelse: tuple[Node, ...]


@dataclass(frozen=True, slots=True)
class Choice(Node):
    op: ClassVar[str] = "choice"
    probability: Node
    body: tuple[Node, ...]


@dataclass(frozen=True, slots=True)
class Choose(Node):
    op: ClassVar[str] = "choose"
    choices: tuple[Choice, ...]


@dataclass(frozen=True, slots=True)
class Let(Node):
    """`let NAME = VALUE`, and the statements after it in its block, which see NAME."""
    op: ClassVar[str] = "let"
    var: str
    value: Node
    body: tuple[Node, ...]


@dataclass(frozen=True, slots=True)
class For(Node):
    op: ClassVar[str] = "for"
    var: str
    iterable: Node
    body: tuple[Node, ...]


@dataclass(frozen=True, slots=True)
class Say(Node):
    """The simulated user performs the user act `act(args...)`."""
    op: ClassVar[str] = "say"
    act: str
    args: tuple[Node, ...]


@dataclass(frozen=True, slots=True)
class Reset(Node):
    op: ClassVar[str] = "reset"
    belief: str


INVALID = Invalid()
Block = tuple[Node, ...]

NODE_TYPES: tuple[type, ...] = (
    Const, Sym, Var, Local, FieldValue, BeliefEstimate, BeliefScore, Draw, Confidence, Call, Binary, Not, Neg,
    Cond, Index, Slice, ListOf, TupleOf, TableEntry, AssignVar, AssignFields, IfStmt, Choice, Choose, Let, For, Say,
    Reset,
)


def children(node: Any) -> Iterator[Node]:
    """The nodes directly inside `node` (or inside a block, or a tuple of blocks)."""
    if isinstance(node, Node):
        values: Any = (getattr(node, f.name) for f in dataclasses.fields(node) if f.name != "span")
    elif isinstance(node, tuple):
        values = node
    else:
        return
    for v in values:
        if isinstance(v, Node):
            yield v
        elif isinstance(v, tuple):
            yield from children(v)


def walk(node: Any) -> Iterator[Node]:
    """Every node in `node`, itself first, depth first."""
    stack = [node]
    while stack:
        x = stack.pop()
        if isinstance(x, Node):
            yield x
        stack.extend(reversed(list(children(x))))
