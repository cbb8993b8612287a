"""The symbol table: what the declaration passes resolve, frozen before any other pass reads it.

`Symbols` is built once by `rdsl.semantics.declarations.declare` and never changed: its mappings are
read-only views (`MappingProxyType`, `Domains`) and its sequences tuples. Every later pass takes it as
an argument, with the products of the passes before it that it needs (docs/architecture.md, section 2).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, TypeVar

from rdsl.diagnostics import suggest
from rdsl.semantics import domains as D
from rdsl.semantics.interface import SubgameInterface
from rdsl.semantics.model import Act, Field, Predicate, Table, Variable
from rdsl.semantics.report import Report
from rdsl.source import Span
from rdsl.syntax import ast as A

__all__ = ["Domains", "Symbols", "frozen", "lower_domain", "unique"]

T = TypeVar("T")
K = TypeVar("K")
Resolve = Callable[[str, Span], "D.Domain | None"]


def frozen(d: Mapping[K, T]) -> Mapping[K, T]:
    """A read-only copy of a mapping, in its order."""
    return MappingProxyType(dict(d))


def unique(report: Report, kind_name: str, seen: dict[str, Span], name: str, span: Span) -> bool:
    """Whether `name` is new in `seen` (then recorded there); a duplicate is reported."""
    if name in seen:
        report.error(span, f"duplicate {kind_name} '{name}'", f"first defined at {seen[name]}", code="duplicate")
        return False
    seen[name] = span
    return True


@dataclass(frozen=True)
class Domains(Mapping[str, D.Domain]):
    """The named domains that resolved, in the order they did, and the names of every declared one
    (one whose declaration failed was reported already: naming it again reports nothing)."""

    resolved: Mapping[str, D.Domain]
    declared: tuple[str, ...]  # in the order of their declarations

    def __getitem__(self, name: str) -> D.Domain:
        return self.resolved[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.resolved)

    def __len__(self) -> int:
        return len(self.resolved)

    def named(self, report: Report, name: str, span: Span) -> D.Domain | None:
        """The domain a name refers to, or None (reported, if nothing has reported it yet)."""
        if name in self.resolved:
            return self.resolved[name]
        if name not in self.declared:
            report.error(span, f"unknown domain '{name}'", suggest(name, self.declared), code="unknown-domain")
        return None

    def lower(self, report: Report, expr: A.DomainExpr, name: str) -> D.Domain | None:
        """A domain as written where one may stand: a name, or one written in place (called `name`)."""
        return lower_domain(report, expr, name, lambda n, s: self.named(report, n, s))


@dataclass(frozen=True)
class Symbols:
    """Every declaration resolved: the input of the passes that check how the game uses them."""

    items: tuple[A.Item, ...]  # the program's declarations, in order
    path: str  # the program's file
    domains: Domains
    fields: tuple[Field, ...]
    predicates: Mapping[str, Predicate]
    consts: Mapping[str, Any]  # only those whose value could be computed
    tables: Mapping[str, Table | None]  # None: the table has an error, already reported
    variables: Mapping[str, Variable]
    acts: Mapping[str, tuple[Act, ...]]  # "system" and "user": every act expanded over its parameters
    act_spans: Mapping[str, tuple[Span, ...]]  # per side, the declaration of each act
    belief_names: tuple[str, ...]  # the beliefs whose names are free, in order
    # the sub-games declared and loaded, in declaration order (their outcomes are in `variables`, as "G.x")
    subgames: Mapping[str, SubgameInterface] = field(default_factory=lambda: MappingProxyType({}))

    def of(self, kind: type[T]) -> list[T]:
        """The declarations of one kind, in order."""
        return [i for i in self.items if isinstance(i, kind)]


def lower_domain(report: Report, expr: A.DomainExpr, name: str, resolve: Resolve) -> D.Domain | None:
    """A domain expression as a domain, or None after reporting what is wrong with it."""
    if isinstance(expr, A.DomainRef):
        return resolve(expr.name, expr.span)
    if isinstance(expr, A.EnumDomain):
        return _enum(report, expr, name)
    if isinstance(expr, A.RangeDomain):
        return _range(report, expr, name)
    if isinstance(expr, A.SeqDomain):
        return _sequence(report, expr, name, resolve)
    raise AssertionError(expr)


def _enum(report: Report, expr: A.EnumDomain, name: str) -> D.Domain | None:
    seen: set[str] = set()
    for v in expr.values:
        if v in seen:
            report.error(expr.span, f"value '{v}' appears twice in the domain", code="duplicate")
        seen.add(v)
    if len(expr.values) > D.MAX_ENUM_VALUES:
        report.error(expr.span, f"an enumeration of {len(expr.values)} values exceeds the limit of "
                     f"{D.MAX_ENUM_VALUES}", code="limit")
        return None
    return D.EnumDomain(name, tuple(dict.fromkeys(expr.values)))


def _range(report: Report, expr: A.RangeDomain, name: str) -> D.Domain | None:
    step = expr.step if expr.step is not None else 1
    if step <= 0:
        report.error(expr.span, "a range's step must be positive", code="range")
        return None
    if expr.high < expr.low:
        report.error(expr.span, f"an empty range: {expr.low} is above {expr.high}", code="range")
        return None
    try:
        k = (expr.high - expr.low) / step
        whole = abs(k - round(k)) <= 1e-9
    except (OverflowError, ValueError):  # bounds beyond a float
        report.error(expr.span, f"the range {expr.low} .. {expr.high} is too large", code="limit")
        return None
    if not whole:
        report.error(expr.span, f"the step {step} does not divide {expr.low} .. {expr.high}", code="range")
        return None
    if k + 1 > D.MAX_ENUM_VALUES * 100:
        report.error(expr.span, f"a range of {int(k) + 1} values exceeds the limit of {D.MAX_ENUM_VALUES * 100}",
                     code="limit")
        return None
    return D.RangeDomain(name, expr.low, expr.high, step)


def _sequence(report: Report, expr: A.SeqDomain, name: str, resolve: Resolve) -> D.Domain | None:
    element = lower_domain(report, expr.element, f"{name}.element", resolve)
    if element is None:
        return None
    if isinstance(element, D.SeqDomain):
        report.error(expr.span, "a sequence of sequences is not supported", code="domain")
        return None
    if expr.min_length > expr.max_length:
        report.error(expr.span, f"sequence lengths {expr.min_length}..{expr.max_length} are empty", code="range")
        return None
    if expr.max_length > 64 or element.size ** expr.max_length > D.MAX_DOMAIN_SIZE:
        report.error(expr.span, f"sequences of up to {expr.max_length} over {element.size} values exceed the "
                     f"domain limit of {D.MAX_DOMAIN_SIZE:.0e}", code="limit")
        return None
    return D.SeqDomain(name, element, expr.min_length, expr.max_length)
