"""`reference` declarations: the published figures a game's experiment is compared with.

A figure compares two conditions of `rdsl experiment` (joint beliefs, a channel alone, or a set of
channels), each named as the game can have it, on their last windows (`A - B`), or one condition's
last window with its first (`A: last - first`). The checker resolves each condition to its canonical
name (`condition_name`), so that `{gesture, speech}` and `{speech, gesture}` are one condition, and
`joint` is every channel. Nothing here reaches the program: references never change what is learned.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from rdsl.diagnostics import suggest
from rdsl.semantics.expressions import eval_const
from rdsl.semantics.model import ChannelSpec, Reference, ReferenceFigure
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols
from rdsl.syntax import ast as A

JOINT = "joint"
BETWEEN, WITHIN = ("last", "last"), ("last", "first")


def condition_name(chosen: set[str] | frozenset[str], channels: tuple[str, ...]) -> str:
    """The canonical name of a set of channels: "joint" for all of them, else their names in the
    order the game declares them, joined by "," (what `rdsl experiment --conditions` accepts)."""
    if set(chosen) == set(channels):
        return JOINT
    return ",".join(c for c in channels if c in chosen)


def pair_text(f: ReferenceFigure) -> str:
    """A figure's pair as the game writes it: `A - B` or `A: last - first`."""
    if f.windows == WITHIN:
        return f"{f.minuend}: last - first"
    return f"{f.minuend} - {f.subtrahend}"


class _References:
    def __init__(self, report: Report, consts: Mapping[str, Any], channels: tuple[str, ...]):
        self.report = report
        self.consts = consts
        self.channels = channels

    def error(self, span: A.Span, message: str, hint: str | None = None, *, code: str) -> None:
        self.report.error(span, message, hint, code=code)

    def all(self, decls: list[A.ReferenceDecl]) -> tuple[Reference, ...]:
        out: list[Reference] = []
        seen: dict[str, A.Span] = {}
        for d in decls:
            if d.name in seen:
                self.error(d.span, f"duplicate reference '{d.name}'", f"first declared at {seen[d.name]}",
                           code="duplicate")
                continue
            seen[d.name] = d.span
            out.append(Reference(d.name, d.source, self.figures(d), d.span))
        return tuple(out)

    def figures(self, d: A.ReferenceDecl) -> tuple[ReferenceFigure, ...]:
        out: list[ReferenceFigure] = []
        given: dict[tuple[str, str, tuple[str, str]], A.Span] = {}
        for f in d.figures:
            a = self.condition(f.minuend)
            b = a if f.subtrahend is None else self.condition(f.subtrahend)
            value = self.figure(f.figure)
            if a is None or b is None or value is None:
                continue
            windows = WITHIN if f.subtrahend is None else BETWEEN
            figure = ReferenceFigure(a, b, windows, value, f.note, f.span)
            if windows == BETWEEN and a == b:
                self.error(f.span, f"'{_written(f)}' compares a condition with itself",
                           f"in this game both are '{a}'", code="reference-pair")
                continue
            if self._seen(given, figure, f, d.name):
                continue
            out.append(figure)
        return tuple(out)

    def _seen(self, given: dict, figure: ReferenceFigure, f: A.RefFigure, name: str) -> bool:
        """Whether the block gave this pair already (or, between two conditions, the reversed pair)."""
        key = (figure.minuend, figure.subtrahend, figure.windows)
        reverse = (figure.subtrahend, figure.minuend, figure.windows)
        same = f" ('{pair_text(figure)}' in this game)" if pair_text(figure) != _written(f) else ""
        if key in given:
            hint = f"first given at {given[key][1]}{same}; a reference gives one figure per pair"
        elif reverse in given and figure.windows == BETWEEN:
            hint = f"'{given[reverse][0]}' at {given[reverse][1]} is the same pair reversed: its figure, negated"
        else:
            given[key] = (_written(f), figure.span)
            return False
        self.error(figure.span, f"duplicate pair '{_written(f)}' in reference '{name}'", hint, code="duplicate")
        return True

    def condition(self, c: A.RefCondition) -> str | None:
        """The canonical name of a condition the game can have, or None after an error."""
        known = (JOINT, *self.channels)
        if not c.written_as_set:
            name = c.channels[0]
            if name == JOINT or name in self.channels:
                return condition_name(set(self.channels) if name == JOINT else {name}, self.channels)
            self.error(c.span, f"unknown condition '{name}'", suggest(name, known) or self._conditions(),
                       code="unknown-condition")
            return None
        chosen: set[str] = set()
        for name in c.channels:
            if name == JOINT:
                self.error(c.span, "'joint' is every channel: it is a condition of its own, not one of a set",
                           f"write 'joint', or a set of channels: {self._conditions()}", code="unknown-condition")
                return None
            if name not in self.channels:
                self.error(c.span, f"unknown channel '{name}' in the condition {_side(c)}",
                           suggest(name, self.channels) or self._conditions(), code="unknown-condition")
                return None
            if name in chosen:
                self.error(c.span, f"channel '{name}' is twice in the condition {_side(c)}",
                           code="unknown-condition")
                return None
            chosen.add(name)
        return condition_name(chosen, self.channels)

    def _conditions(self) -> str:
        if not self.channels:
            return "the game has no channels: its only condition is 'joint'"
        sets = ", or a set of them such as {" + ", ".join(self.channels[:2]) + "}" if len(self.channels) > 2 else ""
        listed = ", ".join(self.channels)
        return f"the game's conditions are 'joint' (every channel) and each of its channels ({listed}){sets}"

    def figure(self, e: A.Expr) -> float | None:
        """The figure's value: a finite number, from literals and the game's constants."""
        try:
            v: Any = eval_const(e, self.consts)
        except ValueError as err:
            self.error(e.span, f"a figure must be a finite number: {err}", code="reference-figure")
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            hint = None
            if isinstance(e, A.Name) and e.id not in self.consts:
                hint = suggest(e.id, self.consts) or f"the game has no constant '{e.id}'"
            self.error(e.span, f"a figure must be a finite number, not {_shown(v)}", hint, code="reference-figure")
            return None
        try:
            value = float(v)
        except OverflowError:
            value = math.inf
        if not math.isfinite(value):
            self.error(e.span, "a figure must be a finite number: this one is too large for a float",
                       code="reference-figure")
            return None
        return value


def _side(c: A.RefCondition) -> str:
    return "{" + ", ".join(c.channels) + "}" if c.written_as_set else c.channels[0]


def _written(f: A.RefFigure) -> str:
    """A figure's pair as it is written (`{touch, speech} - touch`), where `pair_text` gives it canonically."""
    if f.subtrahend is None:
        return f"{_side(f.minuend)}: last - first"
    return f"{_side(f.minuend)} - {_side(f.subtrahend)}"


def _shown(v: Any) -> str:
    if isinstance(v, str):
        return f"'{v}'"
    if isinstance(v, tuple):
        return "a sequence"
    return repr(v)


def check_references(symbols: Symbols, report: Report, channels: tuple[ChannelSpec, ...]) -> tuple[Reference, ...]:
    """The game's `reference` declarations, checked against its channels and constants."""
    return _References(report, symbols.consts, tuple(c.name for c in channels)).all(symbols.of(A.ReferenceDecl))
