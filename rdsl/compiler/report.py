"""The compile report: each form with its size and allowed acts, each network, rendered with jinja2."""

from __future__ import annotations

from pathlib import Path

from rdsl.compiler.game import CompiledGame, _atomic_write
from rdsl.compiler.summary import summary
from rdsl.diagnostics import visible

_MARKDOWN = str.maketrans({c: "\\" + c for c in "\\`*_{}[]()#+!|~"})
_HTML = str.maketrans({"&": "&amp;", "<": "&lt;", ">": "&gt;"})


def markdown_text(text: str) -> str:
    """Free text (a game's title, a warning) as one line of Markdown that shows it as written: no
    markup, no HTML, no link, no new line or heading, control characters visibly escaped. Names need
    none of this: the grammar makes them identifiers."""
    return visible(" ".join(str(text).split())).translate(_HTML).translate(_MARKDOWN)


def render_report(game: CompiledGame) -> str:
    from jinja2 import Environment, PackageLoader, StrictUndefined

    env = Environment(loader=PackageLoader("rdsl", "templates"), undefined=StrictUndefined,
                      trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True)
    env.filters["thousands"] = lambda n: f"{n:,}"
    env.filters["md"] = markdown_text
    nodes = {b.name: b.nodes for b in game.model.beliefs}
    return env.get_template("report.md.j2").render(s=summary(game), nodes=nodes)


def write_report(game: CompiledGame, directory: Path) -> Path:
    path = Path(directory) / "report.md"
    _atomic_write(path, render_report(game).encode("utf-8"))
    return path
