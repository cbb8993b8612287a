"""`rdsl lsp`, driven as an editor drives it: a subprocess over stdio, spoken to by pygls's own client.

One server serves the module (each test opens its own documents); every request has a timeout.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import os
import re
import sys
from pathlib import Path

import pytest

pytest.importorskip("pygls")
from lsprotocol import types as T
from pygls.exceptions import JsonRpcException
from pygls.lsp.client import LanguageClient
from pygls.uris import from_fs_path

from rdsl.cli import main as rdsl

ROOT = Path(__file__).resolve().parent.parent
GAMES = ROOT / "games"
TIMEOUT = 5.0  # seconds for any one request or notification awaited
# The server is `rdsl lsp` itself (rdsl.cli.main), with its stderr, and -X importtime's list of every module
# it imports, sent to a file.
START = ("import os, sys; os.dup2(os.open(sys.argv[1], os.O_WRONLY | os.O_CREAT | os.O_TRUNC), 2); "
         "from rdsl.cli import main; sys.exit(main(['lsp']))")


CLIENT = T.ClientCapabilities(text_document=T.TextDocumentClientCapabilities(
    rename=T.RenameClientCapabilities(prepare_support=True),
    document_symbol=T.DocumentSymbolClientCapabilities(hierarchical_document_symbol_support=True)))


class Session:
    """A language server subprocess and a client, on an event loop of their own."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.stderr = folder / "server-stderr.txt"
        self.loop = asyncio.new_event_loop()
        self.client = LanguageClient("rdsl-tests", "0")
        self.published: dict[str, T.PublishDiagnosticsParams] = {}
        self.counts: dict[str, int] = {}  # publications per document
        self.client.feature(T.TEXT_DOCUMENT_PUBLISH_DIAGNOSTICS)(lambda ls, p: self._published(p))
        self.capabilities = self.run(self._start()).capabilities
        self.client.initialized(T.InitializedParams())
        self.versions: dict[str, int] = {}

    def _published(self, p: T.PublishDiagnosticsParams) -> None:
        self.published[p.uri] = p
        self.counts[p.uri] = self.counts.get(p.uri, 0) + 1

    async def _start(self):
        await self.client.start_io(sys.executable, "-X", "importtime", "-c", START, str(self.stderr),
                                   cwd=str(self.folder))
        return await self.client.initialize_async(T.InitializeParams(
            capabilities=CLIENT, process_id=os.getpid(), root_uri=from_fs_path(str(self.folder))))

    def run(self, coro, timeout: float = TIMEOUT):
        return self.loop.run_until_complete(asyncio.wait_for(coro, timeout))

    def open(self, name: str, text: str, on_disk: str | None = None) -> tuple[str, Path]:
        """Open a document (written to disk as `on_disk`, or as `text`); its URI and path."""
        path = self.folder / name
        path.write_text(text if on_disk is None else on_disk, encoding="utf-8")
        uri = from_fs_path(str(path))
        self.versions[uri] = 1
        self.client.text_document_did_open(T.DidOpenTextDocumentParams(T.TextDocumentItem(uri, "rdsl", 1, text)))
        return uri, path

    def change(self, uri: str, text: str, range_: T.Range | None = None) -> int:
        """Replace the whole text (or `range_` of it); the new version."""
        self.versions[uri] += 1
        change = (T.TextDocumentContentChangeWholeDocument(text) if range_ is None
                  else T.TextDocumentContentChangePartial(range_, text))
        self.client.text_document_did_change(T.DidChangeTextDocumentParams(
            T.VersionedTextDocumentIdentifier(self.versions[uri], uri), [change]))
        return self.versions[uri]

    def diagnostics(self, uri: str, after: int = 0) -> list[T.Diagnostic]:
        """The diagnostics published for the document's latest version (and after `after` publications)."""
        async def published():
            while ((p := self.published.get(uri)) is None or p.version != self.versions[uri]
                   or self.counts[uri] <= after):
                await asyncio.sleep(0.02)
            return list(p.diagnostics)
        return self.run(published())

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.run(self.client.shutdown_async(None))
            self.client.exit(None)
            self.run(self.client.stop())
        self.loop.close()


@pytest.fixture(scope="module")
def lsp(tmp_path_factory):
    session = Session(tmp_path_factory.mktemp("lsp"))
    yield session
    session.close()


