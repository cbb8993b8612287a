"""Diagnostics: what is wrong with a game file, where, and how to fix it.

Every user mistake becomes a `Diagnostic` rendered as
`FILE:LINE:COL: error: MESSAGE`, the source line and a caret, never a traceback.
"""

from __future__ import annotations

import difflib
import enum
from collections.abc import Iterable
from dataclasses import dataclass

from rdsl.errors import RdslUserError
from rdsl.source import NOWHERE, Sources, Span  # Sources: re-exported


class DiagnosticCode(enum.StrEnum):
    """The kind of a diagnostic: its `code` in `rdsl check --json`, `rdsl compile --json` and the language
    server. A call site may give the plain string (`code="limit"`): `Diagnostic` turns it into its member,
    and refuses a code that is none (a bug in rdsl, not the user's). docs/architecture.md says what each
    means; tests/test_diagnostics.py checks that the fixtures of tests/bad/ give each."""

    # reading the files
    IO = "io"
    ENCODING = "encoding"
    LIMIT = "limit"
    SYNTAX = "syntax"
    IMPORT_MISSING = "import-missing"
    IMPORT_REFUSED = "import-refused"
    IMPORT_CYCLE = "import-cycle"
    TEMPLATE = "template"
    SUBGAME_CYCLE = "subgame-cycle"
    # names
    DUPLICATE = "duplicate"
    UNKNOWN_NAME = "unknown-name"
    UNKNOWN_ACT = "unknown-act"
    UNKNOWN_CHANNEL = "unknown-channel"
    UNKNOWN_CONDITION = "unknown-condition"
    UNKNOWN_DISTRIBUTION = "unknown-distribution"
    UNKNOWN_DOMAIN = "unknown-domain"
    UNKNOWN_FIELD = "unknown-field"
    UNKNOWN_FORM = "unknown-form"
    UNKNOWN_FUNCTION = "unknown-function"
    UNKNOWN_NODE = "unknown-node"
    UNKNOWN_PREDICATE = "unknown-predicate"
    UNKNOWN_SETTING = "unknown-setting"
    UNKNOWN_VALUE = "unknown-value"
    UNKNOWN_SUBGAME = "unknown-subgame"
    UNKNOWN_PARAMETER = "unknown-parameter"
    UNKNOWN_OUTCOME = "unknown-outcome"
    SUBGAME_GOAL = "subgame-goal"
    SUBGAME_UNUSED = "subgame-unused"
    HIDDEN_VALUE = "hidden-value"
    LET = "let"
    CYCLE = "cycle"
    # values and types
    TYPE = "type"
    ARITY = "arity"
    DOMAIN = "domain"
    RANGE = "range"
    OUT_OF_DOMAIN = "out-of-domain"
    PROBABILITY = "probability"
    CONST = "const"
    TABLE = "table"
    SETTING = "setting"
    # statements and the user model
    ASSIGN = "assign"
    SAY = "say"
    SILENCE = "silence"
    USER_ONLY = "user-only"
    UNUSED_BINDING = "unused-binding"
    SHADOWED = "shadowed"
    # beliefs and channels
    BELIEF = "belief"
    CPT_SHAPE = "cpt-shape"
    CPT_SUM = "cpt-sum"
    NETWORK = "network"
    NETWORK_CYCLE = "network-cycle"
    CHANNEL = "channel"
    CHANNEL_ERROR_UNUSED = "channel-error-unused"
    # forms and the state space
    UNSATISFIABLE = "unsatisfiable"
    AMBIGUOUS = "ambiguous"
    NO_ACT = "no-act"
    ACT_UNUSED = "act-unused"
    STATE_BUDGET = "state-budget"
    STATE_SPACE = "state-space"
    UNBIND = "unbind"
    # references
    REFERENCE_FIGURE = "reference-figure"
    REFERENCE_PAIR = "reference-pair"
    # outside the checker
    RUNTIME = "runtime"
    INTERNAL = "internal"


