"""Text to AST: the one Lark parser over grammar/rdsl.lark, and import resolution."""

from __future__ import annotations

import functools
import os
import re
import threading
from dataclasses import dataclass
from pathlib import Path

from lark import Lark, Token, Transformer, v_args
from lark.exceptions import UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken, VisitError

from rdsl.diagnostics import Diagnostic, RdslError, Sources
from rdsl.errors import RdslUserError
from rdsl.syntax import ast as A
from rdsl.syntax.expand import expand

MAX_FILE_BYTES = 4 * 1024 * 1024
MAX_IMPORTS = 64
MAX_DIGITS = 100  # digits in one number literal (Python refuses int() over 4300)
_STRING = re.compile(r'"(\\.|[^"\\\n])*"')  # the grammar's STRING

# Words for the terminals lark names in "expected" sets.
_TERMINAL_WORDS = {
    "NAME": "a name",
    "INT": "a whole number",
    "DECIMAL": "a decimal number",
    "STRING": 'a string ("…")',
    "AND": "'∧' (or '&')",
    "OR": "'∨' (or '|')",
    "NOT": "'not'",
    "COMPARE": "a comparison (==, !=, <, <=, >, >=)",
    "_IN": "'in'",
    "PLUS": "'+'",
    "MINUS": "'-'",
    "MULOP": "'*', '/' or '%'",
    "CPT_NUMBER": "a number of a range (a row's key)",
    "CPT_PROBABILITY": "a probability",
    "$END": "the end of the file",
}


def grammar_path() -> Path:
    """The grammar: inside the installed package, or at the top of a source checkout."""
    here = Path(__file__).resolve().parent.parent
    for candidate in (here / "_grammar" / "rdsl.lark", here.parent / "grammar" / "rdsl.lark"):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError("rdsl grammar not found (expected rdsl/_grammar/rdsl.lark or grammar/rdsl.lark)")


@functools.cache
def _lark() -> Lark:
    return Lark(
        grammar_path().read_text(encoding="utf-8"),
        parser="lalr",
        propagate_positions=True,
        maybe_placeholders=False,
    )


def _describe_terminal(name: str) -> str:
    if name in _TERMINAL_WORDS:
        return _TERMINAL_WORDS[name]
    try:
        pattern = _lark().get_terminal(name).pattern
    except KeyError:
        return name.lower()
    if pattern.type == "str":
        return f"'{pattern.value}'"
    return name.lower()


def _token_words(tok: Token) -> str:
    """The token that was found, once: "name 'foo'", "number 3", "':='"."""
    numbers = ("INT", "DECIMAL", "CPT_NUMBER", "CPT_PROBABILITY")  # the last two: where a CPT row's are looked for
    kind = {"NAME": "name ", "STRING": "string ", **dict.fromkeys(numbers, "number ")}.get(tok.type, "")
    return f"{kind}{str(tok)!r}"


def _expected_words(expected: set[str]) -> str:
    words = sorted({_describe_terminal(t) for t in expected if not t.startswith("__")})
    if not words:
        return ""
    if len(words) > 8:
        words = [*words[:8], "…"]
    return ", ".join(words)


_COMPARISONS = {">=", "<=", "<", ">", "==", "!=", ".."}
FORM_COMPARISON_HINT = ("forms group states by values: give the groups a predicate of their own, e.g. "
                        "'predicate Many = {few, many}', set it in a rule ('Many := if Count >= 5 then many else few') "
                        "and write 'Many(many)' in the form")


def _in_form_argument(text: str, line: int, column: int) -> bool:
    """Whether a position is inside the parentheses of a literal in a form (`name := Pred(…`)."""
    lines = text.splitlines()
    if not 1 <= line <= len(lines):
        return False
    before = lines[line - 1][:column - 1]
    head = re.match(r"[A-Za-z_][\w-]*[ \t]*:=", before)  # a form is declared at the start of a line
    return head is not None and re.search(r"[A-Za-z_][\w-]*\([^()]*$", before[head.end():]) is not None


def _stray_within(text: str, line: int, column: int) -> int | None:
    """The column of a `within` that the position follows, right after an act's `)` or string with no
    `invokes` before it (`system A() within 3`), or None."""
    lines = text.splitlines()
    if not 1 <= line <= len(lines):
        return None
    before = lines[line - 1][:column - 1]
    m = re.search(r'[)"]\s*(within)\s*$', before)
    return m.start(1) + 1 if m is not None and "invokes" not in before else None


def _syntax_diagnostic(err: UnexpectedInput, path: str, text: str) -> Diagnostic:
    line, column = max(1, err.line), max(1, err.column)
    if isinstance(err, UnexpectedToken) and err.token.type == "$END":
        lines = text.splitlines() or [""]
        line, column = len(lines), len(lines[-1]) + 1
    span = A.Span(path, line, column, line, column + 1)
    if isinstance(err, UnexpectedCharacters):
        pos = err.pos_in_stream
        assert pos is not None  # lark's UnexpectedCharacters always sets it (only its base class types it Optional)
        char = text[pos] if 0 <= pos < len(text) else "?"
        unterminated = char == '"' and not _STRING.match(text, pos)
        msg = "unterminated string" if unterminated else f"unexpected character {char!r}"
        exp = _expected_words(set(err.allowed or ()))
        if unterminated:
            exp = 'a closing \'"\' on the same line'  # a string cannot span lines
    elif isinstance(err, UnexpectedToken):
        tok = err.token
        if tok.type == "$END":
            msg = "unexpected end of file"
        else:
            msg = f"unexpected {_token_words(tok)}"
            span = A.Span(path, line, column, line, column + max(1, len(str(tok))))
        exp = _expected_words(set(err.expected or ()))
        within = _stray_within(text, line, column)
        if within is not None:
            return Diagnostic("error", "'within' bounds an invocation: it follows 'invokes GAME(…)'",
                              A.Span(path, line, within, line, within + 6),
                              "write 'system Play() invokes quiz within 30'", code="syntax")
        if str(tok) in _COMPARISONS and _in_form_argument(text, line, column):
            return Diagnostic("error", f"a form cannot compare numbers: a form's argument is a value, a bound field "
                                       f"or '_', not '{tok}'", span, FORM_COMPARISON_HINT, code="syntax")
    elif isinstance(err, UnexpectedEOF):
        msg = "unexpected end of file"
        exp = _expected_words(set(err.expected or ()))
    else:  # pragma: no cover - lark has no other kinds today
        msg, exp = "syntax error", ""
    return Diagnostic("error", msg, span, f"expected {exp}" if exp else None, code="syntax")


