"""Where the semantic passes put what they find: one sink of diagnostics, each with its code."""

from __future__ import annotations

from rdsl.diagnostics import Diagnostic, DiagnosticCode, RdslError
from rdsl.source import Span


class Report:
    """The diagnostics of one check, in the order the passes find them."""

    def __init__(self) -> None:
        self.diagnostics: list[Diagnostic] = []

    def error(self, span: Span, message: str, hint: str | None = None, *, code: DiagnosticCode | str) -> None:
        self.diagnostics.append(Diagnostic("error", message, span, hint, code))

    def warning(self, span: Span, message: str, hint: str | None = None, *, code: DiagnosticCode | str) -> None:
        self.diagnostics.append(Diagnostic("warning", message, span, hint, code))

    @property
    def has_errors(self) -> bool:
        return any(d.is_error for d in self.diagnostics)

    def raise_errors(self) -> None:
        """Stop the check with every diagnostic so far, if any of them is an error."""
        if self.has_errors:
            raise RdslError(self.diagnostics)
