"""The channel pass: each `channel` declaration's rates (error, miss, false alarm), confusion rows, confidence
distributions and carried acts (docs/language.md, section 12)."""

from __future__ import annotations

from rdsl.diagnostics import suggest
from rdsl.semantics import ir as I
from rdsl.semantics.acts import match_acts, pattern_text
from rdsl.semantics.expressions import KIND_WORDS, StmtChecker
from rdsl.semantics.model import ChannelSpec
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols, unique
from rdsl.source import Span
from rdsl.syntax import ast as A

DISTRIBUTIONS = {"Beta": 2, "Uniform": 2, "Fixed": 1}  # a confidence distribution's name: its parameters
Distribution = tuple[str, tuple[float, ...]]
ROW_TOLERANCE = 1e-9  # a confusion row may sum to 1 within this


def check_channels(symbols: Symbols, report: Report, stmts: StmtChecker) -> tuple[ChannelSpec, ...]:
    """The channels, in the order they are declared (a duplicate name is reported and left out)."""
    seen: dict[str, Span] = {}
    out = []
    for c in symbols.of(A.ChannelDecl):
        if unique(report, "channel", seen, c.name, c.span):
            out.append(_Channel(symbols, report, stmts, c).check())
    return tuple(out)


class _Channel:
    """One channel's declaration, checked line by line."""

    def __init__(self, symbols: Symbols, report: Report, stmts: StmtChecker, c: A.ChannelDecl):
        self.sym, self.report, self.stmts, self.c = symbols, report, stmts, c
        self.carries: set[int] = set()

    def check(self) -> ChannelSpec:
        c = self.c
        for pat in c.carries:
            self.carries.update(self._acts(pat))
        error, error_expr = self.rate(c.error, c.error_span, "error rate")
        miss, miss_expr = self.rate(c.miss, c.miss_span, "miss rate")
        alarm, alarm_expr, alarms = self.false_alarm()
        rows = self.confusions()
        right, wrong = (_distribution(self.report, d) for d in (c.right, c.wrong))
        confidences = tuple(x for x in (self.confidence(k) for k in c.confidences) if x is not None)
        self.one_act(error, error_expr, rows)
        return ChannelSpec(c.name, error, right, wrong, tuple(sorted(self.carries)), error_expr, miss, miss_expr,
                           alarm, alarm_expr, alarms, rows, confidences)

    def _acts(self, pattern: A.ActPattern) -> list[int]:
        return match_acts(self.sym, self.report, "user", pattern, binding=False)[0]

    def _label(self, act: int) -> str:
        return self.sym.acts["user"][act].label

    # ------------------------------------------------------------ rates
    def rate(self, rate: A.Rate | None, span: Span, what: str) -> tuple[float, I.Node | None]:
        """A rate as (its number, None), or (0, its expression) when it depends on the state."""
        if rate is None:
            return 0.0, None
        if isinstance(rate, (int, float)):
            return self._constant(float(rate), span, what), None
        node = self.stmts.expr(rate, set())
        if node == I.INVALID:
            return 0.0, None
        if isinstance(node, I.Const) and node.value.__class__ in (int, float):  # a constant's name: a number
            return self._constant(float(node.value), rate.span, what), None
        drawn = next((n for n in I.walk(node) if isinstance(n, I.Draw)), None)
        if drawn is not None:
            self.report.error(drawn.span, f"a channel's {what} reads the game's state; it does not draw",
                              "draw in the user model, into a variable the rate reads", code="channel")
            return 0.0, None
        kind = self.stmts.kind(node)
        if kind is not None and kind != "num":
            self.report.error(rate.span, f"a channel's {what} needs a number (a probability), not {KIND_WORDS[kind]}",
                              code="type")
            return 0.0, None
        return 0.0, node

    def _constant(self, value: float, span: Span, what: str) -> float:
        if not 0.0 <= value <= 1.0:
            self.report.error(span, f"the {what} {value:g} is a probability and must lie in [0, 1]", code="probability")
        return value

    def false_alarm(self) -> tuple[float, I.Node | None, tuple[int, ...]]:
        fa = self.c.false_alarm
        if fa is None:
            return 0.0, None, ()
        rate, expr = self.rate(fa.rate, fa.rate_span, "false alarm rate")
        acts: set[int] = set()
        for pat in fa.acts:
            found = self._acts(pat)
            self._carried(found, pat.span, "a false alarm is an act it hears")
            acts.update(found)
        return rate, expr, tuple(sorted(acts if fa.acts else self.carries))

    def _carried(self, acts: list[int], span: Span, why: str) -> bool:
        missing = [self._label(a) for a in acts if a not in self.carries]
        if missing:
            self.report.error(span, f"channel '{self.c.name}' does not carry {', '.join(missing[:3])}"
                              f"{', …' if len(missing) > 3 else ''}: {why}", "add it to the channel's 'carries'",
                              code="channel")
        return not missing

    # ------------------------------------------------------------ confusion rows
    def confusions(self) -> tuple[tuple[int, tuple[tuple[int, float], ...]], ...]:
        """Each act's row: ((heard as, probability), …) in the order written; acts in their order."""
        rows: dict[int, tuple[tuple[int, float], ...]] = {}
        first: dict[int, Span] = {}
        for row in self.c.confusions:
            acts = self._acts(row.act)
            if not self._carried(acts, row.act.span, "a confusion row for it never applies"):
                continue
            again = [a for a in acts if a in first]
            if again:
                self.report.error(row.span, f"a second confusion row for {self._label(again[0])} on channel "
                                  f"'{self.c.name}'", f"its first row is at {first[again[0]]}", code="channel")
                continue
            targets = self._targets(row, acts)
            if targets is None:
                continue
            for a in acts:
                rows[a], first[a] = targets, row.span
        return tuple(sorted(rows.items()))

    def _one_each(self, found: list[int], acts: list[int], p: float) -> str | None:
        """The hint for a target that matches several acts: some of them, each with its probability, but neither
        the row's own act (confused with itself) nor one the channel does not carry."""
        others = [a for a in found if a not in acts and a in self.carries]
        if not others:
            return None
        return "write each act with its own probability, such as " + ", ".join(
            f"{self._label(a)} {p:g}" for a in others[:2])

    def _targets(self, row: A.Confusion, acts: list[int]) -> tuple[tuple[int, float], ...] | None:
        out: list[tuple[int, float]] = []
        for t in row.targets:
            found = self._acts(t.act)
            if not found:
                return None
            if len(found) > 1:
                self.report.error(t.act.span, f"a confusion target is one act; '{pattern_text(t.act)}' matches "
                                  f"{len(found)}", self._one_each(found, acts, t.probability), code="channel")
                return None
            (heard,) = found
            if heard in acts:
                self.report.error(t.act.span, f"{self._label(heard)} is confused with itself: a row lists the "
                                  "other acts it may be heard as (the rest of the row is hearing it right)",
                                  code="channel")
                return None
            if any(heard == h for h, _ in out):
                self.report.error(t.act.span, f"{self._label(heard)} is twice in this row", code="channel")
                return None
            if not self._carried([heard], t.act.span, "it cannot hear it"):
                return None
            if not 0.0 <= t.probability <= 1.0:
                self.report.error(t.span, f"the probability {t.probability:g} of hearing {self._label(heard)} "
                                  "must lie in [0, 1]", code="probability")
                return None
            out.append((heard, t.probability))
        total = sum(p for _, p in out)
        if total > 1.0 + ROW_TOLERANCE:
            self.report.error(row.span, f"the confusion row of {pattern_text(row.act)} sums to {total:g}: a row "
                              "sums to at most 1 (the rest is hearing it right)", code="probability")
            return None
        return tuple(out)

    # ------------------------------------------------------------ confidences and the one-act warning
    def confidence(self, k: A.Confidence) -> tuple[I.Node, Distribution, Distribution] | None:
        right, wrong = (_distribution(self.report, d) for d in (k.right, k.wrong))
        assert k.when is not None  # the parser keeps the plain one apart
        when = self.stmts.expr(k.when, set())
        if when == I.INVALID or not self.stmts.typed("a confidence's 'when'", [(when, "bool", k.when.span)]):
            return None
        if any(isinstance(n, I.Draw) for n in I.walk(when)):
            self.report.error(k.when.span, "a confidence's 'when' reads the game's state; it does not draw",
                              code="channel")
            return None
        return when, right, wrong

    def one_act(self, error: float, error_expr: I.Node | None, rows: tuple) -> None:
        """A channel whose error can never make it hear another act: a warning."""
        c = self.c
        if (error > 0 or error_expr is not None) and len(self.carries) == 1 and not rows:
            (only,) = self.carries
            shown = f"{error:g}" if error_expr is None else "(an expression)"
            self.report.warning(c.error_span, f"channel '{c.name}' carries one act only ({self._label(only)}): "
                                f"its error {shown} can never make it hear another act, so it never errs",
                                "carry the acts it may confuse with it, or write 'error 0'",
                                code="channel-error-unused")


