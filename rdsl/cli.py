"""The `rdsl` command: a thin face over the compiler.

Imports are deferred to the command that needs them, so `rdsl --help` is fast.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

from rdsl.runtime.command import channels_ok as _check_channels  # cheap: their own imports wait for a call
from rdsl.runtime.command import compile_game as _compile
from rdsl.runtime.command import game_of as _game
from rdsl.runtime.command import prepare_backend as _prepare_backend
from rdsl.runtime.command import print_diagnostics as _print_diagnostics
from rdsl.runtime.command import progress as _bar

EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2

SET_EPILOG = """\
numbers a --set may name (each game lists its own: rdsl compile FILE --json, "parameters"):
  channel.NAME.error                 a channel's error rate, e.g. channel.speech.error=0.4
  channel.NAME.confidence.right      its confidence when right, e.g. channel.gesture.confidence.right=Beta(3,2)
  channel.NAME.confidence.wrong      its confidence when wrong
  channel.NAME.miss                  its miss rate; channel.NAME.false_alarm, its false alarm rate
  channel.NAME.confuse.N.K           target K of its N-th confuse row
  channel.NAME.confidence.N.right    its N-th 'confidence ... when' (.wrong too)
  user.coherence                     the simulated user's coherence
  user.choose.N.K                    branch K of the user model's N-th choose
  NAME or const.NAME                 a constant
  several values (0.1,0.2,0.3) give a table over them; several --set give every combination

