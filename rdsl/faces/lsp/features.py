"""The requests and notifications `rdsl lsp` answers, registered on an RdslServer."""

from __future__ import annotations

import logging

from lsprotocol import types as T

from rdsl.faces.lsp import analysis as X
from rdsl.faces.lsp.server import RdslServer, RequestRefused, _Lines, _located, _under_cursor, uri_of

_COMPLETION_KINDS = {
    "predicate": T.CompletionItemKind.Struct, "field": T.CompletionItemKind.Field, "form": T.CompletionItemKind.Class,
    "act": T.CompletionItemKind.Function, "value": T.CompletionItemKind.EnumMember, "domain": T.CompletionItemKind.Enum,
    "const": T.CompletionItemKind.Constant, "var": T.CompletionItemKind.Variable,
    "belief": T.CompletionItemKind.Variable, "channel": T.CompletionItemKind.Module,
    "node": T.CompletionItemKind.Property, "keyword": T.CompletionItemKind.Keyword,
}
_SYMBOL_KINDS = {
    "game": T.SymbolKind.File, "domain": T.SymbolKind.Enum, "predicate": T.SymbolKind.Struct,
    "field": T.SymbolKind.Field, "form": T.SymbolKind.Class, "act": T.SymbolKind.Function,
    "const": T.SymbolKind.Constant, "var": T.SymbolKind.Variable, "channel": T.SymbolKind.Module,
    "belief": T.SymbolKind.Object, "node": T.SymbolKind.Property, "rule": T.SymbolKind.Event,
    "model": T.SymbolKind.Namespace, "reward": T.SymbolKind.Number, "learning": T.SymbolKind.Namespace,
    "goal": T.SymbolKind.Key,
}


def server(budget: int | None = None, import_path: tuple = (), delay: float | None = None) -> RdslServer:
    ls = RdslServer(budget, import_path, **({"delay": delay} if delay is not None else {}))
    _documents(ls)
    _navigation(ls)
    _editing(ls)
    return ls


def _documents(ls: RdslServer) -> None:
    @ls.feature(T.TEXT_DOCUMENT_DID_OPEN)
    def did_open(ls: RdslServer, params: T.DidOpenTextDocumentParams):
        ls.schedule(params.text_document.uri, 0)

    @ls.feature(T.TEXT_DOCUMENT_DID_CHANGE)
    def did_change(ls: RdslServer, params: T.DidChangeTextDocumentParams):
        ls.schedule(params.text_document.uri)
        for uri in ls.dependants(params.text_document.uri):
            ls.schedule(uri)

    @ls.feature(T.TEXT_DOCUMENT_DID_SAVE)
    def did_save(ls: RdslServer, params: T.DidSaveTextDocumentParams):
        for uri in [params.text_document.uri, *ls.dependants(params.text_document.uri)]:
            ls.schedule(uri, 0)

    @ls.feature(T.TEXT_DOCUMENT_DID_CLOSE)
    def did_close(ls: RdslServer, params: T.DidCloseTextDocumentParams):
        ls.close(params.text_document.uri)


def _navigation(ls: RdslServer) -> None:
    @ls.feature(T.TEXT_DOCUMENT_HOVER)
    async def hover(ls: RdslServer, params: T.HoverParams):
        a, occ, lines = await _under_cursor(ls, params)
        text = X.hover(a, occ) if occ is not None else None
        if text is None:
            return None
        return T.Hover(T.MarkupContent(T.MarkupKind.Markdown, text), lines.range(occ.line, occ.column, occ.end))

    @ls.feature(T.TEXT_DOCUMENT_DEFINITION)
    async def definition(ls: RdslServer, params: T.DefinitionParams):
        a, occ, _ = await _under_cursor(ls, params)
        if occ is None:
            return None
        found = [_located(ls, a, o.file, o.line, o.column, o.end) for o in a.index.definitions(occ.key)]
        written = [_located(ls, a, s.file, s.line, s.column, s.column) for s in a.index.written.get(occ.key, ())]
        return found + written or None  # a template's declaration: where the template writes it

    @ls.feature(T.TEXT_DOCUMENT_REFERENCES)
    async def references(ls: RdslServer, params: T.ReferenceParams):
        a, occ, _ = await _under_cursor(ls, params)
        if occ is None:
            return None
        every = params.context.include_declaration
        return [_located(ls, a, o.file, o.line, o.column, o.end) for o in a.index.of(occ.key) if every or not o.decl]

    @ls.feature(T.TEXT_DOCUMENT_DOCUMENT_SYMBOL)
    async def document_symbol(ls: RdslServer, params: T.DocumentSymbolParams):
        a = await ls.current(params.text_document.uri)
        if a is None or a.program is None:
            return []
        lines = ls.lines(a.text)
        return [_symbol(s, lines) for s in X.symbols(a)]

    @ls.feature(T.TEXT_DOCUMENT_COMPLETION, T.CompletionOptions(trigger_characters=["(", ".", ",", ":", " "]))
    async def completion(ls: RdslServer, params: T.CompletionParams):
        a = await ls.current(params.text_document.uri)
        state = ls.documents.get(params.text_document.uri)
        known = a if a is not None and a.index is not None else (state.parsed if state else None)
        if known is None or known.index is None:  # (a parsed analysis has an index)
            return T.CompletionList(is_incomplete=False, items=[])
        doc = ls.workspace.get_text_document(params.text_document.uri)
        lines = ls.lines(doc.source)
        line, column = lines.cursor(params.position)
        prefix = lines.lines[line - 1][: column - 1] if line - 1 < len(lines.lines) else ""
        items = [T.CompletionItem(c.label, kind=_COMPLETION_KINDS.get(c.kind), detail=c.detail or None)
                 for c in X.completions(known.index, prefix)]
        return T.CompletionList(is_incomplete=False, items=items)


