"""`rdsl lsp`: the language server, over stdio (pygls 3, lsprotocol).

Each open document is checked as `rdsl check` checks a file, with the editor's unsaved text (and the
unsaved texts of the open files it imports), a short while after the last keystroke and on a worker
thread, so typing never waits for the compiler. Requests wait for the check of the text they are
about. Everything the answers say comes from rdsl/faces/lsp/analysis.py.
"""

from __future__ import annotations

import asyncio
import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from lsprotocol import types as T
from pygls.exceptions import JsonRpcException
from pygls.lsp.server import LanguageServer
from pygls.uris import from_fs_path, to_fs_path

from rdsl.diagnostics import Diagnostic
from rdsl.faces.lsp import analysis as X

DELAY = 0.25  # seconds after the last change before a check starts
WAIT = 10.0  # the longest a request waits for a check before answering from the text's syntax alone


class RequestRefused(JsonRpcException):
    """A request the server declines (an LSP RequestFailed error), such as a rename to a taken name."""

    CODE = -32803


@dataclass
class _Document:
    version: int | None = None
    task: asyncio.Task | None = None  # the check of `version`, pending or done
    latest: X.Analysis | None = None  # the newest finished check
    parsed: X.Analysis | None = None  # the newest whose text parsed: completion while a line is half typed
    published: frozenset = frozenset()


class _Lines:
    """A text's positions, between the parser's (1-based, characters) and the editor's (0-based, in the
    negotiated code units)."""

    def __init__(self, text: str, codec):
        self.lines = text.split("\n")
        self.codec = codec

    def _line(self, k: int) -> str:
        return self.lines[k] if 0 <= k < len(self.lines) else ""

    def position(self, line: int, column: int) -> T.Position:
        if line < 1:
            return T.Position(0, 0)
        return T.Position(line - 1, self.codec.client_num_units(self._line(line - 1)[: max(column - 1, 0)]))

    def range(self, line: int, column: int, end: int) -> T.Range:
        return T.Range(self.position(line, column), self.position(line, end))

    def span(self, s) -> T.Range:
        """A diagnostic's span, as `rdsl check` marks it: to its end on its first line."""
        end = s.end_column if s.end_line == s.line and s.end_column > s.column else len(self._line(s.line - 1)) + 1
        return self.range(s.line, s.column, max(end, s.column + 1))

    def cursor(self, p: T.Position) -> tuple[int, int]:
        text, units, i = self._line(p.line), 0, 0
        while i < len(text) and units < p.character:
            units += self.codec.client_num_units(text[i])
            i += 1
        return p.line + 1, i + 1

    def whole(self) -> T.Range:
        return T.Range(T.Position(0, 0), T.Position(len(self.lines) - 1, self.codec.client_num_units(self.lines[-1])))


def uri_of(file: str) -> str:
    """The URI of a file as diagnostics name it (imports: relative to the working folder)."""
    return from_fs_path(str((Path.cwd() / file).resolve()))


def _display(path: Path) -> str:
    """The name rdsl.syntax.parser gives an imported file (so the editor's text can stand in for it)."""
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