@dataclass(frozen=True)
class Diagnostic:
    severity: str  # "error" | "warning"
    message: str
    span: Span = NOWHERE
    hint: str | None = None
    code: DiagnosticCode | str = ""  # required in effect: "" is no code, and is refused

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "code", DiagnosticCode(self.code))
        except ValueError:
            raise ValueError(f"a diagnostic's code must be a DiagnosticCode, not {self.code!r} "
                             f"(for {self.message!r})") from None
        # a span a template's expansion made names its instance (rdsl/syntax/expand.py): every message says it
        note = getattr(self.span, "instance", "")
        if note and not self.message.endswith(f"({note})"):
            object.__setattr__(self, "message", f"{self.message} ({note})")

    @property
    def is_error(self) -> bool:
        return self.severity == "error"

    def to_json(self) -> dict:
        return {
            "severity": self.severity,
            "code": str(self.code),
            "message": self.message,
            "file": self.span.file,
            "line": self.span.line,
            "column": self.span.column,
            "hint": self.hint,
        }


class RdslError(RdslUserError):
    """Raised with the diagnostics that stopped a stage; at least one is an error."""

    def __init__(self, diagnostics: Iterable[Diagnostic]):
        self.diagnostics = list(diagnostics)
        first = next((d for d in self.diagnostics if d.is_error), None)
        super().__init__(f"{first.span}: {first.message}" if first else "rdsl error")


def visible(text: str) -> str:
    """`text` with every character a terminal would act on written as its escape (\\x1b, \\n, \\u202e):
    a title or an utterance can neither clear nor retitle the terminal it is printed to."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] if c in "\n\t\r" or ord(c) < 0x100 else f"\\u{ord(c):04x}"
                   for c in text)


def suggest(name: str, candidates: Iterable[str]) -> str | None:
    """A `did you mean` hint for a misspelt name."""
    close = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return f"did you mean '{close[0]}'?" if close else None


def render(diag: Diagnostic, sources: Sources | None = None) -> str:
    s = diag.span
    where = f"{s.file}:{s.line}:{s.column}: " if s.line else (f"{s.file}: " if s.file != NOWHERE.file else "")
    out = [f"{where}{diag.severity}: {diag.message}"]
    src = sources.line(s.file, s.line) if sources else None
    if src is not None:
        src = "".join(c if c.isprintable() else " " for c in src)  # control characters would drive the terminal
        width = s.end_column - s.column if s.end_line == s.line and s.end_column > s.column else 1
        width = max(1, min(width, len(src) - s.column + 1)) if len(src) >= s.column else 1
        src, column, width = _window(src, s.column, width)
        out.append(f"    {src}")
        out.append("    " + " " * (column - 1) + "^" * width)
    if diag.hint:
        out.append(f"    hint: {diag.hint}")
    return "\n".join(out)


SHOWN_WIDTH = 160  # a quoted line is cut to this many characters around its column


def _window(line: str, column: int, width: int) -> tuple[str, int, int]:
    """At most SHOWN_WIDTH characters of `line` around `column` (1-based), marked … where cut: a file
    that is one enormous line is not echoed whole (it may not even be a game)."""
    if len(line) <= SHOWN_WIDTH:
        return line, column, width
    start = max(0, min(column - 1 - SHOWN_WIDTH // 3, len(line) - SHOWN_WIDTH))
    piece = line[start:start + SHOWN_WIDTH]
    lead = "…" if start > 0 else ""
    tail = "…" if start + SHOWN_WIDTH < len(line) else ""
    column = column - start + len(lead)
    return lead + piece + tail, column, max(1, min(width, SHOWN_WIDTH - (column - len(lead)) + 1))


def render_all(diags: Iterable[Diagnostic], sources: Sources | None = None) -> str:
    return "\n".join(render(d, sources) for d in diags)
