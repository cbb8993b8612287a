"""The `rdsl` command: a thin face over the compiler.

Imports are deferred to the command that needs them, so `rdsl --help` is fast.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2

EPILOG = """\
exit codes:
  0  success (warnings allowed)
  1  the game has an error, or a file could not be read or written
  2  the command line is wrong
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rdsl", description="Multimodal dialogue games as text: check, compile and learn their policies.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"rdsl {_version()}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    c = sub.add_parser("check", help="report diagnostics for game files", epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("files", nargs="+", metavar="FILE")
    c.add_argument("--json", action="store_true", help="print the diagnostics as one JSON object")
    c.add_argument("--max-states", type=int, default=None, metavar="N", help="relational state budget (default 10,000,000)")
    c.add_argument("--verify-networks", action="store_true", help="also run pgmpy's check_model on every network (slower)")

    k = sub.add_parser("compile", help="compile a game: summary, compiled files and a report", epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    k.add_argument("file", metavar="FILE")
    k.add_argument("-o", "--out", metavar="DIR", help="write game.json, game.npz and report.md to DIR")
    k.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    k.add_argument("--max-states", type=int, default=None, metavar="N", help="relational state budget (default 10,000,000)")
    k.add_argument("--verify-networks", action="store_true", help="also run pgmpy's check_model on every network (slower)")
    return p


def _version() -> str:
    from rdsl import __version__

    return __version__


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command is None:
        _parser().print_help()
        return EXIT_USAGE
    try:
        return {"check": cmd_check, "compile": cmd_compile}[args.command](args)
    except KeyboardInterrupt:
        print("rdsl: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_OK


def _compile(path: str, args):
    from rdsl.compiler.compile import DEFAULT_STATE_BUDGET, compile_file

    budget = args.max_states if args.max_states is not None else DEFAULT_STATE_BUDGET
    return compile_file(path, budget=budget, verify_networks=args.verify_networks)


def _print_diagnostics(diags, sources) -> None:
    from rdsl.diagnostics import render

    for d in diags:
        print(render(d, sources), file=sys.stderr)


def cmd_check(args) -> int:
    from rdsl.diagnostics import RdslError

    status, report = EXIT_OK, []
    for path in args.files:
        try:
            _, diags, program = _compile(path, args)
            sources = program.sources
        except RdslError as e:
            diags, sources, status = e.diagnostics, getattr(e, "sources", None), EXIT_ERROR
        if args.json:
            report.append({"file": path, "ok": not any(d.is_error for d in diags),
                           "diagnostics": [d.to_json() for d in diags]})
        else:
            _print_diagnostics(diags, sources)
            if not any(d.is_error for d in diags):
                n = sum(1 for d in diags if not d.is_error)
                print(f"{path}: ok" + (f" ({n} warning{'s' if n != 1 else ''})" if n else ""))
    if args.json:
        print(json.dumps({"files": report, "ok": status == EXIT_OK}, indent=2))
    return status


def cmd_compile(args) -> int:
    from rdsl.compiler.game import GameFileError
    from rdsl.compiler.summary import summary, summary_text
    from rdsl.diagnostics import RdslError

    try:
        game, diags, program = _compile(args.file, args)
    except RdslError as e:
        if args.json:
            print(json.dumps({"game": None, "ok": False, "diagnostics": [d.to_json() for d in e.diagnostics]}, indent=2))
        else:
            _print_diagnostics(e.diagnostics, getattr(e, "sources", None))
        return EXIT_ERROR
    info = summary(game)
    if args.out:
        from rdsl.compiler.report import write_report

        try:
            game.save(args.out)
            report = write_report(game, Path(args.out))
        except (OSError, GameFileError) as e:
            print(f"rdsl: cannot write {args.out}: {e}", file=sys.stderr)
            return EXIT_ERROR
        info["written"] = [str(Path(args.out) / "game.json"), str(Path(args.out) / "game.npz"), str(report)]
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        _print_diagnostics([d for d in diags if not d.is_error], program.sources)
        print(summary_text(info))
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
