"""The compile report: each form with its size and allowed acts, each network, rendered with jinja2."""

from __future__ import annotations

from pathlib import Path

from rdsl.compiler.game import CompiledGame, _atomic_write
from rdsl.compiler.summary import summary


def render_report(game: CompiledGame) -> str:
    from jinja2 import Environment, PackageLoader, StrictUndefined

    env = Environment(loader=PackageLoader("rdsl", "templates"), undefined=StrictUndefined,
                      trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True)
    env.filters["thousands"] = lambda n: f"{n:,}"
    nodes = {b.name: b.nodes for b in game.model.beliefs}
    return env.get_template("report.md.j2").render(s=summary(game), nodes=nodes)


def write_report(game: CompiledGame, directory: Path) -> Path:
    path = Path(directory) / "report.md"
    _atomic_write(path, render_report(game).encode("utf-8"))
    return path
