"""Constant tables: `const t: Key -> Domain = {k: v, …}`, one constant per value of an enumeration.

Expressions that read a table (`t[k]`, in expressions.py) carry it whole in their IR,
so the model keeps no copy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from rdsl.diagnostics import suggest
from rdsl.semantics import domains as D
from rdsl.semantics.expressions import eval_const, show_value
from rdsl.semantics.model import Table
from rdsl.syntax import ast as A

if TYPE_CHECKING:
    from rdsl.semantics.check import Checker


def check_table(c: "Checker", t: A.TableDecl) -> Table | None:
    """A value of `t.domain` for every value of the key enumeration, each exactly once;
    None (with the errors reported) otherwise."""
    key = c._resolve_named(t.key.name, t.key.span)
    dom = c.domain(t.domain, t.name if not isinstance(t.domain, A.DomainRef) else t.domain.name)
    if key is None or dom is None:
        return None
    if not isinstance(key, D.EnumDomain):
        kind = {"range": "range", "seq": "sequence"}.get(key.kind, key.kind)
        c.error(t.key.span, f"a table's keys are the values of an enumeration; '{t.key.name}' is a {kind} domain",
                code="table")
        return None
    variables = {v.name for v in c._items(A.VarDecl)}
    values: dict[str, Any] = {}
    ok = True
    for e in t.entries:
        v = _entry(c, t, e, key, dom, values, variables)
        if v is None:
            ok = False
        else:
            values[e.key] = v
    if not ok:
        return None
    missing = [k for k in key.values if k not in values]
    if missing:
        c.error(t.span, f"the table '{t.name}' has no entry for {', '.join(repr(k) for k in missing[:4])}"
                + (f" and {len(missing) - 4} more" if len(missing) > 4 else ""),
                f"every value of {key.name} needs one", code="table")
        return None
    return Table(t.name, key, dom, tuple(values[k] for k in key.values))


def _entry(c: "Checker", t: A.TableDecl, e: A.TableEntry, key: D.EnumDomain, dom: D.Domain,
           seen: dict[str, Any], variables: set[str]) -> Any:
    """One entry's value, or None after reporting what is wrong with it."""
    if e.key not in key.values:
        hint = suggest(e.key, key.values) or f"the values are {', '.join(key.values)}"
        c.error(e.span, f"'{e.key}' is not a value of {key.name}", hint, code="unknown-value")
        return None
    if e.key in seen:
        c.error(e.span, f"'{e.key}' has two entries in the table '{t.name}'", code="duplicate")
        return None
    if isinstance(e.value, A.Name) and e.value.id in variables and not dom.contains(e.value.id):
        c.error(e.value.span, f"a table's entries are constants; '{e.value.id}' is a variable", code="const")
        return None
    try:
        v = eval_const(e.value, c.consts)
    except ValueError as err:
        c.error(e.value.span, str(err), code="const")
        return None
    v = tuple(v) if isinstance(v, list) else v
    if not dom.contains(v):
        hint = f"the values are {', '.join(dom.values)}" if isinstance(dom, D.EnumDomain) else None
        c.error(e.value.span, f"{show_value(v)} is outside the domain of the table '{t.name}'", hint, code="out-of-domain")
        return None
    return v