def spot(text: str, needle: str, nth: int = 0, into: int = 0) -> T.Position:
    """The position (UTF-16 units) of the nth occurrence of `needle`, `into` characters in."""
    at = -1
    for _ in range(nth + 1):
        at = text.index(needle, at + 1)
    at += into
    line = text.count("\n", 0, at)
    start = text.rfind("\n", 0, at) + 1
    return T.Position(line, len(text[start:at].encode("utf-16-le")) // 2)


def offset(text: str, p: T.Position) -> int:
    lines = text.split("\n")
    before = sum(len(x) + 1 for x in lines[: p.line])
    units, i, line = 0, 0, lines[p.line] if p.line < len(lines) else ""
    while i < len(line) and units < p.character:
        units += len(line[i].encode("utf-16-le")) // 2
        i += 1
    return before + i


def applied(text: str, edits: list[T.TextEdit]) -> str:
    """`text` with the edits made, as an editor makes them (last first)."""
    for e in sorted(edits, key=lambda e: (e.range.start.line, e.range.start.character), reverse=True):
        text = text[: offset(text, e.range.start)] + e.new_text + text[offset(text, e.range.end):]
    return text


def check(path: Path) -> dict:
    """`rdsl check --json` of a file."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rdsl(["check", "--json", str(path)])
    return json.loads(out.getvalue())["files"][0]


def same_as_check(published: list[T.Diagnostic], path: Path) -> None:
    expected = sorted((d["line"], d["column"], d["severity"], d["message"], d["hint"])
                      for d in check(path)["diagnostics"])
    got = sorted((d.range.start.line + 1, d.range.start.character + 1,
                  "error" if d.severity == T.DiagnosticSeverity.Error else "warning",
                  d.message.split("\nhint: ")[0], d.message.split("\nhint: ")[1] if "\nhint: " in d.message else None)
                 for d in published)
    assert got == expected


def quiz() -> str:
    return (GAMES / "quiz.rdl").read_text(encoding="utf-8")


def arm() -> str:
    return (GAMES / "arm_imitation.rdl").read_text(encoding="utf-8")


def code(text: str) -> str:
    """A game's text without its comments (for counting names independently of the server)."""
    return re.sub(r"//[^\n]*", "", text)


def words(text: str, name: str, exclude_after: str = "") -> int:
    return len(re.findall(rf"(?<![\w{re.escape(exclude_after)}-]){re.escape(name)}(?![\w-])", code(text)))


# ---------------------------------------------------------------- diagnostics
def test_diagnostics_as_you_type_are_rdsl_checks(lsp):
    text = arm().replace("PlayGame(ready)", "PlayGam(ready)", 1).replace("Turn(user)", "Turn(usr)", 1)
    uri, path = lsp.open("broken_arm.rdl", text)
    published = lsp.diagnostics(uri)
    assert sum(d.severity == T.DiagnosticSeverity.Error for d in published) == 2
    assert any("unknown predicate 'PlayGam'" in d.message and "did you mean 'PlayGame'" in d.message for d in published)
    same_as_check(published, path)
    # fixed in place, as typed: one range each
    first = spot(text, "PlayGam(ready)", into=7)
    lsp.change(uri, "e", T.Range(first, first))
    text = text.replace("PlayGam(ready)", "PlayGame(ready)", 1)
    typo = spot(text, "Turn(usr)", into=7)
    lsp.change(uri, "e", T.Range(typo, typo))
    fixed = lsp.diagnostics(uri)
    path.write_text(arm(), encoding="utf-8")
    same_as_check(fixed, path)
    assert not any(d.severity == T.DiagnosticSeverity.Error for d in fixed)


def test_unsaved_text_is_checked_and_a_fix_clears_it(lsp):
    text = quiz().replace("goal q11", "goal q12")
    uri, _ = lsp.open("unsaved_quiz.rdl", text, on_disk=quiz())
    (d,) = lsp.diagnostics(uri)
    assert d.message.startswith("unknown form 'q12'") and d.range.start == spot(text, "q12", into=0)
    assert d.source == "rdsl" and d.code == "unknown-form"
    lsp.change(uri, quiz())
    assert lsp.diagnostics(uri) == []


def test_columns_are_utf16_units(lsp):
    text = ('game emoji\npredicate P = {a, b}\nl1 := P(a)\nl2 := P(b)\nsystem Ask() "ask"\nallow l1, l2: Ask()\n'
            'on turn when "🤖🤖" == "x" and Bogus == a { P := b }\n')
    uri, path = lsp.open("emoji.rdl", text)
    (d,) = lsp.diagnostics(uri)
    assert check(path)["diagnostics"][0]["column"] == 30  # characters
    assert (d.range.start.line, d.range.start.character, d.range.end.character) == (6, 31, 36)  # UTF-16 units


def test_imports_are_followed_and_read_as_the_editor_has_them(lsp):
    lib = "domain Mood = {calm, excited}\npredicate Feeling = Mood\n"
    main = ('import "mood_lib.rdl"\ngame moods\nf1 := Feeling(calm)\nf2 := Feeling(excited)\n'
            'system Soothe() "There."\nallow f1, f2: Soothe()\non system Soothe() { Feeling := calm }\n')
    lib_uri, lib_path = lsp.open("mood_lib.rdl", lib)
    main_uri, main_path = lsp.open("moods.rdl", main)
    assert lsp.diagnostics(main_uri) == []
    (there,) = locations(lsp, "definition", main_uri, spot(main, "Feeling(calm)"))
    assert there.uri == lib_uri and there.range.start == spot(lib, "Feeling")
    changes = rename(lsp, main_uri, spot(main, "Feeling := calm"), "Mind")
    assert sorted(changes) == sorted([lib_uri, main_uri])
    assert words(applied(main, changes[main_uri]), "Mind") == 3 and "predicate Mind" in applied(lib, changes[lib_uri])
    seen = lsp.counts[main_uri]
    lsp.change(lib_uri, lib.replace("= Mood", "= Moood"))  # unsaved: the importer is checked with it
    d = next(d for d in lsp.diagnostics(main_uri, after=seen) if d.related_information)
    assert d.range.start == T.Position(0, 0) and d.message.startswith("mood_lib.rdl:2:21: unknown domain 'Moood'")
    assert d.related_information[0].location.uri == lib_uri and lib_path.read_text() == lib
    assert d.related_information[0].location.range.start == spot(lib.replace("= Mood", "= Moood"), "Moood")


# ---------------------------------------------------------------- hover
def hover(lsp, uri: str, position: T.Position) -> str | None:
    result = lsp.run(lsp.client.text_document_hover_async(T.HoverParams(T.TextDocumentIdentifier(uri), position)))
    return result.contents.value if result is not None else None


def test_hover_tells_a_predicates_domain_a_forms_coverage_and_an_acts_template(lsp):
    from rdsl.compiler.compile import compile_file
    from rdsl.compiler.summary import summary

    text = quiz()
    uri, path = lsp.open("hover_quiz.rdl", text)
    info = summary(compile_file(path)[0])
    predicate = hover(lsp, uri, spot(text, "Question(robot-asked)", into=3))
    assert "predicate Question = {none, robot-asked, child-asked}" in predicate and "3 values" in predicate
    form = hover(lsp, uri, spot(text, "q06 :="))
    q06 = next(f for f in info["forms"] if f["name"] == "q06")
    assert f"coverage: {q06['coverage']:,} propositional states" in form
    assert f"relational states: {q06['states']:,} (binds ChildAnswer.score)" in form
    assert all(f"`{act}`" in form for act in q06["allowed"]) and len(q06["allowed"]) == 3
    act = hover(lsp, uri, spot(text, "Provide(Question), Request(Question)"))
    assert '"Here is a question: {{ next_q }}. Which answer is right?"' in act
    assert "system Provide(Answer)" in act and "`q02`" in act and "`q09`" in act  # allowed in
    assert hover(lsp, uri, spot(text, "// The quiz game", into=5)) is None  # a comment


def test_hover_on_a_channel_lists_every_line_and_its_rates_are_references(lsp):
    text = (ROOT / "tests" / "games" / "noisy_room.rdl").read_text()
    uri, _ = lsp.open("hover_noisy_room.rdl", text)
    shown = hover(lsp, uri, spot(text, "channel speech", into=9))
    for line in ("- error: if Room == noisy then 0.3 else 0.05", "- miss: if mood == impatient then 0.3 else 0.05",
                 "- false alarm: if Room == noisy then 0.2 else 0.01 per user turn, of Say(_)",
                 "- confuse Say(red) as Say(orange) 0.25, Say(pink) 0.1",
                 "- confidence: Beta(2, 2) right, Beta(2, 3) wrong when Room == noisy"):
        assert line in shown, shown
    gesture = hover(lsp, uri, spot(text, "channel gesture", into=9))
    assert "- miss: 0.2" in gesture and "- false alarm: 0.05 per user turn, of what it carries" in gesture
    found = locations(lsp, "references", uri, spot(text, "var mood", into=5), context=T.ReferenceContext(True))
    lines = {loc.range.start.line for loc in found}
    assert spot(text, "miss if mood").line in lines  # the miss rate reads the hidden mood


# ---------------------------------------------------------------- definition and references
def locations(lsp, method, uri: str, position: T.Position, **extra) -> list[T.Location]:
    params = {"definition": T.DefinitionParams, "references": T.ReferenceParams}[method]
    call = {"definition": lsp.client.text_document_definition_async,
            "references": lsp.client.text_document_references_async}[method]
    return lsp.run(call(params(text_document=T.TextDocumentIdentifier(uri), position=position, **extra))) or []


def test_definition_goes_to_the_declaration(lsp):
    text = quiz()
    uri, _ = lsp.open("definition_quiz.rdl", text)
    (belief,) = locations(lsp, "definition", uri, spot(text, "belief(heard)", into=8))
    assert belief.uri == uri and belief.range.start == spot(text, "heard: Answers")
    (value,) = locations(lsp, "definition", uri, spot(text, "Question := robot-asked", into=17))  # in a hyphenated name
    assert value.range.start == spot(text, "robot-asked")
    assert value.range.end.character - value.range.start.character == len("robot-asked")
    (form,) = locations(lsp, "definition", uri, spot(text, "allow q06", into=7))
    assert form.range.start == spot(text, "q06 :=")


def test_references_find_every_use(lsp):
    text = quiz()
    uri, _ = lsp.open("references_quiz.rdl", text)
    where = spot(text, "next_q := draw(Quiz)")
    every = locations(lsp, "references", uri, where, context=T.ReferenceContext(include_declaration=True))
    assert len(every) == words(text, "next_q") == 5  # the template's {{ next_q }} too
    uses = locations(lsp, "references", uri, where, context=T.ReferenceContext(include_declaration=False))
    assert len(uses) == 4 and spot(text, "var next_q") not in [u.range.start for u in uses]
    lines = text.split("\n")
    assert {lines[r.range.start.line][r.range.start.character:r.range.end.character] for r in every} == {"next_q"}


# ---------------------------------------------------------------- rename
def rename(lsp, uri: str, position: T.Position, new: str) -> dict[str, list[T.TextEdit]]:
    edit = lsp.run(lsp.client.text_document_rename_async(
        T.RenameParams(T.TextDocumentIdentifier(uri), position, new)))
    return edit.changes


def shape(path: Path) -> dict:
    """What a rename must keep: the compiled game's forms, states and allowed acts."""
    from rdsl.compiler.compile import compile_file
    from rdsl.compiler.summary import summary

    info = summary(compile_file(path)[0])
    return {"forms": [(f["coverage"], f["states"], f["allowed"], f["goal"]) for f in info["forms"]],
            "states": info["relational_states"], "acts": (len(info["system_acts"]), len(info["user_acts"]))}


@pytest.mark.parametrize("target, new, count", [
    (("predicate Question", 10), "Asking", None),  # not the act constant of Provide(Question)
    (("domain Option   = {A", 19), "OptA", None),  # a value of three enumerations, and of the table's entries
    (("var next_q", 4), "upcoming", 5),  # a variable, in a template too
    (("q11 :=", 0), "finished", 2),
])
def test_rename_changes_every_reference_and_the_game_still_checks(lsp, target, new, count):
    text = quiz()
    name = "renamed_" + new + ".rdl"
    uri, path = lsp.open(name, text)
    (needle, into) = target
    old = re.match(r"[\w-]+", text[text.index(needle) + into:]).group()
    changes = rename(lsp, uri, spot(text, needle, into=into), new)
    assert list(changes) == [uri]
    edits = changes[uri]
    expected = count if count is not None else (words(text, old, exclude_after="(") if old == "Question"
                                                 else words(text, old))
    assert len(edits) == expected and {e.new_text for e in edits} == {new}
    after = applied(text, edits)
    assert words(after, new) == expected
    path.write_text(after, encoding="utf-8")
    assert check(path)["ok"], check(path)
    before = lsp.folder / f"before_{new}.rdl"
    before.write_text(text, encoding="utf-8")
    assert shape(path) == shape(before)


def test_rename_refuses_a_taken_name_a_keyword_and_a_non_name(lsp):
    text = quiz()
    uri, _ = lsp.open("refused_quiz.rdl", text)
    at = spot(text, "predicate Question", into=10)
    for new, why in [("Greeting", "already the name of a predicate"), ("if", "keyword"), ("9x", "not a name"),
                     ("mood", "already the name of a variable")]:
        with pytest.raises(JsonRpcException) as e:
            rename(lsp, uri, at, new)
        assert e.value.code == -32803 and why in e.value.message
    with pytest.raises(JsonRpcException, match="no name of the game here"):
        rename(lsp, uri, spot(text, "// The quiz game", into=4), "x")
    prepared = lsp.run(lsp.client.text_document_prepare_rename_async(
        T.PrepareRenameParams(T.TextDocumentIdentifier(uri), at)))
    assert prepared.placeholder == "Question" and prepared.range.start == at
    assert "predicate Question" in hover(lsp, uri, at)  # the server is still there


# ---------------------------------------------------------------- completion, symbols, formatting
def complete(lsp, uri: str, position: T.Position) -> set[str]:
    result = lsp.run(lsp.client.text_document_completion_async(
        T.CompletionParams(T.TextDocumentIdentifier(uri), position)))
    return {item.label for item in (result.items if hasattr(result, "items") else result)}


def test_completion_offers_what_fits_even_in_a_half_typed_line(lsp):
    text = quiz()
    uri, _ = lsp.open("complete_quiz.rdl", text)
    lsp.diagnostics(uri)
    for typed, wanted, unwanted in [
        ("allow q01: ", {"Salutation", "Provide", "Request"}, {"Smile", "q01"}),
        ("q12 := Greeting(", {"unprovided", "provided", "_"}, {"robot-asked", "Salutation"}),
        ("q12 := SubGame(none, ", {"unknown", "robot", "child", "wish"}, {"none"}),
        ("allow ", {"q01", "q11"}, {"Provide"}),
        ("on user ", {"Say", "Smile", "Quit"}, {"Salutation"}),
        ("on turn when ChildAnswer.", {"status", "score", "requests"}, {"asker"}),
    ]:
        half = text + typed  # does not parse: the names come from the last text that did
        lsp.change(uri, half)
        labels = complete(lsp, uri, spot(half, typed, into=len(typed)))
        assert wanted <= labels and not unwanted & labels, (typed, labels)


def test_document_symbols_outline_the_game(lsp):
    text = quiz()
    uri, _ = lsp.open("symbols_quiz.rdl", text)
    result = lsp.run(lsp.client.text_document_document_symbol_async(
        T.DocumentSymbolParams(T.TextDocumentIdentifier(uri))))
    names = [s.name for s in result]
    assert names[:2] == ["quiz", "Quiz"] and "user model" in names and "reward" in names
    assert [n for n in names if re.fullmatch(r"q\d\d", n)] == [f"q{k:02d}" for k in range(1, 12)]
    subgame = next(s for s in result if s.name == "SubGame")
    assert subgame.kind == T.SymbolKind.Struct and [c.name for c in subgame.children] == ["asker", "wish", "rounds"]
    lines = text.split("\n")
    for s in result:
        if s.kind in (T.SymbolKind.Struct, T.SymbolKind.Class, T.SymbolKind.Function, T.SymbolKind.Enum):
            r = s.selection_range
            assert lines[r.start.line][r.start.character:r.end.character] == s.name
            assert (s.range.start.line, s.range.start.character) <= (r.start.line, r.start.character)


def test_formatting_is_rdsl_fmt(lsp):
    messy = re.sub(r"(\S) {2,}(=|:=|\")", r"\1 \2", quiz())
    assert messy != quiz()
    uri, path = lsp.open("messy_quiz.rdl", messy)
    edits = lsp.run(lsp.client.text_document_formatting_async(T.DocumentFormattingParams(
        T.TextDocumentIdentifier(uri), T.FormattingOptions(4, True))))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert rdsl(["fmt", str(path)]) == 0
    assert applied(messy, edits) == out.getvalue() == quiz()
    lsp.change(uri, quiz())
    assert list(lsp.run(lsp.client.text_document_formatting_async(T.DocumentFormattingParams(
        T.TextDocumentIdentifier(uri), T.FormattingOptions(4, True))))) == []
    lsp.change(uri, quiz() + "\nallow q01: ")  # a syntax error: nothing to format, and no error
    assert lsp.run(lsp.client.text_document_formatting_async(T.DocumentFormattingParams(
        T.TextDocumentIdentifier(uri), T.FormattingOptions(4, True)))) is None


def test_capabilities(lsp):
    c = lsp.capabilities
    assert c.hover_provider and c.definition_provider and c.references_provider and c.document_symbol_provider
    assert c.rename_provider.prepare_provider and c.completion_provider and c.document_formatting_provider


# ---------------------------------------------------------------- startup, shutdown
def test_nothing_the_server_does_imports_pgmpy(lsp):
    text = arm()
    uri, _ = lsp.open("imports_arm.rdl", text)
    lsp.diagnostics(uri)
    assert "coverage" in hover(lsp, uri, spot(text, "l11 :="))
    rename(lsp, uri, spot(text, "l11 :="), "l11b")
    imported = [line.split("|")[-1].strip() for line in lsp.stderr.read_text().splitlines() if "import time:" in line]
    assert "rdsl.compiler.compile" in imported and "rdsl.faces.lsp.features" in imported  # the list is complete
    assert not [m for m in imported if m.split(".")[0] == "pgmpy"]


def test_shutdown_and_exit(tmp_path):
    session = Session(tmp_path)
    try:
        assert session.run(session.client.shutdown_async(None)) is None
        session.client.exit(None)

        async def ended():
            return await session.client._server.wait()
        assert session.run(ended()) == 0
    finally:
        session.close()


# ---------------------------------------------------------------- the editor's files
EDITORS = ROOT / "editors"


def test_the_vscode_extension_starts_rdsl_lsp_with_its_grammar():
    manifest = json.loads((EDITORS / "vscode" / "package.json").read_text())
    (grammar,) = manifest["contributes"]["grammars"]
    (language,) = manifest["contributes"]["languages"]
    tm = json.loads((EDITORS / "vscode" / grammar["path"]).read_text())
    assert tm["scopeName"] == grammar["scopeName"] == "source.rdsl"
    assert grammar["language"] == language["id"] and language["extensions"] == [".rdl"]
    json.loads((EDITORS / "vscode" / language["configuration"]).read_text())
    script = (EDITORS / "vscode" / manifest["main"]).read_text()
    assert '["rdsl", "lsp"]' in script and manifest["contributes"]["configuration"]["properties"][
        "rdsl.server.command"]["default"] == ["rdsl", "lsp"]


def test_the_textmate_grammar_knows_every_keyword():
    tm = json.loads((EDITORS / "vscode" / "syntaxes" / "rdsl.tmLanguage.json").read_text())
    listed = set()
    for pattern in tm["repository"]["keywords"]["patterns"]:
        alternatives = re.fullmatch(r"\\b\(\?:([a-z|]+)\)\\b", pattern["match"]).group(1)
        listed |= set(alternatives.split("|"))
    lark = (ROOT / "grammar" / "rdsl.lark").read_text()
    words = set(re.findall(r'"([a-z]+)"', lark)) | set(re.findall(r"/(\w+)\(\?!", lark))  # and the word operators
    assert {"and", "or", "not", "in", "game", "allow"} <= words
    assert words <= listed, sorted(words - listed)


# ---------------------------------------------------------------- the index, without the protocol
@pytest.mark.parametrize("game", ["arm_imitation", "quiz", "wayfinding"])
def test_the_index_finds_every_name_of_a_game(game, tmp_path):
    """Every symbol renamed at once, from the index's occurrences alone: the game still compiles, to the
    same forms, states and acts. A use the index missed would be an unknown name."""
    from rdsl.faces.lsp.analysis import analyse

    path = GAMES / f"{game}.rdl"
    text = path.read_text(encoding="utf-8")
    a = analyse(str(path), text)
    assert a.game is not None and len(a.index.declared) > 40
    assert not a.index.shared or game == "wayfinding"  # only a template's names are left out
    new = {key: f"z{k}_{key[0]}" for k, key in enumerate(a.index.declared) if key not in a.index.shared}
    lines = text.split("\n")
    spots = sorted(((o.line, o.column, o.end, new[o.key]) for o in a.index.occurrences if o.key in new), reverse=True)
    for line, column, end, name in spots:  # the last first, so each spot is where the index saw it
        lines[line - 1] = lines[line - 1][: column - 1] + name + lines[line - 1][end - 1:]
    renamed = "\n".join(lines)
    assert all(re.search(rf"\b{name}\b", renamed) for name in new.values())  # each declaration, at least
    out = tmp_path / f"{game}.rdl"
    out.write_text(renamed, encoding="utf-8")
    assert check(out)["ok"], check(out)["diagnostics"][:3]
    after, before = shape(out), shape(path)
    assert (after["states"], after["acts"]) == (before["states"], before["acts"])
    assert [(c, s, len(allowed), g) for c, s, allowed, g in after["forms"]] == [
        (c, s, len(allowed), g) for c, s, allowed, g in before["forms"]]