def decode_source(data: bytes, path: str) -> str:
    """UTF-8 text, or a diagnostic at the first byte that is not."""
    if data.startswith(b"\xef\xbb\xbf"):  # a UTF-8 byte order mark, as some editors write
        data = data[3:]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        before = data[: e.start].decode("utf-8", errors="replace")
        line = before.count("\n") + 1
        column = len(before) - (before.rfind("\n") + 1) + 1
        raise RdslError(
            [Diagnostic("error", f"the file is not UTF-8 text (byte 0x{data[e.start]:02x})",
                        A.Span(path, line, column, line, column + 1), code="encoding")]
        ) from None


@dataclass(frozen=True)
class Comment:
    """A comment as written (`// …` or `# …`), where it starts, and whether it has a line to itself."""

    text: str
    line: int
    column: int
    own_line: bool


class _CommentSink(threading.local):
    tokens: list | None = None


_COMMENT_SINK = _CommentSink()


def _collect_comment(tok: Token) -> Token:
    if _COMMENT_SINK.tokens is not None:
        _COMMENT_SINK.tokens.append(tok)
    return tok


@functools.cache
def _lark_with_comments() -> Lark:
    """The same parser, with a lexer callback that records every comment (for `rdsl fmt`)."""
    return Lark(
        grammar_path().read_text(encoding="utf-8"),
        parser="lalr",
        propagate_positions=True,
        maybe_placeholders=False,
        lexer_callbacks={"COMMENT": _collect_comment},
    )


def parse_text(text: str, path: str = "<string>") -> A.Module:
    """Parse one file's text (imports are not followed)."""
    return _parse(text, path, _lark())


def parse_text_with_comments(text: str, path: str = "<string>") -> tuple[A.Module, list[Comment]]:
    """Parse one file's text as parse_text does, and also return its comments in source order."""
    _COMMENT_SINK.tokens = []
    try:
        module = _parse(text, path, _lark_with_comments())
        tokens = _COMMENT_SINK.tokens
    finally:
        _COMMENT_SINK.tokens = None
    lines = text.split("\n")  # lark counts lines by "\n" alone
    comments = []
    for tok in tokens:
        before = lines[tok.line - 1][: tok.column - 1] if tok.line <= len(lines) else ""
        comments.append(Comment(str(tok).rstrip(), tok.line, tok.column, before.strip() == ""))
    comments.sort(key=lambda c: (c.line, c.column))
    return module, comments


def _limit(path: str, message: str) -> RdslError:
    return RdslError([Diagnostic("error", message, A.Span(path, 1, 1, 1, 2), code="limit")])


def _parse(text: str, path: str, lark: Lark) -> A.Module:
    if len(text.encode("utf-8", errors="replace")) > MAX_FILE_BYTES:
        raise _limit(path, f"the file is larger than the limit of {MAX_FILE_BYTES // (1024 * 1024)} MiB")
    too_deep = "the file nests too deeply to parse"
    try:
        tree = lark.parse(text)
    except UnexpectedInput as e:
        raise RdslError([_syntax_diagnostic(e, path, text)]) from None
    except RecursionError:
        raise _limit(path, too_deep) from None
    try:
        items = _ToAst(path).transform(tree)
    except VisitError as e:
        if isinstance(e.orig_exc, RdslError):
            raise e.orig_exc from None
        if isinstance(e.orig_exc, RecursionError):  # lark wraps it when it happens inside a rule
            raise _limit(path, too_deep) from None
        raise
    except RecursionError:
        raise _limit(path, too_deep) from None
    return A.Module(path, tuple(items))


@dataclass(frozen=True)
class Program:
    """A game file with its imports resolved: every item in order, imports first."""

    path: str
    items: tuple[A.Item, ...]
    sources: Sources


class SourceRefused(RdslUserError):
    """A file a game may not read; the message says why."""


class _TooLarge(SourceRefused):
    pass


