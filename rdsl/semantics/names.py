"""Two passes over the names a game declares: those that hide an enumeration value in expressions, and
those the utterance templates may name."""

from __future__ import annotations

from rdsl.semantics import domains as D
from rdsl.semantics.declarations import variable_decls
from rdsl.semantics.expressions import Scope
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols
from rdsl.semantics.templates import check_template, template_names
from rdsl.source import Span
from rdsl.syntax import ast as A


def check_hidden_values(symbols: Symbols, report: Report, scope: Scope) -> None:
    """A constant, variable or belief named like an enumeration value hides the value in expressions."""
    decls: list[tuple[str, Span, str]] = [(d.name, d.span, "constant") for d in symbols.of(A.ConstDecl)]
    decls += [(d.name, d.span, "table") for d in symbols.of(A.TableDecl)]
    decls += [(d.name, d.span, "parameter" if isinstance(d, A.ParamDecl) else "variable")
              for d, _ in variable_decls(symbols.items)]
    decls += [(d.name, d.span, "belief") for d in symbols.of(A.BeliefDecl)]
    for name, span, kind in decls:
        if name in scope.symbols:
            owners = sorted(d.name for d in symbols.domains.values()
                            if isinstance(d, D.EnumDomain) and name in d.values)
            owners += sorted(f.label for f in symbols.fields if isinstance(f.domain, D.EnumDomain)
                             and name in f.domain.values and f.domain.name not in owners)
            where = f" of {', '.join(owners[:3])}" if owners else ""
            report.warning(span, f"the {kind} '{name}' has the name of a value{where}: in expressions '{name}' "
                           f"means the {kind}", "rename one of them", code="hidden-value")


def check_utterances(symbols: Symbols, report: Report) -> None:
    """Each act's template names only what it may (and the robot's, nothing only the simulated user knows)."""
    names = set(symbols.consts) | set(symbols.variables) | set(symbols.predicates) | set(symbols.belief_names)
    private = {name for name, v in symbols.variables.items() if v.owner == "user"}
    for a in symbols.of(A.ActDecl):
        if a.template is None:
            continue
        params = {p.name for p in a.params if isinstance(p, A.ParamTyped)}
        for message, hint in check_template(a.template, names | params):
            report.error(a.span, message, hint, code="template")
        if a.side == "system":
            for name in sorted((template_names(a.template) & private) - params):
                report.error(a.span, f"the robot's utterance names '{name}', which only the simulated user knows",
                             code="user-only")
