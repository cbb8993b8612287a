"""What the commands that run a game share: compiling the game a command names (its diagnostics
printed), the progress bar, the check of a channel flag and the note before the compiled backend runs.

`rdsl/cli.py` and the runtime's own commands (`rdsl sweep`, `rdsl evaluate`, `rdsl fit`) use them, so
that the runtime never imports the CLI above it (tests/test_layers.py). Heavier imports wait for a call.
"""

from __future__ import annotations

import contextlib
import sys


def compile_game(path: str, args):
    """`compile_file` of `path` with a command's --max-states, --verify-networks, --unbind and --import-path."""
    from rdsl.compiler.compile import DEFAULT_STATE_BUDGET, compile_file

    budget = getattr(args, "max_states", None)
    budget = budget if budget is not None else DEFAULT_STATE_BUDGET
    return compile_file(path, budget=budget, verify_networks=getattr(args, "verify_networks", False),
                        unbind=tuple(getattr(args, "unbind", ()) or ()),
                        import_path=tuple(getattr(args, "import_path", ()) or ()))


def game_of(args):
    """The compiled game of a runtime command, or None after printing its diagnostics."""
    from rdsl.diagnostics import RdslError

    try:
        game, _diags, program = compile_game(args.file, args)
    except RdslError as e:
        print_diagnostics(e.diagnostics, getattr(e, "sources", None))
        return None
    args._sources = program.sources  # a run-time error quotes the line it happened at
    return game


def print_diagnostics(diags, sources) -> None:
    from rdsl.diagnostics import render

    for d in diags:
        print(render(d, sources), file=sys.stderr)


def progress(total: int, label: str, enabled: bool):
    """A rich progress bar on a terminal; a no-op elsewhere."""
    if not enabled or not sys.stderr.isatty():
        return contextlib.nullcontext(lambda n=1: None)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    @contextlib.contextmanager
    def bar():
        with Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                      transient=True) as shown:
            task = shown.add_task(label, total=total)
            yield lambda n=1: shown.advance(task, n)
    return bar()


def channels_ok(game, spec: str, flag: str = "--channels") -> bool:
    """Whether `spec` names channels of the game; if not, says why after `rdsl: FLAG: `."""
    from rdsl.runtime.env import parse_channels

    try:
        parse_channels(game, spec)
        return True
    except ValueError as e:
        print(f"rdsl: {flag}: {e}", file=sys.stderr)
        return False


def prepare_backend(game, backend: str, quiet: bool = False) -> None:
    """Before a run on the compiled backend: say once why the interpreter runs instead, or that the
    game is being compiled (the first time only; the kernel is cached)."""
    if backend != "compiled":
        return
    from rdsl.runtime.native import hierarchy_kernel_for, kernel_for

    # a game with sub-games: the kernel that trains the hierarchy (its flat agent runs on the interpreter)
    kernel, why = hierarchy_kernel_for(game) if getattr(game, "children", ()) else kernel_for(game)
    if kernel is None:
        print(f"rdsl: note: {why}; running the interpreter", file=sys.stderr)
        return
    if not kernel.cached:
        if not quiet and sys.stderr.isatty():  # a note for a person waiting, as the progress bar is
            print(f"rdsl: compiling {game.name} for the compiled backend (once: the kernel is cached in "
                  f"{kernel.folder})", file=sys.stderr)
        kernel.warm()


INSTEAD = "train, simulate, experiment, evaluate or play it, or give a sub-game's own file"


def hierarchy_refusal(game, what: str, instead: str = INSTEAD) -> str | None:
    """Why `what` does not take `game` yet, when the game invokes sub-games (docs/design/hierarchy.md, R9: sweep,
    fit, serve, a live Session and --set refuse a hierarchy until a follow-up issue); None for a single game."""
    if not getattr(game, "children", ()):
        return None
    names = ", ".join(s.name for s in game.model.subgames)
    return f"{what} does not take a game with sub-games yet ({game.name} invokes {names}); {instead}"