def read_source(file: Path, allowed: tuple[Path, ...]) -> bytes:
    """The bytes of a game file, under the rules every file a game reads obeys: a regular file whose
    name ends in `.rdl`, inside one of the `allowed` folder trees (symbolic links resolved), read to at
    most MAX_FILE_BYTES whatever `stat` says, without waiting on a FIFO or a device."""
    import stat as st

    real = file.resolve()
    if real.suffix != ".rdl" or file.suffix != ".rdl":
        raise SourceRefused("only files whose names end in .rdl are read")
    if not any(real == root or root in real.parents for root in allowed):
        where = " or ".join(str(a) for a in allowed)
        raise SourceRefused(f"it is outside {where} (name another folder with --import-path)")
    fd = os.open(real, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    try:
        if not st.S_ISREG(os.fstat(fd).st_mode):
            raise SourceRefused("it is not a regular file")
        chunks, size = [], 0
        while size <= MAX_FILE_BYTES:
            chunk = os.read(fd, min(1 << 20, MAX_FILE_BYTES + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > MAX_FILE_BYTES:
            raise _TooLarge(f"the file is larger than the limit of {MAX_FILE_BYTES // (1024 * 1024)} MiB")
        return b"".join(chunks)
    finally:
        os.close(fd)


def load_program(path: str | Path, text: str | None = None, import_path: tuple[str | Path, ...] = (),
                 replaced: dict[str, str] | None = None) -> Program:
    """Read a game file and the files it imports, depth first, each once. Imports are confined to the
    game's own folder tree and the folders of `import_path` (docs/language.md, section 1). `replaced`
    gives the text of files by the names diagnostics call them (a game with numbers set, for one run)."""
    sources = Sources()
    items: list[A.Item] = []
    done: set[Path] = set()

    def visit(file: Path, display: str, stack: tuple[Path, ...], given: str | None, at: A.Span | None) -> None:
        real = file.resolve()
        if real in stack:
            chain = " -> ".join(p.name for p in (*stack, real))
            raise RdslError([Diagnostic("error", f"import cycle: {chain}", at or A.NOWHERE, code="import-cycle")])
        if real in done:
            return
        if len(done) >= MAX_IMPORTS:
            raise RdslError([Diagnostic("error", f"more than {MAX_IMPORTS} imported files", at or A.NOWHERE,
                                        code="limit")])
        if given is None and replaced and display in replaced:
            given = replaced[display]
        if given is None:
            try:
                data = read_source(file, allowed)
            except _TooLarge as e:
                raise RdslError([Diagnostic("error", str(e), A.Span(display, 1, 1, 1, 2), code="limit")]) from None
            except SourceRefused as e:
                if at is None:
                    raise RdslError([Diagnostic("error", f"cannot read {display}: {e}", A.Span(display, 0, 0, 0, 0),
                                                code="io")]) from None
                raise RdslError([Diagnostic("error", f"cannot import {display!r}: {e}", at,
                                            code="import-refused")]) from None
            except OSError as e:
                reason = e.strerror or str(e)
                if at is None:
                    raise RdslError([Diagnostic("error", f"cannot read {display}: {reason}",
                                                A.Span(display, 0, 0, 0, 0), code="io")]) from None
                raise RdslError([Diagnostic("error", f"cannot import {display!r}: {reason}", at,
                                            code="import-missing")]) from None
            text_ = decode_source(data, display)
        else:
            text_ = given
        sources.texts[display] = text_
        module = parse_text(text_, display)
        for item in module.items:
            if isinstance(item, A.ImportDecl):
                if "\0" in item.path:
                    raise RdslError([Diagnostic("error", "an import path cannot hold a NUL character", item.span,
                                                code="import-refused")])
                target = real.parent / item.path
                visit(target, _display(target.resolve(), item.path, display), (*stack, real), None, item.span)
        done.add(real)
        items.extend(i for i in module.items if not isinstance(i, A.ImportDecl))

    root = Path(path)
    if "\0" in str(path):
        raise RdslError([Diagnostic("error", "a file name cannot hold a NUL character", A.NOWHERE, code="io")])
    allowed = tuple(dict.fromkeys([root.resolve().parent, *(Path(p).resolve() for p in import_path)]))
    try:
        visit(root, str(path), (), text, None)
        expanded = expand(tuple(items))  # templates become ordinary declarations (rdsl/syntax/expand.py)
    except RdslError as e:
        e.sources = sources  # type: ignore[attr-defined]  # so a syntax error can quote its line
        raise
    return Program(str(path), expanded, sources)


def _display(target: Path, written: str, importer: str) -> str:
    try:
        return str(target.relative_to(Path.cwd()))
    except ValueError:
        return str(target)


# ---------------------------------------------------------------- transformer
def _span(path: str, meta) -> A.Span:
    if getattr(meta, "empty", True):
        return A.NOWHERE
    return A.Span(path, meta.line, meta.column, meta.end_line, meta.end_column)


def _tok_span(path: str, tok: Token) -> A.Span:
    assert tok.line is not None and tok.column is not None  # lark types them Optional; its lexer always sets them
    return A.Span(path, tok.line, tok.column, tok.end_line or tok.line, tok.end_column or tok.column + len(tok))


def _unquote(tok: str) -> str:
    body = tok[1:-1]
    return body.replace('\\"', '"').replace("\\n", "\n").replace("\\\\", "\\")


@v_args(meta=True)
class _ToAst(Transformer):
    def __init__(self, path: str):
        super().__init__()
        self.path = path

    def _s(self, meta) -> A.Span:
        return _span(self.path, meta)

    # -- top level
    def start(self, meta, items):
        return items

    def game_decl(self, meta, c):
        return A.GameDecl(str(c[0]), _unquote(c[1]) if len(c) > 1 else None, self._s(meta))

    def import_decl(self, meta, c):
        return A.ImportDecl(_unquote(c[0]), self._s(meta))

    # -- numbers
    def _int(self, tok: Token) -> int:
        if len(tok) > MAX_DIGITS:
            raise RdslError([Diagnostic("error", f"a number of {len(tok)} digits is over the limit of {MAX_DIGITS}",
                                        _tok_span(self.path, tok), code="limit")])
        return int(tok)

    def number(self, meta, c):
        tok = c[0]
        if tok.type == "INT":
            return self._int(tok)
        if len(tok) > MAX_DIGITS + 1:
            self._int(Token("INT", str(tok).replace(".", ""), line=tok.line, column=tok.column,
                            end_line=tok.end_line, end_column=tok.end_column))
        return float(tok)

    def signed(self, meta, c):
        if len(c) == 2:
            return -c[1]
        return c[0]

    # -- domains
    def domain_decl(self, meta, c):
        return A.DomainDecl(str(c[0]), c[1], self._s(meta))

    def enum_domain(self, meta, c):
        return A.EnumDomain(tuple(c[0]), self._s(meta))

    def name_list(self, meta, c):
        return [str(t) for t in c]

    def range_domain(self, meta, c):
        return A.RangeDomain(c[0], c[1], c[2] if len(c) > 2 else None, self._s(meta))

    def seq_domain(self, meta, c):
        lo, hi = c[1]
        return A.SeqDomain(c[0], lo, hi, self._s(meta))

    def seq_exact(self, meta, c):
        return (self._int(c[0]), self._int(c[0]))

    def seq_upto(self, meta, c):
        return (0, self._int(c[0]))

    def seq_between(self, meta, c):
        return (self._int(c[0]), self._int(c[1]))

    def domain_ref(self, meta, c):
        return A.DomainRef(str(c[0]), self._s(meta))

    # -- predicates
    def predicate_single(self, meta, c):
        return A.PredicateDecl(str(c[0]), (A.FieldDecl("value", c[1], self._s(meta)),), True, self._s(meta))

    def predicate_fields(self, meta, c):
        return A.PredicateDecl(str(c[0]), tuple(c[1:]), False, self._s(meta))

    def field(self, meta, c):
        return A.FieldDecl(str(c[0]), c[1], self._s(meta))

    # -- forms
    def form_decl(self, meta, c):
        return A.FormDecl(str(c[0]), c[1], self._s(meta))

    def goal_decl(self, meta, c):
        return A.GoalDecl(str(c[0]), _tok_span(self.path, c[0]))

    def disjunction(self, meta, c):
        parts = [p for p in c if not isinstance(p, Token)]
        return A.Or(tuple(parts), self._s(meta))

    def conjunction(self, meta, c):
        parts = [p for p in c if not isinstance(p, Token)]
        return A.And(tuple(parts), self._s(meta))

    def form_ref(self, meta, c):
        return A.FormRef(str(c[0]), self._s(meta))

    def literal(self, meta, c):
        return A.Literal(str(c[0]), tuple(c[1:]), _tok_span(self.path, c[0]))

    def arg_name(self, meta, c):
        return A.ArgName(str(c[0]), self._s(meta))

    def arg_free(self, meta, c):
        return A.ArgFree(self._s(meta))

    def arg_number(self, meta, c):
        return A.ArgNumber(c[0], self._s(meta))

    # -- acts
    def system_side(self, meta, c):
        return "system"

    def user_side(self, meta, c):
        return "user"

    def act_decl(self, meta, c):
        side, name = c[0], c[1]
        params: tuple = ()
        template = None
        invokes = None
        for x in c[2:]:
            if isinstance(x, Token) and x.type == "STRING":
                template = _unquote(x)
            elif isinstance(x, list):
                params = tuple(x)
            elif isinstance(x, A.Invocation):
                invokes = x
        return A.ActDecl(side, str(name), params, template, self._s(meta), invokes)

    def invocation(self, meta, c):
        args = tuple(x for x in c[1:] if isinstance(x, A.InvokeArg))
        within = next((x for x in c[1:] if not isinstance(x, A.InvokeArg)), None)
        return A.Invocation(str(c[0]), args, within, self._s(meta))

    def invoke_arg(self, meta, c):
        return A.InvokeArg(str(c[0]), c[1], self._s(meta))

    def act_params(self, meta, c):
        return list(c)

    def param_const(self, meta, c):
        return A.ParamConst(str(c[0]), self._s(meta))

    def param_typed(self, meta, c):
        return A.ParamTyped(str(c[0]), c[1], self._s(meta))

    def act_pattern(self, meta, c):
        args = tuple(c[1]) if len(c) > 1 else ()
        return A.ActPattern(str(c[0]), args, self._s(meta))

    def act_any(self, meta, c):
        return A.ActPattern(A.ANY_ACT, (), self._s(meta))

    def pattern_args(self, meta, c):
        return list(c)

    def pat_name(self, meta, c):
        return A.PatName(str(c[0]), self._s(meta))

    def pat_any(self, meta, c):
        return A.PatAny(None, self._s(meta))

    def pat_typed(self, meta, c):
        return A.PatTyped(str(c[0]), c[1], self._s(meta))

    def pat_any_typed(self, meta, c):
        return A.PatAny(c[0], self._s(meta))

    def pat_number(self, meta, c):
        return A.PatNumber(c[0], self._s(meta))

    def act_patterns(self, meta, c):
        return tuple(p for p in c if not isinstance(p, Token))

    def act_list(self, meta, c):
        return tuple(c)

    def allow_decl(self, meta, c):
        forms = [t for t in c if isinstance(t, Token)]
        return A.AllowDecl(tuple(str(f) for f in forms), c[-1], self._s(meta),
                           tuple(_tok_span(self.path, f) for f in forms))

    # -- variables
    def const_decl(self, meta, c):
        return A.ConstDecl(str(c[0]), c[1], self._s(meta))

    def table_decl(self, meta, c):
        return A.TableDecl(str(c[0]), c[1], c[2], tuple(c[3:]), self._s(meta))

    def table_entry(self, meta, c):
        return A.TableEntry(str(c[0]), c[1], self._s(meta))

    def var_decl(self, meta, c):
        return A.VarDecl(str(c[0]), c[1], c[2] if len(c) > 2 else None, self._s(meta))

    def param_decl(self, meta, c):
        return A.ParamDecl(str(c[0]), c[1], c[2] if len(c) > 2 else None, self._s(meta))

    def outcome_decl(self, meta, c):
        if len(c) < 3:
            raise RdslError([Diagnostic("error", f"the outcome '{c[0]}' has no value", self._s(meta),
                                        f"write 'outcome {c[0]}: DOMAIN = EXPR': the value is evaluated when the "
                                        "dialogue ends", code="syntax")])
        return A.OutcomeDecl(str(c[0]), c[1], c[2], self._s(meta))

    # -- sub-games and baselines
    def subgame_decl(self, meta, c):
        return A.SubgameDecl(str(c[0]), _unquote(c[1]), self._s(meta))

    def baseline_decl(self, meta, c):
        return A.BaselineDecl(str(c[0]), tuple(c[1:]), self._s(meta))

    def baseline_line(self, meta, c):
        return A.BaselineLine(c[0], c[1] if len(c) > 1 else None, self._s(meta))

    # -- rules and statements
    def rule_decl(self, meta, c):
        trigger, rest = c[0], c[1:]
        when = rest[0] if len(rest) == 2 else None
        return A.RuleDecl(trigger, when, rest[-1], self._s(meta))

    def trigger_act(self, meta, c):
        return A.TriggerAct(c[0], c[1], self._s(meta))

    def trigger_turn(self, meta, c):
        return A.TriggerTurn(self._s(meta))

    def trigger_start(self, meta, c):
        return A.TriggerStart(self._s(meta))

    def block(self, meta, c):
        return tuple(c)

    def assign(self, meta, c):
        target, field = c[0]
        return A.Assign(target, field, c[1], self._s(meta))

    def target(self, meta, c):
        return (str(c[0]), str(c[1]) if len(c) > 1 else None)

    def if_stmt(self, meta, c):
        orelse: tuple = ()
        if len(c) > 2:
            orelse = c[2] if isinstance(c[2], tuple) else (c[2],)
        return A.If(c[0], c[1], orelse, self._s(meta))

    def choose_stmt(self, meta, c):
        return A.Choose(tuple(c), self._s(meta))

    def choice(self, meta, c):
        body = c[1] if isinstance(c[1], tuple) else (c[1],)
        return A.Choice(c[0], body, self._s(meta))

    def maybe_stmt(self, meta, c):
        return A.Maybe(c[0], c[1], c[2] if len(c) > 2 else (), self._s(meta))

    def let_stmt(self, meta, c):
        return A.Let(str(c[0]), c[1], self._s(meta))

    def for_stmt(self, meta, c):
        return A.For(str(c[0]), c[1], c[2], self._s(meta))

    def say_stmt(self, meta, c):
        name, args = c[0]
        return A.Say(name, args, self._s(meta))

    def act_call(self, meta, c):
        return (str(c[0]), tuple(c[1:]))

    def reset_stmt(self, meta, c):
        return A.Reset(str(c[0]), self._s(meta))

    # -- expressions
    def _fold(self, meta, c):
        left = c[0]
        for i in range(1, len(c), 2):
            op = str(c[i])
            op = {"∧": "and", "&": "and", "∨": "or", "|": "or"}.get(op, op)
            left = A.Binary(op, left, c[i + 1], self._s(meta))
        return left

    or_expr = and_expr = comparison = sum = product = _fold

    def if_expr(self, meta, c):
        return A.IfExpr(c[0], c[1], c[2], self._s(meta))

    def in_op(self, meta, c):
        return A.Binary("in", c[0], c[1], self._s(meta))

    def not_in_op(self, meta, c):
        return A.Binary("not in", c[0], c[2], self._s(meta))

    def not_op(self, meta, c):
        return A.Unary("not", c[1], self._s(meta))

    def neg(self, meta, c):
        return A.Unary("-", c[1], self._s(meta))

    def index(self, meta, c):
        return A.Index(c[0], c[1], self._s(meta))

    def slice_both(self, meta, c):
        return A.Slice(c[0], c[1], c[2], self._s(meta))

    def slice_high(self, meta, c):
        return A.Slice(c[0], None, c[1], self._s(meta))

    def slice_low(self, meta, c):
        return A.Slice(c[0], c[1], None, self._s(meta))

    def num(self, meta, c):
        return A.Num(c[0], self._s(meta))

    def attr(self, meta, c):
        return A.Attr(c[0], str(c[1]), self._s(meta))

    def string(self, meta, c):
        return A.Str(_unquote(c[0]), self._s(meta))

    def name(self, meta, c):
        return A.Name(str(c[0]), self._s(meta))

    def call(self, meta, c):
        return A.Call(str(c[0]), tuple(c[1:]), self._s(meta))

    def list(self, meta, c):
        return A.ListExpr(tuple(c), self._s(meta))

    def tuple(self, meta, c):
        return A.TupleExpr(tuple(c), self._s(meta))

    # -- user model
    def user_decl(self, meta, c):
        coherence = silence = otherwise = None
        coherence_span = A.NOWHERE
        responses, on_start, variables, notices, params = [], (), [], [], []
        _once(c, _USER_ONCE, "the user model")
        for kind, value, span in c:
            if kind == "coherence":
                coherence, coherence_span = value, span
            elif kind == "silence":
                silence = value
            elif kind == "respond":
                responses.append(value)
            elif kind == "otherwise":
                otherwise = value
            elif kind == "start":
                on_start = value
            elif kind == "var":
                variables.append(value)
            elif kind == "notice":
                notices.append(value)
            elif kind == "param":
                params.append(value)
        return A.UserModel(coherence, silence, tuple(responses), otherwise, on_start, self._s(meta), coherence_span,
                           tuple(variables), tuple(notices), tuple(params))

    def coherence(self, meta, c):
        return ("coherence", c[0], self._s(meta))

    def silence(self, meta, c):
        return ("silence", c[0], self._s(meta))

    def respond(self, meta, c):
        when = c[1] if len(c) == 3 else None
        return ("respond", A.Respond(c[0], when, c[-1], self._s(meta)), self._s(meta))

    def otherwise(self, meta, c):
        return ("otherwise", c[0], self._s(meta))

    def user_start(self, meta, c):
        return ("start", c[0], self._s(meta))

    def user_notice(self, meta, c):
        when = c[1] if len(c) == 3 else None
        return ("notice", A.Respond(c[0], when, c[-1], self._s(meta)), self._s(meta))

    def user_var(self, meta, c):
        return ("var", c[0], self._s(meta))

    def user_param(self, meta, c):
        return ("param", c[0], self._s(meta))

    # -- channels
    def channel_decl(self, meta, c):
        lines: dict = {"error": (None, A.NOWHERE), "miss": (None, A.NOWHERE), "alarm": (None, None),
                       "confidence": ((None, None), None)}
        carries: tuple = ()
        confusions: list = []
        confidences: list = []
        _once([x for x in c[1:] if not (x[0] == "confidence" and x[1].when is not None)], _CHANNEL_ONCE,
              f"channel '{c[0]}'")
        for kind, value, span in c[1:]:
            if kind == "carries":
                carries = carries + tuple(value)
            elif kind == "confuse":
                confusions.append(value)
            elif kind == "confidence" and value.when is not None:
                confidences.append(value)
            elif kind == "confidence":
                lines[kind] = ((value.right, value.wrong), span)
            else:  # each of the others is given once (_once)
                lines[kind] = (value, span)
        (error, error_span), (miss, miss_span) = lines["error"], lines["miss"]
        (right, wrong), _ = lines["confidence"]
        return A.ChannelDecl(str(c[0]), error, right, wrong, carries, self._s(meta), error_span, miss, miss_span,
                             lines["alarm"][0], tuple(confusions), tuple(confidences))

    @staticmethod
    def _rate(e):
        """A rate as written: a number (negative too) stays a number, a --set parameter; anything else an expression."""
        if isinstance(e, A.Num):
            return e.value
        if isinstance(e, A.Unary) and e.op == "-" and isinstance(e.operand, A.Num):
            return -e.operand.value
        return e

    def channel_error(self, meta, c):
        return ("error", self._rate(c[0]), self._s(meta))

    def channel_miss(self, meta, c):
        return ("miss", self._rate(c[0]), self._s(meta))

    def channel_false_alarm(self, meta, c):
        acts = tuple(c[1]) if len(c) > 1 else ()
        span = self._s(meta)
        return ("alarm", A.FalseAlarm(self._rate(c[0]), acts, span, getattr(c[0], "span", span)), span)

    def channel_confuse(self, meta, c):
        return ("confuse", A.Confusion(c[0], tuple(c[1:]), self._s(meta)), self._s(meta))

    def confusion_target(self, meta, c):
        return A.ConfusionTarget(c[0], float(c[1]), self._s(meta))

    def channel_confidence(self, meta, c):
        when = c[2] if len(c) > 2 else None
        return ("confidence", A.Confidence(c[0], c[1], when, self._s(meta)), self._s(meta))

    def channel_carries(self, meta, c):
        return ("carries", c[0], self._s(meta))

    def distribution(self, meta, c):
        return A.Distribution(str(c[0]), tuple(float(x) for x in c[1:]), self._s(meta))

    # -- beliefs
    def belief_decl(self, meta, c):
        slots = start = estimate = None
        estimate_span = A.NOWHERE
        nodes, observes, chains, afters = [], [], [], []
        _once(c[2:], _BELIEF_ONCE, f"belief '{c[0]}'")
        for kind, value, span in c[2:]:
            if kind == "slots":
                slots = value
            elif kind == "start":
                start = value
            elif kind == "node":
                nodes.append(value)
            elif kind == "observe":
                observes.append(value)
            elif kind == "estimate":
                estimate, estimate_span = value, span
            elif kind == "chain":
                chains.append(value)
            elif kind == "after":
                afters.append(value)
        return A.BeliefDecl(str(c[0]), c[1], slots, start, tuple(nodes), tuple(observes), estimate,
                            tuple(chains), self._s(meta), estimate_span, tuple(afters))

    def belief_slots(self, meta, c):
        return ("slots", c[0], self._s(meta))

    def belief_start(self, meta, c):
        return ("start", c[0], self._s(meta))

    def belief_node(self, meta, c):
        name, domain, rest = c[0], c[1], c[2:]
        parents = tuple(str(t) for t in rest[:-1])
        return ("node", A.BeliefNode(str(name), domain, parents, rest[-1], self._s(meta)), self._s(meta))

    def belief_observe(self, meta, c):
        extra: dict[str, A.Expr] = dict(x for x in c[3:] if isinstance(x, tuple))  # ("against" | "when", expr)
        return ("observe", A.Observe(str(c[0]), str(c[1]), c[2], self._s(meta), against=extra.get("against"),
                                     when=extra.get("when")), self._s(meta))

    def belief_observe_after(self, meta, c):
        return ("after", A.ObserveAfter(str(c[0]), str(c[1]), c[2], self._s(meta)), self._s(meta))

    def observe_against(self, meta, c):
        return ("against", c[0])

    def observe_when(self, meta, c):
        return ("when", c[0])

    def belief_estimate(self, meta, c):
        return ("estimate", str(c[0]), _tok_span(self.path, c[0]))

    def belief_chain(self, meta, c):
        return ("chain", A.ChainDecl(str(c[0]), str(c[1]), c[2], self._s(meta)), self._s(meta))

    def cpt_vector(self, meta, c):
        return A.CptVector(tuple(float(x) for x in c), self._s(meta))

    def cpt_table(self, meta, c):
        return A.CptTable(tuple(c), self._s(meta))

    def cpt_row(self, meta, c):
        keys = tuple(self._cpt_key(t) for t in c if isinstance(t, Token))
        values = tuple(float(x) for x in c if not isinstance(x, Token))
        return A.CptRow(keys, values, self._s(meta))

    def _cpt_key(self, tok: Token) -> str | int | float:
        """A row's key: a parent's value by name, or a number of a parent over a range."""
        if tok.type != "CPT_NUMBER":
            return str(tok)
        digits = Token("INT", str(tok).lstrip("-").replace(".", ""), line=tok.line, column=tok.column,
                       end_line=tok.end_line, end_column=tok.end_column)
        self._int(digits)  # the digit limit of every number literal
        return float(tok) if "." in tok else int(tok)

    def cpt_probability(self, meta, c):
        tok = c[-1]
        self._int(Token("INT", str(tok).replace(".", ""), line=tok.line, column=tok.column,
                        end_line=tok.end_line, end_column=tok.end_column))  # the digit limit of every number
        return -float(tok) if len(c) == 2 else float(tok)

    def cpt_uniform(self, meta, c):
        return A.CptUniform(self._s(meta))

    def cpt_call(self, meta, c):
        return A.CptCall(str(c[0]), float(c[1]), self._s(meta))

    # -- reward and learning
    def reward_decl(self, meta, c):
        turn = goal = None
        acts, becomes = [], []
        _once([(kind, value, value.span) for kind, value in c if kind in _REWARD_ONCE], _REWARD_ONCE, "the reward")
        for kind, value in c:
            if kind == "turn":
                turn = value
            elif kind == "goal":
                goal = value
            elif kind == "becomes":
                becomes.append(value)
            else:
                acts.append(value)
        return A.RewardDecl(turn, goal, tuple(acts), self._s(meta), tuple(becomes))

    def reward_turn(self, meta, c):
        return ("turn", c[0])

    def reward_goal(self, meta, c):
        return ("goal", c[0])

    def reward_becomes(self, meta, c):
        return ("becomes", A.RewardBecomes(c[0], c[1], self._s(meta)))

    def reward_act(self, meta, c):
        return ("act", A.RewardAct(c[0], c[1], c[2], self._s(meta)))

    def learning_decl(self, meta, c):
        return A.LearningDecl(tuple(c), self._s(meta))

    def setting(self, meta, c):
        decay = minimum = None
        for kind, v in c[2:]:
            if kind == "decay":
                decay = v
            else:
                minimum = v
        return A.Setting(str(c[0]), c[1], decay, minimum, self._s(meta))

    # -- published results
    def reference_decl(self, meta, c):
        return A.ReferenceDecl(str(c[0]), _unquote(c[1]), tuple(c[2:]), self._s(meta))

    def reference_entry(self, meta, c):
        pair, rest = c[0], [x for x in c[1:] if not (isinstance(x, Token) and x.type == "PLUS")]
        note = _unquote(rest[1]) if len(rest) > 1 else None
        return A.RefFigure(pair[0], pair[1], rest[0], note, self._s(meta))

    def ref_between(self, meta, c):
        return (c[0], c[2])

    def ref_within(self, meta, c):
        return (c[0], None)

    def ref_glued(self, meta, c):
        name = str(c[0])
        parts = name.split("-")
        raise RdslError([Diagnostic(
            "error", f"'{name}' is one name (a name may hold a hyphen): write spaces around '-'",
            _tok_span(self.path, c[0]), f"write '{parts[0]} - {'-'.join(parts[1:])}'" if len(parts) > 1
            else "a figure compares two conditions: 'A - B = FIGURE', or 'A: last - first = FIGURE'",
            code="syntax")])

    def ref_named(self, meta, c):
        return A.RefCondition((str(c[0]),), False, self._s(meta))

    def ref_set(self, meta, c):
        return A.RefCondition(tuple(c[0]), True, self._s(meta))

    def setting_decay(self, meta, c):
        return ("decay", c[0])

    def setting_min(self, meta, c):
        return ("min", c[0])

    # -- templates (rdsl/syntax/expand.py expands them)
    def list_decl(self, meta, c):
        rows = [x for x in c[1:]]
        return A.ListDecl(str(c[0]), tuple(r for r, _ in rows), self._s(meta), tuple(sp for _, sp in rows))

    def list_row(self, meta, c):
        return tuple(str(t) for t in c), self._s(meta)

    def over(self, meta, c):
        names = [str(t) for t in c if isinstance(t, Token)]
        relation = next((x for x in c if isinstance(x, _Relation)), _Relation(None, None))
        return A.Over(tuple(names[:-1]), names[-1], relation.kind, relation.anchor, self._s(meta))

    def relation_before(self, meta, c):
        return _Relation("before", str(c[0]))

    def relation_after(self, meta, c):
        return _Relation("after", str(c[0]))

    def relation_except(self, meta, c):
        return _Relation("except", str(c[0]))

    def template_for(self, meta, c):
        return A.Template(c[0], c[1], self._s(meta))

    def for_template(self, meta, c):
        over = self.over(meta, c[:-1])
        return A.Template(over, c[-1], self._s(meta))

    def item_block(self, meta, c):
        return tuple(c)

    def template_test(self, meta, c):
        names = [str(t) for t in c if isinstance(t, Token) and t.type == "NAME"]
        return (names[0], names[1], len(c) > 2)

    def template_if(self, meta, c):
        (var, test, negated), then = c[0], c[1]
        orelse = () if len(c) < 3 else (c[2] if isinstance(c[2], tuple) else (c[2],))
        return A.TemplateIf(var, test, negated, then, orelse, self._s(meta))

    def fold_all(self, meta, c):
        return A.Fold("all", c[0], c[1], self._s(meta))

    def fold_any(self, meta, c):
        return A.Fold("any", c[0], c[1], self._s(meta))

    # in the user model and the reward, a template holds items of one kind and goes where they go
    def user_block(self, meta, c):
        return tuple(c)

    def user_template(self, meta, c):
        kind, body = _one_kind(self.path, c[1], _USER_KINDS, "the user model", meta)
        return (kind, A.Template(c[0], body, self._s(meta)), self._s(meta))

    def user_if(self, meta, c):
        var, test, negated = c[0]
        branches = [c[1]] + ([c[2] if _is_block(c[2]) else (c[2],)] if len(c) > 2 else [])
        kind, _ = _one_kind(self.path, tuple(x for b in branches for x in b), _USER_KINDS, "the user model", meta)
        then, orelse = _values(branches[0]), _values(branches[1]) if len(branches) > 1 else ()
        return (kind, A.TemplateIf(var, test, negated, then, orelse, self._s(meta)), self._s(meta))

    def reward_block(self, meta, c):
        return tuple((kind, value, A.NOWHERE) for kind, value in c)

    def reward_template(self, meta, c):
        kind, body = _one_kind(self.path, c[1], _REWARD_KINDS, "a reward block", meta)
        return (kind, A.Template(c[0], body, self._s(meta)))

    def reward_if(self, meta, c):
        var, test, negated = c[0]
        branches = [c[1]] + ([c[2] if _is_block(c[2]) else ((*c[2], A.NOWHERE),)] if len(c) > 2 else [])
        kind, _ = _one_kind(self.path, tuple(x for b in branches for x in b), _REWARD_KINDS, "a reward block", meta)
        then, orelse = _values(branches[0]), _values(branches[1]) if len(branches) > 1 else ()
        return (kind, A.TemplateIf(var, test, negated, then, orelse, self._s(meta)))


@dataclass(frozen=True)
class _Relation:
    kind: str | None
    anchor: str | None


# what a template may hold in the user model and in a reward block: the kind of item it goes with
_USER_KINDS = {"respond": "'respond'", "notice": "'on system'"}
_REWARD_KINDS = {"becomes": "'becomes'", "act": "'on'"}
_ITEM_WORDS = {"coherence": "'coherence'", "silence": "'silence'", "otherwise": "'otherwise'", "start": "'on start'",
               "var": "'var'", "param": "'param'", "turn": "'turn'", "goal": "'goal'"}


# the lines a block takes once, each as its message names it: a second one is an error, not the later one standing
_USER_ONCE = {"coherence": "'coherence' line", "silence": "'silence' line", "otherwise": "'otherwise' block",
              "start": "'on start' block"}
_CHANNEL_ONCE = {"error": "'error' line", "miss": "'miss' line", "alarm": "'false alarm' line",
                 "confidence": "'confidence' line without 'when'"}
_BELIEF_ONCE = {"slots": "'slots' line", "start": "'start' line", "estimate": "'estimate' line"}
_REWARD_ONCE = {"turn": "'turn' line", "goal": "'goal' line"}


def _once(items, kinds: dict[str, str], where: str) -> None:
    """A second line of a kind the block takes once, among its (kind, value, span) items, is an error."""
    first: dict[str, A.Span] = {}
    for kind, _, span in items:
        if kind in kinds and kind in first:
            raise RdslError([Diagnostic("error", f"a second {kinds[kind]} in {where}", span,
                                        f"the first is at {first[kind]}: keep one", code="duplicate")])
        first.setdefault(kind, span)


def _is_block(x) -> bool:
    return isinstance(x, tuple) and all(isinstance(y, tuple) for y in x)


def _values(block: tuple) -> tuple:
    return tuple(value for _, value, _ in block)


def _one_kind(path: str, items: tuple, kinds: dict[str, str], where: str, meta) -> tuple[str, tuple]:
    """The one kind of the (kind, value, span) items of a template in the user model or a reward block."""
    found = list(dict.fromkeys(kind for kind, _, _ in items))
    allowed = " or ".join(kinds.values())
    wrong = [k for k in found if k not in kinds]
    if wrong or len(found) > 1:
        what = _ITEM_WORDS.get(wrong[0], wrong[0]) if wrong else " and ".join(kinds[k] for k in found)
        raise RdslError([Diagnostic(
            "error", f"a template in {where} holds {allowed} items, of one kind; this one holds {what}",
            _span(path, meta), "write a template for each kind, or put the item outside the template",
            code="template")])
    return (found[0] if found else next(iter(kinds))), _values(items)