def _symbol(s: X.Symbol, lines: _Lines) -> T.DocumentSymbol:
    span = s.span
    whole = T.Range(lines.position(span.line, span.column), lines.position(span.end_line, span.end_column))
    line, column, end = s.selection
    return T.DocumentSymbol(s.name, _SYMBOL_KINDS.get(s.kind, T.SymbolKind.Object), whole,
                            lines.range(line, column, end), detail=s.detail or None,
                            children=[_symbol(c, lines) for c in s.children] or None)


def _editing(ls: RdslServer) -> None:
    @ls.feature(T.TEXT_DOCUMENT_PREPARE_RENAME)
    async def prepare_rename(ls: RdslServer, params: T.PrepareRenameParams):
        a, _, lines = await _under_cursor(ls, params)
        try:
            occ = X.target(a, a.path if a else "", *lines.cursor(params.position) if a else (0, 0))
        except X.Refused as e:
            raise RequestRefused(str(e)) from None
        return T.PrepareRenamePlaceholder(lines.range(occ.line, occ.column, occ.end), occ.name)

    @ls.feature(T.TEXT_DOCUMENT_RENAME)  # with prepareRename: RenameOptions(prepare_provider) for clients that ask
    async def rename(ls: RdslServer, params: T.RenameParams):
        a, _, lines = await _under_cursor(ls, params)
        try:
            if a is None:
                raise X.Refused("the file is still being checked; try again")
            edits = await ls.run(X.rename, a, a.path, *lines.cursor(params.position), params.new_name)
        except X.Refused as e:
            raise RequestRefused(str(e)) from None
        texts = a.program.sources.texts
        changes = {}
        for file, spots in edits.items():
            there = _Lines(texts[file], ls.workspace.position_codec)
            changes[uri_of(file)] = [T.TextEdit(there.range(*spot), params.new_name) for spot in spots]
        return T.WorkspaceEdit(changes=changes)

    @ls.feature(T.TEXT_DOCUMENT_FORMATTING)
    async def formatting(ls: RdslServer, params: T.DocumentFormattingParams):
        doc = ls.workspace.get_text_document(params.text_document.uri)
        text, path = doc.source, ls.path_of(params.text_document.uri)
        try:
            out = await ls.run(_format, text, path)
        except X.Refused as e:
            ls.window_log_message(T.LogMessageParams(T.MessageType.Info, f"rdsl fmt: {e}"))
            return None
        return [] if out == text else [T.TextEdit(ls.lines(text).whole(), out)]


def _format(text: str, path: str) -> str:
    """`rdsl fmt`'s text for the document; Refused on a syntax error (the diagnostics show it)."""
    from rdsl.diagnostics import RdslError
    from rdsl.syntax.format import FormatError, format_text

    try:
        return format_text(text, path)
    except RdslError as e:
        first = e.diagnostics[0] if e.diagnostics else None
        raise X.Refused(f"{first.span}: {first.message}" if first else "the file does not parse") from None
    except FormatError as e:
        raise X.Refused(f"{e} (please report this)") from None


class _QuietRefusals(logging.Filter):
    """pygls logs every error response with its traceback; a declined request is not an error of rdsl."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        return not isinstance(exc, RequestRefused)


def run(args) -> int:
    logging.getLogger("pygls.protocol.json_rpc").addFilter(_QuietRefusals())
    ls = server(getattr(args, "max_states", None), tuple(getattr(args, "import_path", ()) or ()))
    try:
        ls.start_io()
    finally:
        ls.checks.shutdown(wait=False, cancel_futures=True)
    return 0


__all__ = ["run", "server", "uri_of"]