"""

EPILOG = """\
exit codes:
  0    success (warnings allowed)
  1    the game has an error, or a file could not be read or written
  2    the command line is wrong
  130  interrupted (Ctrl-C); 143 terminated (SIGTERM): rdsl train leaves a checkpoint to --resume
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
    _compile_flags(c)

    k = sub.add_parser("compile", help="compile a game: summary, compiled files and a report", epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    k.add_argument("file", metavar="FILE")
    k.add_argument("-o", "--out", type=_name, metavar="DIR", help="write game.json, game.npz and report.md to DIR")
    k.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    _compile_flags(k)

    t = sub.add_parser("train", help="learn a policy by simulated dialogues", epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    t.add_argument("file", metavar="FILE")
    _learning_flags(t)
    t.add_argument("--seed", type=_seed_value, default=None,
                   help="the one seed every random draw flows from (default: the game's learning seed, else 0)")
    t.add_argument("--channels", type=_name, default="joint", metavar="C",
                   help="channels that feed the beliefs: joint (all), or names such as speech or speech,gesture")
    t.add_argument("--window", type=_window, default=None, metavar="W",
                   help="dialogues in the first and last windows (default 1000)")
    t.add_argument("--out", type=_name, metavar="DIR", help="write policy.npz, curve.csv and summary.json to DIR")
    t.add_argument("--json", action="store_true", help="print the summary as one JSON object (no progress bar)")
    t.add_argument("--resume", metavar="DIR", help="continue the interrupted run whose checkpoint is in DIR "
                   "(its settings, seed and channels; outputs go to --out or DIR)")
    t.add_argument("--mode", choices=("hsmq", "flat", "fixed"), default="hsmq",
                   help="a game that invokes sub-games: an agent per game (hsmq, the default), one agent over "
                   "every game's states (flat), or the root's baseline while the sub-games learn (fixed)")
    t.add_argument("--baseline", type=_name, default=None, metavar="NAME",
                   help="with --mode fixed: the root's baseline to follow (default: its first)")
    _backend_flag(t)

    s = sub.add_parser("simulate", help="print simulated dialogues in the style of the paper's Table 2", epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("file", metavar="FILE")
    s.add_argument("--policy", metavar="P",
                   help="a policy.npz from rdsl train (default: random among the allowed acts)")
    s.add_argument("--seed", type=_seed_value, default=None, help="default: the game's learning seed, else 0")
    s.add_argument("-n", type=_count, default=1, metavar="N", help="number of dialogues (default 1)")
    s.add_argument("--channels", type=_name, default="joint", metavar="C")
    s.add_argument("--max-turns", type=_turns, default=None, metavar="N")
    s.add_argument("--unbind", action="append", default=[], metavar="FIELD")
    s.add_argument("--json", action="store_true",
                   help="print the dialogues as log records, one JSON object per line (docs/serve.md, \"Logs\")")
    s.add_argument("--log", type=_name, metavar="DIR",
                   help="write each dialogue's log to DIR/<n>.jsonl (the same records)")
    _backend_flag(s, "dialogues printed turn by turn always run on the interpreter, which gives the same dialogues")

    e = sub.add_parser("experiment",
                       help="the paper's Section 4.3: joint, speech-only and gesture-only beliefs over seeds",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    e.add_argument("file", metavar="FILE")
    _learning_flags(e)
    e.add_argument("--seeds", type=_seeds, default=10, metavar="N",
                   help="seeds 0..N-1 for every condition (default 10)")
    e.add_argument("--window", type=_window, default=1000, metavar="W",
                   help="dialogues in the first and last windows (default 1000; one over half the dialogues "
                        "is warned of)")
    e.add_argument("--conditions", default=None, metavar="C,…",
                   help="comma-separated channel conditions (default: joint, then each of the game's channels "
                        "alone when it has more than one; for a game with sub-games: joint, each of the root's "
                        "channels alone, flat and fixed, and a sub-game's name is a source of the root's beliefs)")
    e.add_argument("--baseline", type=_name, default=None, metavar="NAME",
                   help="the root's baseline that the condition fixed runs (default: the first it declares)")
    e.add_argument("--max-states", type=_states, default=None, metavar="N",
                   help="relational state budget of each game and of the flat agent, which is not run over it "
                        "(default 10,000,000)")
    e.add_argument("--jobs", type=_jobs, default=None, metavar="N",
                   help="parallel processes (default: the number of cores)")
    e.add_argument("--out", type=_name, metavar="DIR", default=None,
                   help="write results.json, results.csv and learning_curves.png (default out/experiment)")
    e.add_argument("--json", action="store_true", help="print the results as one JSON object (no progress bar)")
    _backend_flag(e)
    f = sub.add_parser("fmt", help="print game files in canonical form (or check or rewrite them)", epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    f.add_argument("files", nargs="+", metavar="FILE")
    mode = f.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true",
                      help="change nothing: name each file that is not in canonical form, print a unified diff of "
                           "what --write would change, and exit 1 if any")
    mode.add_argument("--write", action="store_true", help="rewrite the files that are not in canonical form, in place")
    f.add_argument("--json", action="store_true",
                   help='print {"files": [{"file", "canonical", "written", "error"}], "ok"} instead of the text')
    # -- faces for the ecosystem: each implemented in its own module, imported only when run
    pl = sub.add_parser("play", help="play a game yourself as the user, against a policy", epilog=EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    pl.add_argument("file", metavar="FILE")
    pl.add_argument("--policy", metavar="P",
                    help="a policy.npz from rdsl train (default: random among the allowed acts)")
    pl.add_argument("--noise", action="store_true", help="pass your acts through the game's simulated channels")
    pl.add_argument("--trace", action="store_true",
                    help="after each turn: state, belief, allowed acts with values, why this form")
    pl.add_argument("--seed", type=_seed_value, default=None)
    pl.add_argument("--channels", type=_name, default="joint", metavar="C")
    pl.add_argument("--json", action="store_true", help="print each turn as one JSON line")
    pl.set_defaults(face="rdsl.faces.play")

    sv = sub.add_parser("serve", help="live dialogues over HTTP: a robot's recognisers in, the policy's acts out",
                        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sv.add_argument("file", metavar="FILE")
    sv.add_argument("--policy", metavar="P", help="a policy.npz from rdsl train (default: random proposals)")
    sv.add_argument("--host", default="127.0.0.1",
                    help="the address to listen on (default 127.0.0.1; any other needs --token)")
    sv.add_argument("--port", type=_port, default=8765, help="default 8765; 0 picks a free port (printed)")
    sv.add_argument("--token", metavar="T", help="a bearer token every request must carry")
    sv.add_argument("--log", type=_name, metavar="DIR",
                    help="append every turn of every session to DIR/<session>.jsonl; "
                    "restarted with the same DIR, the server resumes the open sessions")
    sv.add_argument("--seed", type=_seed_value, default=0, help="session n is seeded with SEED + n (default 0)")
    sv.set_defaults(face="rdsl.faces.serve")

    sw = sub.add_parser("sweep", help="train every combination of learning settings × condition × seed", epilog=EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sw.add_argument("file", metavar="FILE")
    sw.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2,…",
                    help="a learning setting and its values, e.g. alpha=0.05,0.1,0.2; repeatable")
    sw.add_argument("--seeds", type=_seeds, default=3, metavar="N")
    sw.add_argument("--dialogues", type=_dialogues, default=None, metavar="N")
    sw.add_argument("--window", type=_window, default=1000, metavar="W")
    sw.add_argument("--conditions", default=None, metavar="C,…",
                    help="default: joint, then each of the game's channels alone when it has more than one")
    sw.add_argument("--backend", choices=("compiled", "interp", "local", "ray"), default="compiled",
                    help="compiled (default) or interp, as for train; local and ray are the old spelling of --runner")
    sw.add_argument("--runner", choices=("local", "ray"), default=None,
                    help="local: a process pool (default); ray: Ray tasks, on a cluster with --address")
    sw.add_argument("--address", metavar="ADDR", help="a Ray cluster's address (default: start a local one)")
    sw.add_argument("--set", action="append", default=[], metavar="NAME=V1,V2,…", dest="sets",
                    help="a number of the game and its values, e.g. channel.speech.error=0.1,0.2 (rdsl evaluate "
                         "--help lists the names); repeatable: the grid is every combination")
    sw.add_argument("--jobs", type=_jobs, default=None, metavar="N")
    sw.add_argument("--out", type=_name, metavar="DIR", default=None)
    sw.add_argument("--json", action="store_true")
    sw.set_defaults(face="rdsl.runtime.sweep")

    ev = sub.add_parser("evaluate", help="fixed policies (and chance) on the same simulated dialogues, with CIs "
                        "and paired differences", epilog=SET_EPILOG + EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    ev.add_argument("file", metavar="FILE")
    ev.add_argument("--policy", action="append", default=[], metavar="[LABEL=]P",
                    help="a policy.npz from rdsl train, optionally labelled; repeatable")
    ev.add_argument("--random", action="store_true", help="also the policy that picks uniformly among the allowed acts")
    ev.add_argument("--baseline", type=_name, default=None, metavar="NAME",
                    help="also the game's baseline NAME (a game with sub-games: at its root, the sub-games greedy "
                         "with the first --policy's values, else random)")
    ev.add_argument("--dialogues", type=_dialogues, default=1000, metavar="N",
                    help="dialogues per policy and seed (default 1000)")
    ev.add_argument("--seeds", type=_seeds, default=10, metavar="K", help="seeds 0..K-1 (default 10)")
    ev.add_argument("--max-turns", type=_turns, default=None, metavar="N", help="default: the game's learning block")
    ev.add_argument("--channels", type=_name, default=None, metavar="C",
                    help="the channels that feed the beliefs (default: each policy's own, as it was trained)")
    ev.add_argument("--set", action="append", default=[], metavar="NAME=VALUE[,VALUE…]", dest="sets",
                    help="a number of the game for this evaluation only; several values give a robustness table")
    ev.add_argument("--jobs", type=_jobs, default=None, metavar="N",
                    help="parallel runs (default: the number of cores)")
    ev.add_argument("--out", type=_name, metavar="DIR",
                    help="write evaluation.json, evaluation.csv (and robustness.png) to DIR")
    ev.add_argument("--json", action="store_true", help="print the results as one JSON object (no progress bar)")
    _backend_flag(ev)
    ev.set_defaults(face="rdsl.runtime.evaluation")

    ft = sub.add_parser("fit", help="the simulated user's and channels' numbers, estimated from logged dialogues",
                        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    ft.add_argument("file", metavar="FILE")
    ft.add_argument("logs", nargs="+", metavar="LOG", help="rdsl-log files (.jsonl), or folders of them")
    ft.add_argument("-o", "--output", type=_name, metavar="FITTED.rdl",
                    help="write the game with the fitted numbers in place")
    ft.add_argument("--json", action="store_true", help="print the estimates as one JSON object")
    ft.set_defaults(face="rdsl.runtime.fit")

    rp = sub.add_parser("report", help="one self-contained HTML page of a run's tables and pictures", epilog=EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    rp.add_argument("dir", metavar="DIR", help="the --out folder of rdsl experiment, sweep or train")
    rp.add_argument("-o", "--output", type=_name, metavar="FILE", help="default: DIR/report.html")
    rp.add_argument("--json", action="store_true")
    rp.set_defaults(face="rdsl.faces.report")

    ls = sub.add_parser("lsp", help="a language server for editors, over stdio (needs rdsl[lsp]; docs/lsp.md)",
                        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    ls.add_argument("--max-states", type=_states, default=None, metavar="N",
                    help="relational state budget of each check (default 10,000,000)")
    ls.add_argument("--import-path", action="append", default=[], metavar="DIR",
                    help="a folder imports may come from, besides each game's own folder tree; repeatable")
    ls.set_defaults(face="rdsl.faces.lsp")
    for command in sub.choices.values():  # every command that reads a game reads its imports the same way
        if any(a.dest in ("file", "files") for a in command._actions):
            command.add_argument("--import-path", action="append", default=[], metavar="DIR",
                                 help="a folder imports may come from, besides the game's own folder tree; repeatable")
    return p


def _backend_flag(parser, note: str = "") -> None:
    parser.add_argument("--backend", choices=("compiled", "interp"), default="compiled",
                        help="compiled: the game's numba kernel (default; the interpreter where it cannot run); "
                             "interp: the Python interpreter. Both give the same bytes" + (f"; {note}" if note else ""))


def _flag_type(parse, what: str, ok, why: str):
    """A flag's type: argparse reports a value it refuses as a usage error (exit 2)."""
    def convert(text: str):
        try:
            value = parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"{value} {why}")
        return value
    return convert


def _count_upto(limit: int, what: str):
    """A count flag: a whole number from 1 to `limit` (the language's own limits where it has them)."""
    at_least_one = _flag_type(int, "a whole number", lambda v: v >= 1, "is less than 1")

    def convert(text: str) -> int:
        value = at_least_one(text)
        if value > limit:
            raise argparse.ArgumentTypeError(f"{value} is more than {limit:,} ({what})")
        return value
    return convert


_count = _count_upto(10**6, "the most a count flag takes")
_dialogues = _count_upto(10**8, "the language's limit on dialogues")
_turns = _count_upto(10**6, "the language's limit on max_turns")
_seeds = _count_upto(10_000, "seeds per condition")
_jobs = _count_upto(1024, "parallel runs")
_window = _count_upto(10**8, "the language's limit on dialogues")
_states = _count_upto(10**9, "the largest state budget")
_seed_value = _flag_type(int, "a whole number", lambda v: 0 <= v < 2**63,  # as SeedSequence and the language
                         "is negative or too large; a seed is 0 or more, below 2**63")
def _name(text: str) -> str:
    """A folder, file or channel flag: anything but nothing."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty value; give a name")
    return text
_probability = _flag_type(float, "a number", lambda v: 0.0 <= v <= 1.0, "is outside [0, 1]")  # rates and decays


def _compile_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--max-states", type=_states, default=None, metavar="N",
                   help="relational state budget (default 10,000,000)")
    p.add_argument("--verify-networks", action="store_true",
                   help="also run pgmpy's check_model on every network (slower)")


def _learning_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("learning settings (default: the game's learning block)")
    g.add_argument("--dialogues", type=_dialogues, default=None, metavar="N")
    g.add_argument("--max-turns", type=_turns, default=None, metavar="N")
    g.add_argument("--alpha", type=_probability, default=None)
    g.add_argument("--alpha-decay", type=_probability, default=None)
    g.add_argument("--gamma", type=_probability, default=None)
    g.add_argument("--epsilon", type=_probability, default=None)
    g.add_argument("--epsilon-decay", type=_probability, default=None)
    g.add_argument("--epsilon-min", type=_probability, default=None)
    g.add_argument("--unbind", action="append", default=[], metavar="FIELD",
                   help="leave FIELD (Predicate.field) unbound in every form; repeatable")


def _version() -> str:
    from rdsl import __version__

    return __version__


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{value} is not a port (0 to 65535)")
    return value


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command is None:
        _parser().print_help()
        return EXIT_USAGE
    from rdsl.errors import RdslUserError
    from rdsl.runtime.evaluate import GameRuntimeError
    from rdsl.semantics.work import WorkLimitError

    try:
        if getattr(args, "face", None):
            import importlib

            return importlib.import_module(args.face).run(args)
        return COMMANDS[args.command](args)
    except GameRuntimeError as e:
        print(runtime_error_text(e, getattr(args, "file", None), getattr(args, "_sources", None)), file=sys.stderr)
        return EXIT_ERROR
    except WorkLimitError as e:  # --max-turns (or a grid of it) over what the game's dialogues may compute
        print(f"rdsl: {getattr(args, 'file', None) or 'the game'}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except RdslUserError as e:  # the last resort: an error a user can meet that no command turned into words
        print(last_resort_text(e), file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("rdsl: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_OK


def last_resort_text(e) -> str:
    """An error that reached `main`: diagnostics as the compiler prints them, anything else after `rdsl: error: `."""
    from rdsl.diagnostics import RdslError, render

    if isinstance(e, RdslError) and e.diagnostics:
        return "\n".join(render(d, getattr(e, "sources", None)) for d in e.diagnostics)
    return f"rdsl: error: {e}"


def runtime_error_text(e, file: str | None, sources) -> str:
    """A run-time error as a compile error reads: FILE:LINE:COL: error: …, the line with a caret, then
    the rule it was in, the dialogue (and its seed) and the turn."""
    from rdsl.diagnostics import Diagnostic, render

    context = []
    if e.rule is not None and e.rule != e.span:
        context.append(f"in the rule at {e.rule.file}:{e.rule.line}:{e.rule.column}")
    if e.dialogue is not None:
        run = f" of the run with seed {e.seed}" if e.seed is not None else ""
        context.append(f"in dialogue {e.dialogue:,}{run}")
    elif e.seed is not None:
        context.append(f"in the dialogue with seed {e.seed}")
    if e.turn is not None:
        context.append("at its start" if e.turn == 0 else f"turn {e.turn}")
    if e.span is not None:
        text = render(Diagnostic("error", f"at run time: {e}", e.span, code="runtime"), sources)
    else:
        text = f"rdsl: {file or 'the game'}: error: the game did something impossible at run time: {e}"
    return text + ("\n    " + ", ".join(context) if context else "")


def _settings(game, args):
    from rdsl.runtime.agent import Settings
    from rdsl.runtime.env import check_max_turns

    settings = Settings.from_game(game, dialogues=args.dialogues, max_turns=args.max_turns, alpha=args.alpha,
                                  alpha_decay=args.alpha_decay, gamma=args.gamma, epsilon=args.epsilon,
                                  epsilon_decay=args.epsilon_decay, epsilon_min=args.epsilon_min)
    check_max_turns(game, settings.max_turns)  # before any work starts (WorkLimitError: a usage error)
    return settings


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
            diagnostics = [d.to_json() for d in e.diagnostics]
            print(json.dumps({"game": None, "ok": False, "diagnostics": diagnostics}, indent=2))
        else:
            _print_diagnostics(e.diagnostics, getattr(e, "sources", None))
        return EXIT_ERROR
    info = summary(game, program, **({"budget": args.max_states} if getattr(args, "max_states", None) else {}))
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
        print(json.dumps(info, indent=2, allow_nan=False))
    else:
        _print_diagnostics([d for d in diags if not d.is_error], program.sources)
        print(summary_text(info))
    return EXIT_OK


def _seed(game, args) -> int:
    from rdsl.runtime.agent import Settings

    if args.seed is not None:
        return args.seed
    seed = Settings.game_seed(game)
    return seed if seed is not None else 0


def cmd_train(args) -> int:
    import signal

    from rdsl.runtime.train import PolicyError, load_checkpoint, save_checkpoint, summary, train, write_outputs

    game = _game(args)
    if game is None:
        return EXIT_ERROR
    checkpoint = None
    if args.resume:
        try:
            checkpoint = load_checkpoint(Path(args.resume) / "checkpoint.npz", game)
        except PolicyError as e:
            print(f"rdsl: {e}", file=sys.stderr)
            return EXIT_ERROR
        settings, seed, channels = checkpoint.settings, checkpoint.seed, checkpoint.channels
        changed = _resume_changes(args, checkpoint)
        if changed:
            print(f"rdsl: --resume continues the run as it began ({', '.join(changed)}); drop those flags, or start "
                  "a new run without --resume", file=sys.stderr)
            return EXIT_USAGE
        if args.window is None:
            args.window = checkpoint.window
    else:
        if not _check_channels(game, args.channels):
            return EXIT_USAGE
        settings, seed, channels = _settings(game, args), _seed(game, args), args.channels
    out = Path(args.out or args.resume) if (args.out or args.resume) else None
    if args.window is None:
        args.window = 1000

    # A signal stops the run at the next dialogue boundary, where a checkpoint is exact.
    caught: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: caught.append(signum))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        _prepare_backend(game, args.backend, args.json)
        with _bar(settings.dialogues, "training", not args.json) as advance:
            if checkpoint is not None:
                advance(checkpoint.done)
            result = train(game, settings, seed=seed, channels=channels, progress=lambda i: advance(),
                           resume=checkpoint, should_stop=lambda: bool(caught), backend=args.backend,
                           mode=args.mode, baseline=args.baseline)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if not result.complete and result.flat is not None:
        print(f"rdsl: interrupted after {len(result.rewards):,} of {settings.dialogues:,} sessions; a flat run "
              "cannot be resumed, so no checkpoint is written", file=sys.stderr)
        return 128 + caught[0]
    if not result.complete:
        where = out or Path("rdsl-checkpoint")
        try:
            where.mkdir(parents=True, exist_ok=True)
            save_checkpoint(where / "checkpoint.npz", game, result, window=args.window)
        except OSError as e:
            print(f"rdsl: interrupted, and cannot write the checkpoint in {where}: {e}", file=sys.stderr)
            return 128 + caught[0]
        print(f"rdsl: interrupted after {len(result.rewards):,} of {settings.dialogues:,} dialogues; "
              f"checkpoint in {where / 'checkpoint.npz'}\n"
              f"  resume with: rdsl train {args.file} --resume {where}", file=sys.stderr)
        return 128 + caught[0]
    if out is not None:
        try:
            info = write_outputs(out, game, result, args.window)
            if checkpoint is not None:
                (Path(args.resume) / "checkpoint.npz").unlink(missing_ok=True)
        except OSError as e:
            print(f"rdsl: cannot write {out}: {e}", file=sys.stderr)
            return EXIT_ERROR
    else:
        info = summary(result, args.window, game)
    if args.json:
        print(json.dumps(info, indent=2, allow_nan=False))
    else:
        print(f"{info['game']}: {info['dialogues']:,} dialogues, seed {info['seed']}, beliefs from {info['channels']}")
        print(f"  first {info['window']:,}: mean reward {info['first_mean']:.2f}")
        print(f"  last  {info['window']:,}: mean reward {info['last_mean']:.2f}")
        print(f"  {info['turns']:,} turns in {info['seconds']:.1f} s ({info['turns_per_second']:,.0f} turns/s); "
              f"{info['learned_states']:,} states with values")
        for label, a in info.get("agents", {}).items():
            print(f"  agent {label}: {a['episodes']:,} dialogues, mean reward {a['mean_reward']:.2f}, "
                  f"mean turns {a['mean_turns']:.2f}, {a['learned_states']:,} states with values")
        if out is not None:
            print(f"  wrote {out}/policy.npz, curve.csv, summary.json")
    return EXIT_OK


def _resume_changes(args, checkpoint) -> list[str]:
    """The flags of `train --resume` that would change the run the checkpoint continues: each as
    'FLAG gives X, the run has Y'."""
    out = []
    if args.seed is not None and args.seed != checkpoint.seed:
        out.append(f"--seed {args.seed}, the run's seed is {checkpoint.seed}")
    if args.channels != "joint" and args.channels != checkpoint.channels:
        out.append(f"--channels {args.channels}, the run's are {checkpoint.channels}")
    for name in ("dialogues", "max_turns", "alpha", "alpha_decay", "gamma", "epsilon", "epsilon_decay", "epsilon_min"):
        given, had = getattr(args, name), getattr(checkpoint.settings, name)
        if given is not None and given != had:
            out.append(f"--{name.replace('_', '-')} {given}, the run's is {had}")
    return out


def cmd_simulate(args) -> int:

    game = _game(args)
    if game is None:
        return EXIT_ERROR
    if not _check_channels(game, args.channels):
        return EXIT_USAGE
    if game.children:
        return _simulate_hierarchy(game, args)
    from rdsl.faces.play import _NoPolicy, load_policy_or_say

    try:
        agent = load_policy_or_say(args.policy, game)
    except _NoPolicy:
        return EXIT_ERROR
    seed = _seed(game, args)
    from rdsl.runtime.evaluate import GameRuntimeError

    for i in range(args.n):
        try:
            _simulate_one(game, agent, args, seed + i, i)
        except GameRuntimeError as e:
            e.seed = seed + i if e.seed is None else e.seed
            raise
    return EXIT_OK


def _simulate_hierarchy(game, args) -> int:
    """`rdsl simulate` of a game that invokes sub-games: each session printed with its games indented."""
    from rdsl.runtime.hierarchy import tree
    from rdsl.runtime.simulate import format_rows, hierarchy_rows
    from rdsl.runtime.train import PolicyError, load_policies

    if args.json or args.log:
        print("rdsl: --json and --log do not print a hierarchy's sessions yet", file=sys.stderr)
        return EXIT_USAGE
    agents = None
    if args.policy:
        try:
            agents, _ = load_policies(Path(args.policy), game)
        except PolicyError as e:
            print(f"rdsl: {e}", file=sys.stderr)
            return EXIT_ERROR
    seed = _seed(game, args)
    width = max(len(f.name) for n in tree(game) for f in n.game.model.forms)
    for i in range(args.n):
        print(f"== session {i + 1} (seed {seed + i}) ==")
        for line in format_rows(hierarchy_rows(game, agents, seed + i, args.channels, args.max_turns), width):
            print(line)
    return EXIT_OK


def _simulate_one(game, agent, args, seed: int, i: int) -> None:
    """Dialogue i (seed `seed`) of `rdsl simulate`: printed as rows, or as log records."""
    from rdsl.runtime.simulate import dialogue_rows, format_rows

    if args.json or args.log:
        from rdsl.runtime import dialogue_log as L
        from rdsl.runtime.simulate import dialogue_log

        name = f"{i + 1:06d}"
        records = list(dialogue_log(game, agent, seed, args.channels, args.max_turns, name,
                                    Path(args.policy).name if args.policy else None))
        if args.log:
            writer = L.LogWriter(Path(args.log) / f"{name}.jsonl", sync=False)
            for r in records:
                writer.write(r)
            writer.sync()
            writer.close()
        if args.json:
            for r in records:
                print(json.dumps(r, sort_keys=True, allow_nan=False))
        return
    rows = dialogue_rows(game, agent, seed, args.channels, args.max_turns)
    print(f"== dialogue {i + 1} (seed {seed}) ==")
    for line in format_rows(rows, max(len(f.name) for f in game.model.forms)):
        print(line)


def cmd_experiment(args) -> int:
    import os

    from rdsl.runtime import experiment as X

    game = _game(args)
    if game is None:
        return EXIT_ERROR
    if args.conditions is None:
        conditions = X.default_conditions(game)
    else:  # `;` separates conditions that are themselves channel sets: "joint;speech,touch"
        parts = args.conditions.split(";" if ";" in args.conditions else ",")
        conditions = tuple(c.strip() for c in parts if c.strip())
        if not conditions:
            print("rdsl: --conditions: give at least one", file=sys.stderr)
            return EXIT_USAGE
    problems = [X.condition_problem(game, c, args.baseline) for c in conditions]
    if args.baseline is not None and not (game.children and X.FIXED in conditions):
        problems.append(f"--baseline {args.baseline}: only the condition fixed of a game with sub-games runs one")
    for problem in filter(None, problems):
        print(f"rdsl: --conditions: {problem}", file=sys.stderr)
        return EXIT_USAGE
    settings = _settings(game, args)
    from rdsl.compiler.compile import DEFAULT_STATE_BUDGET

    skipped = X.not_run(game, conditions, args.max_states or DEFAULT_STATE_BUDGET)
    conditions = tuple(c for c in conditions if c not in skipped)
    seeds = list(range(args.seeds))
    jobs = args.jobs or os.cpu_count() or 1
    out = Path(args.out or "out/experiment")
    for stale in ("results.json", "results.csv"):  # an earlier run's files must not pass for this run's
        with contextlib.suppress(OSError):
            (out / stale).unlink(missing_ok=True)
    _prepare_backend(game, args.backend, args.json)
    started = time.perf_counter()
    import signal

    caught: list[int] = []

    def terminate(signum, frame):  # SIGTERM as Ctrl-C: the finished runs are kept and written
        caught.append(signum)
        raise KeyboardInterrupt
    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        with _bar(len(seeds) * len(conditions), "runs", not args.json) as advance:
            raw, failures = X.run(game, settings, seeds, conditions, jobs=jobs, progress=lambda t: advance(),
                                  backend=args.backend, baseline=args.baseline)
    except X.Interrupted as e:
        raw, failures = e.raw, e.failures
        caught.append(caught[0] if caught else signal.SIGINT)
    finally:
        signal.signal(signal.SIGTERM, previous)
    seconds = time.perf_counter() - started
    results = X.analyse(raw, args.window, settings.dialogues, seeds, conditions, failures,
                        X.references_for(game, conditions),  # the figures the game's `reference` blocks give
                        {c: X.agent_states(game, X.task_condition(game, c, args.baseline)) for c in conditions},
                        skipped)
    for warning in results["warnings"]:  # in results.json too
        print(f"rdsl: warning: {warning}", file=sys.stderr)
    if caught:
        results["complete"], results["interrupted"] = False, True
    results["game"] = game.name
    if game.children:
        results["hierarchy"] = True
    results["settings"] = {k: v for k, v in vars(settings).items()}
    try:
        paths = X.write_outputs(out, raw, results, f"{game.model.title}")
    except OSError as e:
        print(f"rdsl: cannot write {out}: {e}", file=sys.stderr)
        return EXIT_ERROR
    if args.json:
        print(json.dumps(results, indent=2, allow_nan=False))
    else:
        print(X.table_text(results))
        turns = sum(int(data[1].sum()) for data in raw.values())
        used = min(jobs, len(seeds) * len(conditions))  # as the pool does
        # the kernel's learners run side by side as threads of this process, the interpreter's in processes
        compiled = args.backend == "compiled" and X.kernel_runs(game) and not (game.children and X.FLAT in conditions)
        threads = used > 1 and compiled
        where = f"{used} thread{'s' if used > 1 else ''}" if threads else f"{used} process{'es' if used > 1 else ''}"
        print(f"{len(raw)} run{'s' if len(raw) != 1 else ''}, {turns:,} turns in {seconds:.1f} s on {where}, "
              f"{'compiled' if compiled else 'interp'} backend ({turns / max(seconds, 1e-9):,.0f} turns/s)")
        print("wrote " + ", ".join(str(p) for p in paths))
    if caught:
        print(f"rdsl: interrupted after {len(raw)} of {len(seeds) * len(conditions)} runs; their results are in {out} "
              "(results.json says \"interrupted\": true)", file=sys.stderr)
        return 128 + caught[0]
    if failures:
        print(f"rdsl: {len(failures)} of {len(seeds) * len(conditions)} runs failed; the others' results are in {out} "
              f"(results.json says \"complete\": false):", file=sys.stderr)
        for f in failures:
            print("  " + X.describe(f["error"], condition=f["condition"], seed=f["seed"]), file=sys.stderr)
        return EXIT_ERROR
    return EXIT_OK


def _format_diff(path: str, text: str, formatted: str) -> list[str]:
    """What `rdsl fmt --write` would change, as a unified diff (control characters shown escaped)."""
    import difflib

    from rdsl.diagnostics import visible

    lines = difflib.unified_diff(text.splitlines(keepends=True), formatted.splitlines(keepends=True),
                                 fromfile=path, tofile=f"{path} (formatted)")
    return [visible(line.rstrip("\n")) + "\n" for line in lines]


def cmd_fmt(args) -> int:
    from rdsl.diagnostics import RdslError, Sources
    from rdsl.syntax.format import FormatError, format_text, write_in_place
    from rdsl.syntax.parser import SourceRefused, decode_source, read_source

    status, report = EXIT_OK, []
    for path in args.files:
        text, entry = None, {"file": path, "canonical": None, "written": False, "error": None}
        report.append(entry)
        try:
            data = read_source(Path(path), (Path(path).resolve().parent,))  # a regular .rdl file, bounded
            text = decode_source(data, path)
            out = format_text(text, path)
        except (OSError, SourceRefused) as e:
            entry["error"] = f"cannot read {path}: {getattr(e, 'strerror', None) or e}"
            if not args.json:
                print(f"rdsl: {entry['error']}", file=sys.stderr)
            status = EXIT_ERROR
            continue
        except RdslError as e:
            entry["error"] = e.diagnostics[0].message if e.diagnostics else "error"
            entry["diagnostics"] = [d.to_json() for d in e.diagnostics]
            if not args.json:
                _print_diagnostics(e.diagnostics, Sources({path: text}) if text is not None else None)
            status = EXIT_ERROR
            continue
        except FormatError as e:
            entry["error"] = str(e)
            if not args.json:
                print(f"rdsl: {e} (please report this)", file=sys.stderr)
            status = EXIT_ERROR
            continue
        canonical = out.encode("utf-8") == data
        entry["canonical"] = canonical
        if args.check:
            if not canonical:
                if not args.json:
                    print(f"{path}: not formatted", file=sys.stderr)
                    sys.stdout.writelines(_format_diff(path, text, out))
                else:
                    entry["diff"] = "".join(_format_diff(path, text, out))
                status = EXIT_ERROR
        elif args.write:
            if not canonical:
                try:
                    write_in_place(path, out)
                except OSError as e:
                    entry["error"] = f"cannot write {path}: {e.strerror or e}"
                    if not args.json:
                        print(f"rdsl: {entry['error']}", file=sys.stderr)
                    status = EXIT_ERROR
                    continue
                entry["written"] = True
                if not args.json:
                    print(f"{path}: formatted")
        elif args.json:
            entry["text"] = out
        else:
            if len(args.files) > 1:
                print(f"==> {path} <==")
            sys.stdout.write(out)
    if args.json:
        print(json.dumps({"files": report, "ok": status == EXIT_OK}, indent=2))
    return status


COMMANDS = {"check": cmd_check, "compile": cmd_compile, "train": cmd_train, "simulate": cmd_simulate,
            "experiment": cmd_experiment, "fmt": cmd_fmt}


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
