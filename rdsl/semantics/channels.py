"""The channel pass: each `channel` declaration's error rate, confidence distributions and carried acts."""

from __future__ import annotations

from rdsl.diagnostics import suggest
from rdsl.semantics.acts import match_acts
from rdsl.semantics.model import ChannelSpec
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols, unique
from rdsl.source import Span
from rdsl.syntax import ast as A

DISTRIBUTIONS = {"Beta": 2, "Uniform": 2, "Fixed": 1}  # a confidence distribution's name: its parameters
Distribution = tuple[str, tuple[float, ...]]


def check_channels(symbols: Symbols, report: Report) -> tuple[ChannelSpec, ...]:
    """The channels, in the order they are declared (a duplicate name is reported and left out)."""
    seen: dict[str, Span] = {}
    out = []
    for c in symbols.of(A.ChannelDecl):
        if unique(report, "channel", seen, c.name, c.span):
            out.append(check_channel(symbols, report, c))
    return tuple(out)


def check_channel(symbols: Symbols, report: Report, c: A.ChannelDecl) -> ChannelSpec:
    error = c.error if c.error is not None else 0.0
    if not 0.0 <= error <= 1.0:
        report.error(c.error_span, f"the error rate {error} is a probability and must lie in [0, 1]",
                     code="probability")
    right, wrong = (_distribution(report, d) for d in (c.right, c.wrong))
    carries: set[int] = set()
    for pat in c.carries:
        carries.update(match_acts(symbols, report, "user", pat, binding=False)[0])
    if error > 0 and len(carries) == 1:
        (only,) = carries
        report.warning(c.error_span, f"channel '{c.name}' carries one act only ({symbols.acts['user'][only].label}): "
                       f"its error {error:g} can never make it hear another act, so it never errs",
                       "carry the acts it may confuse with it, or write 'error 0'", code="channel-error-unused")
    return ChannelSpec(c.name, float(error), right, wrong, tuple(sorted(carries)))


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
