"""Constant tables: `const t: Key -> Domain = {k: v, …}`, one constant per value of an enumeration.

Expressions that read a table (`t[k]`, in expressions.py) carry it whole in their IR,
so the model keeps no copy.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from typing import Any

from rdsl.diagnostics import suggest
from rdsl.semantics import domains as D
from rdsl.semantics.expressions import eval_const, param_hint, show_value
from rdsl.semantics.model import Table
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Domains
from rdsl.syntax import ast as A


def check_table(report: Report, domains: Domains, consts: Mapping[str, Any], variables: Collection[str],
                t: A.TableDecl, params: Collection[str] = ()) -> Table | None:
    """A value of `t.domain` for every value of the key enumeration, each exactly once;
    None (with the errors reported) otherwise. `variables` are the names the game declares as variables
    (and parameters); `params` are its parameters."""
    key = domains.named(report, t.key.name, t.key.span)
    dom = domains.lower(report, t.domain, t.name if not isinstance(t.domain, A.DomainRef) else t.domain.name)
    if key is None or dom is None:
        return None
    if not isinstance(key, D.EnumDomain):
        kind = {"range": "range", "seq": "sequence"}.get(key.kind, key.kind)
        report.error(t.key.span, f"a table's keys are the values of an enumeration; '{t.key.name}' is a {kind} "
                     "domain", code="table")
        return None
    values: dict[str, Any] = {}
    ok = True
    for e in t.entries:
        v = _entry(report, consts, t, e, key, dom, values, variables, params)
        if v is None:
            ok = False
        else:
            values[e.key] = v
    if not ok:
        return None
    missing = [k for k in key.values if k not in values]
    if missing:
        report.error(t.span, f"the table '{t.name}' has no entry for {', '.join(repr(k) for k in missing[:4])}"
                     + (f" and {len(missing) - 4} more" if len(missing) > 4 else ""),
                     f"every value of {key.name} needs one", code="table")
        return None
    return Table(t.name, key, dom, tuple(values[k] for k in key.values))


def _entry(report: Report, consts: Mapping[str, Any], t: A.TableDecl, e: A.TableEntry, key: D.EnumDomain,
           dom: D.Domain, seen: dict[str, Any], variables: Collection[str], params: Collection[str] = ()) -> Any:
    """One entry's value, or None after reporting what is wrong with it."""
    if e.key not in key.values:
        hint = suggest(e.key, key.values) or f"the values are {', '.join(key.values)}"
        report.error(e.span, f"'{e.key}' is not a value of {key.name}", hint, code="unknown-value")
        return None
    if e.key in seen:
        report.error(e.span, f"'{e.key}' has two entries in the table '{t.name}'", code="duplicate")
        return None
    if isinstance(e.value, A.Name) and e.value.id in variables and not dom.contains(e.value.id):
        kind = "parameter" if e.value.id in params else "variable"
        report.error(e.value.span, f"a table's entries are constants; '{e.value.id}' is a {kind}",
                     param_hint(e.value.id, "write its value") if kind == "parameter" else None, code="const")
        return None
    try:
        v = eval_const(e.value, consts)
    except ValueError as err:
        report.error(e.value.span, str(err), code="const")
        return None
    v = tuple(v) if isinstance(v, list) else v
    if not dom.contains(v):
        values = f"the values are {', '.join(dom.values)}" if isinstance(dom, D.EnumDomain) else None
        report.error(e.value.span, f"{show_value(v)} is outside the domain of the table '{t.name}'", values,
                     code="out-of-domain")
        return None
    return v
