"""Where things are in the text: `Span`, and `Sources`, the text of every file read.

The lowest layer with `rdsl/errors.py`: it imports nothing from rdsl, so that diagnostics
(`rdsl/diagnostics.py`), which every stage shares, can point into the text without importing the
syntax stage. `rdsl.syntax.ast` and `rdsl.diagnostics` re-export these names.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Span:
    file: str
    line: int
    column: int
    end_line: int
    end_column: int
    # on what a template's expansion made (rdsl/syntax/expand.py): which instance, e.g. "in the template
    # instance S = Time, expanded from line 30"; diagnostics at the span say it
    instance: str = field(default="", compare=False, repr=False)

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.column}"


NOWHERE = Span("<none>", 0, 0, 0, 0)


@dataclass
class Sources:
    """The text of every file read, so diagnostics can quote their line."""

    texts: dict[str, str] = field(default_factory=dict)
    _lines: dict = field(default_factory=dict, repr=False, compare=False)  # file -> (its text, its lines)

    def line(self, file: str, number: int) -> str | None:
        text = self.texts.get(file)
        if text is None or number < 1:
            return None
        cached = self._lines.get(file)
        if cached is None or cached[0] is not text:  # split once per text: a file may have thousands of diagnostics
            cached = self._lines[file] = (text, text.splitlines())
        lines = cached[1]
        return lines[number - 1] if number <= len(lines) else None
