"""Whether a game's goal can ever hold: a sound over-approximation, which never calls a reachable goal
unreachable.

The analysis is independent-attribute and flow-insensitive. Each predicate field starts at its first value
(index 0), and can take every value that any statement anywhere may assign to it: the rules of every trigger,
and the user model's responses, `otherwise`, `on start` and notices. Guards (`when`, `if`, the order of the
statements) are ignored, so no fixpoint is needed. A constant assigned gives its index, a conditional the
union of its branches, a tuple each field its own component, and anything else every value of the field's
domain. The goal may hold when some term of its form has, for every literal, an allowed value the field can
take.

`goal_problem` is for the checks of sub-games (a sub-game that can never reach its goal never returns); a
standalone game is not checked with it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

from rdsl.semantics import ir as I
from rdsl.semantics.domains import Domain, DomainError
from rdsl.semantics.model import Model

# the value indices a field may hold; None for every value of its domain (a sequence domain may have 10**12)
Values = frozenset[int] | None


def goal_problem(model: Model) -> str | None:
    """Why the goal can never hold, naming the first field that misses in the goal form's first term
    ("no rule sets Done to yes"); "it has no goal" for a game without one; None when it may be reached."""
    if model.goal is None:
        return "it has no goal"
    reach = reachable_values(model)
    misses = [_missing(term, reach) for term in model.forms[model.goal].terms]
    if not misses or None in misses:  # (a form always has a term; without one, nothing is claimed)
        return None
    first = misses[0]
    assert first is not None
    field, allowed = first
    f = model.fields[field]
    return f"no rule sets {f.label} to {_values_text([f.domain.value(i) for i in allowed])}"


def reachable_values(model: Model) -> list[Values]:
    """Per field of the model, the indices of the values it may ever hold (None: any value of its domain)."""
    reach: list[Values] = [frozenset({0}) for _ in model.fields]
    domains = [f.domain for f in model.fields]
    for node in _statements(model):
        if isinstance(node, I.AssignFields):
            assigned = _assigned(node.value, tuple(domains[i] for i in node.fields))
            for i, values in zip(node.fields, assigned):
                reach[i] = _union(reach[i], values)
    return reach


def _missing(term: tuple[tuple[int, tuple[int, ...]], ...], reach: list[Values]) -> tuple[int, tuple[int, ...]] | None:
    """The first literal (field, allowed values) of a goal term that no reachable value satisfies, or None."""
    for field, allowed in term:
        values = reach[field]
        if values is not None and values.isdisjoint(allowed):
            return field, allowed
    return None


def _statements(model: Model) -> Iterator[I.Node]:
    """Every node of every statement block that runs in a dialogue."""
    user = model.user
    blocks: list[tuple[I.Node, ...]] = [rule.body for rule in model.rules]
    blocks += [rule.body for rule in (*user.responses, *user.notices)]
    blocks += [user.otherwise, user.on_start]
    for block in blocks:
        yield from I.walk(block)


# ------------------------------------------------------------ the values an assignment may give


def _assigned(value: I.Node, domains: tuple[Domain, ...]) -> tuple[Values, ...]:
    """Per assigned field (of `domains`), the indices `value` may give it."""
    rule = _BY_TYPE.get(type(value))
    return rule(value, domains) if rule is not None else _top(domains)


def _top(domains: tuple[Domain, ...]) -> tuple[Values, ...]:
    return (None,) * len(domains)


def _index(domain: Domain, value: object) -> Values:
    try:
        return frozenset({domain.index(value)})
    except DomainError:  # refused by the checker already; assume nothing
        return None


def _constant(node: I.Node, domains: tuple[Domain, ...]) -> tuple[Values, ...]:
    value = node.value if isinstance(node, I.Const) else node.name if isinstance(node, I.Sym) else None
    if len(domains) == 1:
        return (_index(domains[0], value),)
    if isinstance(value, (tuple, list)) and len(value) == len(domains):
        return tuple(_index(d, v) for d, v in zip(domains, value))
    return _top(domains)


def _conditional(node: I.Node, domains: tuple[Domain, ...]) -> tuple[Values, ...]:
    assert isinstance(node, I.Cond)
    then, orelse = _assigned(node.then, domains), _assigned(node.orelse, domains)
    return tuple(_union(a, b) for a, b in zip(then, orelse))


def _components(node: I.Node, domains: tuple[Domain, ...]) -> tuple[Values, ...]:
    """`P := (a, b)`: each field from its own component."""
    assert isinstance(node, (I.TupleOf, I.ListOf))
    if len(domains) == 1 or len(node.items) != len(domains):
        return _top(domains)  # a whole sequence for one field
    return tuple(_assigned(item, (d,))[0] for item, d in zip(node.items, domains))


_BY_TYPE: dict[type, Callable[[I.Node, tuple[Domain, ...]], tuple[Values, ...]]] = {
    I.Const: _constant,
    I.Sym: _constant,
    I.Cond: _conditional,
    I.TupleOf: _components,
    I.ListOf: _components,
}


def _union(a: Values, b: Values) -> Values:
    return None if a is None or b is None else a | b


def _values_text(values: list[object]) -> str:
    """'yes', 'a or b', 'a, b or c'; a long list shortened."""
    words = [str(v) for v in values[:5]]
    if len(values) > 5:
        return ", ".join(words) + f" or one of {len(values) - 5} more"
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " or " + words[-1]