def _distribution(report: Report, d: A.Distribution | None) -> Distribution:
    """A confidence distribution as written (reported if it is wrong); none is Fixed(1)."""
    if d is None:
        return ("Fixed", (1.0,))
    if d.name not in DISTRIBUTIONS:
        report.error(d.span, f"unknown distribution '{d.name}'",
                     suggest(d.name, list(DISTRIBUTIONS)) or f"use one of {', '.join(DISTRIBUTIONS)}",
                     code="unknown-distribution")
    elif len(d.params) != DISTRIBUTIONS[d.name]:
        report.error(d.span, f"{d.name} takes {DISTRIBUTIONS[d.name]} parameter(s), not {len(d.params)}", code="arity")
    elif d.name == "Beta" and min(d.params) <= 0:
        report.error(d.span, "Beta's shape parameters must be positive", code="range")
    elif d.name in ("Uniform", "Fixed") and not all(0.0 <= p <= 1.0 for p in d.params):
        report.error(d.span, f"{d.name}'s parameters are confidences and must lie in [0, 1]", code="probability")
    elif d.name == "Uniform" and d.params[0] > d.params[1]:
        report.error(d.span, f"Uniform({d.params[0]:g}, {d.params[1]:g}) is an empty range: its first bound "
                     "is the lower one", f"write Uniform({d.params[1]:g}, {d.params[0]:g})", code="range")
    return (d.name, d.params)