class RdslServer(LanguageServer):
    def __init__(self, budget: int | None = None, import_path: tuple = (), delay: float = DELAY):
        from rdsl import __version__
        from rdsl.compiler.compile import DEFAULT_STATE_BUDGET

        super().__init__("rdsl", __version__, text_document_sync_kind=T.TextDocumentSyncKind.Incremental)
        self.budget = budget or DEFAULT_STATE_BUDGET
        self.import_path = tuple(import_path)
        self.delay = delay
        self.documents: dict[str, _Document] = {}
        self.checks = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rdsl-check")

    # -- checking
    def path_of(self, uri: str) -> str:
        path = to_fs_path(uri) if uri.startswith("file:") else None
        return str(Path(path).resolve()) if path else str(Path.cwd() / "untitled.rdl")

    def lines(self, text: str) -> _Lines:
        return _Lines(text, self.workspace.position_codec)

    def schedule(self, uri: str, delay: float | None = None) -> asyncio.Task:
        doc = self.workspace.get_text_document(uri)
        state = self.documents.setdefault(uri, _Document())
        if state.task is not None and not state.task.done():
            state.task.cancel()  # only ever cancelled while it waits: a running check finishes
        state.version = doc.version
        wait = self.delay if delay is None else delay
        state.task = asyncio.ensure_future(self._check(uri, doc.version, doc.source, wait))
        return state.task

    async def _check(self, uri: str, version, text: str, delay: float) -> X.Analysis:
        await asyncio.sleep(delay)
        replaced = {_display(Path(self.path_of(u))): d.source for u, d in self.workspace.text_documents.items()
                    if u != uri}
        work = asyncio.get_running_loop().run_in_executor(
            self.checks, lambda: _safely(self.path_of(uri), text, version, self.budget, self.import_path, replaced))
        analysis = await asyncio.shield(work)
        state = self.documents.get(uri)
        if state is not None and state.version == version:
            state.latest = analysis
            state.parsed = analysis if analysis.index is not None else state.parsed
            self.publish(uri, analysis, state)
        return analysis

    def publish(self, uri: str, a: X.Analysis, state: _Document) -> None:
        lines = self.lines(a.text)
        out = [self.diagnostic(d, a, lines) for d in a.diagnostics]
        self.text_document_publish_diagnostics(T.PublishDiagnosticsParams(uri, out, version=a.version))

    def diagnostic(self, d: Diagnostic, a: X.Analysis, lines: _Lines) -> T.Diagnostic:
        s = d.span
        message = d.message + (f"\nhint: {d.hint}" if d.hint else "")
        severity = T.DiagnosticSeverity.Error if d.is_error else T.DiagnosticSeverity.Warning
        if s.file == a.path and s.line:
            return T.Diagnostic(lines.span(s), message, severity, d.code or None, source="rdsl")
        related = None
        if s.line:  # in an imported file: shown at the top of this one, and linked to where it is
            texts = a.program.sources.texts if a.program else {}
            there = _Lines(texts.get(s.file, ""), lines.codec).span(s)
            related = [T.DiagnosticRelatedInformation(T.Location(uri_of(s.file), there), d.message)]
            message = f"{s.file}:{s.line}:{s.column}: {message}"
        start = T.Range(T.Position(0, 0), T.Position(0, 0))
        return T.Diagnostic(start, message, severity, d.code or None, source="rdsl", related_information=related)

    def dependants(self, uri: str) -> list[str]:
        """The other open documents whose last check read this one's file."""
        name = _display(Path(self.path_of(uri)))
        return [u for u, s in self.documents.items()
                if u != uri and s.latest is not None and s.latest.program is not None
                and name in s.latest.program.sources.texts]

    async def current(self, uri: str) -> X.Analysis | None:
        """The check of the document's text as it is now (waiting for it, or starting it)."""
        doc = self.workspace.get_text_document(uri)
        for _ in range(3):
            state = self.documents.get(uri)
            if state is None or state.version != doc.version or state.task is None:
                task = self.schedule(uri, 0)
            else:
                task = state.task
            try:
                return await asyncio.wait_for(asyncio.shield(task), WAIT)
            except asyncio.CancelledError:
                if not task.cancelled():
                    raise
                doc = self.workspace.get_text_document(uri)  # a newer edit replaced it: wait for that one
            except TimeoutError:  # asyncio's since 3.11
                break
        state = self.documents.get(uri)
        return state.latest if state is not None else None

    async def run(self, fn, *args):
        return await asyncio.get_running_loop().run_in_executor(self.checks, fn, *args)

    def close(self, uri: str) -> None:
        state = self.documents.pop(uri, None)
        if state is not None and state.task is not None:
            state.task.cancel()
        self.text_document_publish_diagnostics(T.PublishDiagnosticsParams(uri, []))


def _safely(path, text, version, budget, import_path, replaced) -> X.Analysis:
    """A check that never takes the server down: an rdsl bug becomes a diagnostic that says so."""
    try:
        return X.analyse(path, text, version, budget=budget, import_path=import_path, replaced=replaced)
    except Exception as e:  # any: reported to the editor, and logged with its traceback
        logging.getLogger("rdsl.lsp").exception("checking %s failed", path)
        from rdsl.syntax.ast import Span

        why = Diagnostic("error", f"rdsl could not check this file ({type(e).__name__}: {e}); please report it",
                         Span(path, 1, 1, 1, 2), code="internal")
        return X.Analysis(path, text, version, [why])


def _located(ls: RdslServer, a: X.Analysis, file: str, line: int, column: int, end: int) -> T.Location:
    texts = a.program.sources.texts if a.program else {}
    return T.Location(uri_of(file), _Lines(texts.get(file, ""), ls.workspace.position_codec).range(line, column, end))


async def _under_cursor(ls: RdslServer, params):
    """(analysis, the occurrence under the cursor, the document's lines), or (analysis, None, lines)."""
    uri = params.text_document.uri
    a = await ls.current(uri)
    if a is None:
        return None, None, None
    lines = ls.lines(a.text)
    if a.index is None:
        return a, None, lines
    line, column = lines.cursor(params.position)
    return a, a.index.at(a.path, line, column), lines
