"""The learning pass: the `learning { … }` settings, each within its range."""

from __future__ import annotations

from rdsl.diagnostics import suggest
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols
from rdsl.syntax import ast as A

LEARNING_SETTINGS = {
    "dialogues": (1, 10**8), "max_turns": (1, 10**6), "alpha": (0.0, 1.0), "gamma": (0.0, 1.0),
    "epsilon": (0.0, 1.0), "seed": (0, 2**63 - 1),
}
SCHEDULED_SETTINGS = ("alpha", "epsilon")
WHOLE_SETTINGS = ("dialogues", "max_turns", "seed")

Setting = tuple[float, float | None, float | None]  # value, decay, minimum


def check_learning(symbols: Symbols, report: Report) -> tuple[tuple[str, Setting], ...]:
    """Every setting, in the order first given (a duplicate is reported, and the last value kept)."""
    out: dict[str, Setting] = {}
    first: dict[str, A.Span] = {}
    for decl in symbols.of(A.LearningDecl):
        for s in decl.settings:
            if s.name not in LEARNING_SETTINGS:
                report.error(s.span, f"unknown learning setting '{s.name}'", suggest(s.name, list(LEARNING_SETTINGS))
                             or f"the settings are {', '.join(LEARNING_SETTINGS)}", code="unknown-setting")
                continue
            _setting(report, s)
            if s.name in out:
                report.error(s.span, f"duplicate learning setting '{s.name}'",
                             f"the first is at {first[s.name]}: keep one", code="duplicate")
            first.setdefault(s.name, s.span)
            out[s.name] = (s.value, s.decay, s.minimum)
    return tuple(out.items())


def _setting(report: Report, s: A.Setting) -> None:
    lo, hi = LEARNING_SETTINGS[s.name]
    for v in (s.value, s.decay, s.minimum):
        if v is not None and not lo <= v <= hi:
            kind = "a probability" if hi == 1.0 else "a count"
            report.error(s.span, f"'{s.name}' is {kind} and must lie in [{lo}, {hi}], not {v}",
                         code="probability" if hi == 1.0 else "range")
            break
    if (s.decay is not None or s.minimum is not None) and s.name not in SCHEDULED_SETTINGS:
        report.error(s.span, f"'{s.name}' takes no 'decay' or 'min'; only {' and '.join(SCHEDULED_SETTINGS)} follow "
                     "a schedule", code="setting")
    if s.name in WHOLE_SETTINGS and s.value != int(s.value):
        report.error(s.span, f"'{s.name}' is a whole number, not {s.value}", code="range")
