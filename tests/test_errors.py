"""One hierarchy for the errors a user can meet: each derives from `rdsl.errors.RdslUserError`.

Every exception class rdsl defines (found by importing each of its modules) is in the hierarchy,
or is listed in INTERNAL with the reason it never reaches a user as itself.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import rdsl
from rdsl.errors import RdslUserError

INTERNAL = {  # "module.Class": why a user never meets it
    "rdsl.runtime.fit._TooLarge": "ends one enumeration of a user model's paths; fit says which bound was passed",
    "rdsl.runtime.experiment.Interrupted": "Ctrl-C or SIGTERM carrying the finished tasks to the command, "
                                           "which writes them and exits 130 or 143",
    "rdsl.runtime.native.codegen.Unsupported": "a construct the compiled backend does not run: kernel_for "
                                               "returns its message as a note and the interpreter runs",
    "rdsl.syntax.expand._Fail": "a template's mistake on its way to becoming a Diagnostic",
    "rdsl.faces.lsp.server.RequestRefused": "an LSP RequestFailed error: pygls sends it to the editor",
    "rdsl.faces.lsp.analysis.Refused": "a rename the language server declines; it becomes a RequestRefused",
    "rdsl.faces.play.Quit": "end of input (Ctrl-D) in rdsl play: the dialogue ends",
    "rdsl.faces.play._NoPolicy": "raised after the policy's problem is printed, for the exit status",
    "rdsl.faces.serve._TooLarge": "a request body over the limit: answered with HTTP 413",
}
KEPT_BASES = {  # a user-facing error that was something else first stays it: `except ValueError` still works
    "rdsl.runtime.session.SessionError": ValueError,
    "rdsl.semantics.work.WorkLimitError": ValueError,
    "rdsl.semantics.domains.DomainError": ValueError,
    "rdsl.compiler.networks.NetworkError": ValueError,
    "rdsl.runtime.evaluate.GameRuntimeError": RuntimeError,
}


def exception_classes() -> dict[str, type]:
    """Every exception class defined at the top of a module of rdsl, by its qualified name."""
    found = {}
    for info in pkgutil.walk_packages(rdsl.__path__, "rdsl."):
        module = importlib.import_module(info.name)
        for name, obj in vars(module).items():
            if inspect.isclass(obj) and issubclass(obj, BaseException) and obj.__module__ == module.__name__:
                found[f"{module.__name__}.{name}"] = obj
    return found


CLASSES = exception_classes()


def test_the_walk_finds_the_known_errors():
    assert len(CLASSES) >= 25
    for name in ("rdsl.diagnostics.RdslError", "rdsl.runtime.train.PolicyError", "rdsl.semantics.work.WorkLimitError",
                 "rdsl.runtime.native.kernel.CacheError", "rdsl.faces.serve.ApiError"):
        assert name in CLASSES


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_every_error_is_in_the_hierarchy(name):
    cls = CLASSES[name]
    if name in INTERNAL:
        assert not issubclass(cls, RdslUserError), f"{name} is listed as internal but derives from the base"
    else:
        assert issubclass(cls, RdslUserError), f"{name} is neither an RdslUserError nor listed in INTERNAL"


def test_the_internal_list_is_current():
    assert set(INTERNAL) <= set(CLASSES), set(INTERNAL) - set(CLASSES)
    assert all(len(why) > 20 for why in INTERNAL.values())


@pytest.mark.parametrize("name", sorted(KEPT_BASES))
def test_other_bases_are_kept(name):
    assert issubclass(CLASSES[name], KEPT_BASES[name]) and issubclass(CLASSES[name], RdslUserError)


def test_the_base_is_exported():
    assert rdsl.RdslUserError is RdslUserError and "RdslUserError" in rdsl.__all__
    assert issubclass(rdsl.SessionError, rdsl.RdslUserError)


# ---------------------------------------------------------------- the CLI's last resort
def _raising(error: Exception):
    def command(args):
        raise error
    return command


def test_main_prints_an_uncaught_user_error_without_a_traceback(monkeypatch, capsys):
    from rdsl import cli
    from rdsl.faces.report import ReportError

    monkeypatch.setitem(cli.COMMANDS, "check", _raising(ReportError("the folder out/x holds no results.json")))
    assert cli.main(["check", "whatever.rdl"]) == 1
    assert capsys.readouterr().err == "rdsl: error: the folder out/x holds no results.json\n"


def test_main_renders_uncaught_diagnostics(monkeypatch, capsys):
    from rdsl import cli
    from rdsl.diagnostics import Diagnostic, RdslError
    from rdsl.source import Sources, Span

    e = RdslError([Diagnostic("error", "unknown form 'Foo'", Span("g.rdl", 2, 7, 2, 10), code="unknown-form")])
    e.sources = Sources({"g.rdl": "game g\nallow Foo: Ask()\n"})
    monkeypatch.setitem(cli.COMMANDS, "check", _raising(e))
    assert cli.main(["check", "g.rdl"]) == 1
    assert capsys.readouterr().err == "g.rdl:2:7: error: unknown form 'Foo'\n    allow Foo: Ask()\n          ^^^\n"


def test_main_keeps_its_specific_handlers(monkeypatch, capsys):
    from rdsl import cli
    from rdsl.semantics.work import WorkLimitError

    monkeypatch.setitem(cli.COMMANDS, "check", _raising(WorkLimitError("dialogues of 10 turns could compute more")))
    assert cli.main(["check", "g.rdl"]) == 2  # a usage error, as before
    assert "error: dialogues of 10 turns could compute more" in capsys.readouterr().err


def test_a_bug_is_still_a_traceback(monkeypatch):
    from rdsl import cli

    monkeypatch.setitem(cli.COMMANDS, "check", _raising(ZeroDivisionError("a bug")))
    with pytest.raises(ZeroDivisionError):
        cli.main(["check", "g.rdl"])
