"""`rdsl fmt`: one file's canonical text, printed from its AST, with its comments kept.

The canonical style is the style of games/arm_imitation.rdl:

* one declaration per line, in the file's order; a blank line between groups of
  different kinds of declaration (domains, predicates, forms, the goal, system
  acts, user acts, allow lines, variables, rules, the user model, channels,
  beliefs, reward, learning), and before a block of full-line comments at the
  top level;
* the names of consecutive domains, one-domain predicates and forms are padded
  so that their `=` / `:=` line up, and so are the templates of consecutive acts;
* formulas use `∧` and `∨` (for `&`, `|`, `and`, `or`), expressions `and`, `or`,
  `not`, and alternative act patterns `|`, with the fewest parentheses that keep
  the tree (∧ binds tighter than ∨; in expressions
  if < or < and < not < comparison < + - < * / % < unary - < postfix);
* blocks are indented by four spaces; a block holding one assignment, `say` or
  `reset` stays on its header's line (`{ x := 1 }`) when that fits in 100
  columns and no comment is inside; `reward` and `learning` blocks of one item
  likewise; empty blocks are `{ }`;
* comma lists (predicate fields, `allow` acts, `carries`) that pass 100 columns
  continue under their first element, and an assignment of a long `if … then …
  else if …` breaks before each `else`;
* templates (`list`, `for … in LIST { … }`, `if S.last { … }`, `all …: …`) print as written, not
  expanded; a template whose body is one declaration, item or statement that fits stays on its
  header's line, and a fold inside a chain of ∧, ∨, `and` or `or` is put in parentheses;
* strings are quoted with `\\"`, `\\n`, `\\\\` escapes; numbers are printed so that
  they parse back to the same value (a decimal keeps its point).

Comments are kept: a comment alone on its line is printed on its own line before
the declaration or statement that follows it (at that one's indentation), an
end-of-line comment after the line printed for the construct it followed;
consecutive end-of-line comments are aligned.  Imports stay `import "…"` lines:
each file is formatted on its own.
"""

from __future__ import annotations

import math
import os
import stat
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path
from typing import TypeVar

from rdsl.errors import RdslUserError
from rdsl.syntax import ast as A
from rdsl.syntax.parser import Comment, _unquote, parse_text, parse_text_with_comments

WIDTH = 100
INDENT = "    "
_END = (1 << 62, 0)


class FormatError(RdslUserError):
    """The formatter produced text that does not parse back to the same tree (a bug in rdsl)."""


def format_text(text: str, path: str = "<string>", *, verify: bool = True) -> str:
    """The canonical text of one file's source (raises RdslError on a syntax error)."""
    module, comments = parse_text_with_comments(text, path)
    out = format_module(module, comments)
    if verify:
        again = parse_text(out, path)
        if again.items != module.items:
            raise FormatError(f"{path}: the formatted text does not parse back to the same tree")
    return out


def format_module(module: A.Module, comments: list[Comment] | tuple[Comment, ...] = ()) -> str:
    """The canonical text of a parsed file, with the given comments placed by their positions."""
    f = _Formatter(list(comments))
    f.module(module.items)
    return f.render()


def write_in_place(path: str | Path, text: str) -> None:
    """Replace a file's text atomically (a temporary file in the same folder, then a rename),
    keeping its permissions; a symbolic link is followed, not replaced."""
    target = Path(path).resolve()
    mode = stat.S_IMODE(target.stat().st_mode)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(text.encode("utf-8"))
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ---------------------------------------------------------------- atoms
def number(v: int | float) -> str:
    """A number literal that parses back to v (v >= 0); a float keeps its decimal point."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError(f"not a number: {v!r}")
    if isinstance(v, int):
        return str(v)
    s = repr(v)
    if "e" in s or "E" in s:
        s = format(Decimal(s), "f")
    if "." not in s:
        s += ".0"
    return s


def signed(v: int | float) -> str:
    if v < 0 or (isinstance(v, float) and math.copysign(1.0, v) < 0):
        return "-" + number(-v)
    return number(v)


def coerced(v: float) -> str:
    """A value the parser turns into a float whatever was written (CPTs, distributions): 5, not 5.0."""
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return signed(v)


def quote(value: str) -> str:
    out = []
    for ch in value:
        if ch == "\\":
            out.append("\\\\")
        elif ch == '"':
            out.append('\\"')
        elif ch == "\n":
            out.append("\\n")
        else:
            out.append(ch)
    text = '"' + "".join(out) + '"'
    if _unquote(text) != value:  # pragma: no cover - no parsed string needs it
        raise FormatError(f"cannot quote the string {value!r}")
    return text


def domain(d: A.DomainExpr) -> str:
    if isinstance(d, A.EnumDomain):
        return "{" + ", ".join(d.values) + "}"
    if isinstance(d, A.RangeDomain):
        s = f"{signed(d.low)} .. {signed(d.high)}"
        return s + (f" step {signed(d.step)}" if d.step is not None else "")
    if isinstance(d, A.SeqDomain):
        lo, hi = d.min_length, d.max_length
        bounds = str(hi) if lo == hi else (f"..{hi}" if lo == 0 else f"{lo}..{hi}")
        return f"{domain(d.element)}[{bounds}]"
    if isinstance(d, A.DomainRef):
        return d.name
    raise TypeError(f"not a domain: {d!r}")


def over(o: A.Over) -> str:
    """`S, D in Slots before T`: what a template or a fold runs over."""
    return f"{', '.join(o.names)} in {o.list}" + (f" {o.relation} {o.anchor}" if o.relation else "")


def formula(f: A.WrittenFormula, ctx: str = "top") -> str:
    if isinstance(f, A.Fold):
        s = f"{f.kind} {over(f.over)}: {formula(f.body, 'and')}"
        return f"({s})" if ctx in ("or", "and") else s
    if isinstance(f, A.Literal):
        return f"{f.predicate}({', '.join(literal_arg(a) for a in f.args)})"
    if isinstance(f, A.FormRef):
        return f.name
    if isinstance(f, A.Or):
        s = " ∨ ".join(formula(p, "or") for p in f.parts)
        return f"({s})" if ctx in ("or", "and") else s
    if isinstance(f, A.And):
        s = " ∧ ".join(formula(p, "and") for p in f.parts)
        # a conjunction among disjuncts keeps its parentheses, as Fig. 2 writes l27: clearer to read
        return f"({s})" if ctx in ("and", "or") else s
    raise TypeError(f"not a formula: {f!r}")


def literal_arg(a: A.LiteralArg) -> str:
    if isinstance(a, A.ArgName):
        return a.name
    if isinstance(a, A.ArgFree):
        return "_"
    return signed(a.value)


def pattern_arg(a: A.PatternArg) -> str:
    if isinstance(a, A.PatName):
        return a.name
    if isinstance(a, A.PatAny):
        return "_" if a.domain is None else f"_: {a.domain.name}"
    if isinstance(a, A.PatNumber):
        return signed(a.value)
    return f"{a.name}: {a.domain.name}"


def pattern(p: A.WrittenPattern) -> str:
    if isinstance(p, A.Fold):
        return f"{p.kind} {over(p.over)}: {pattern(p.body)}"
    if p.name == A.ANY_ACT:
        return "_"
    return f"{p.name}({', '.join(pattern_arg(a) for a in p.args)})"


def patterns(ps) -> str:
    return " | ".join(pattern(p) for p in ps)


def act_signature(a: A.ActDecl) -> str:
    params = ", ".join(p.value if isinstance(p, A.ParamConst) else f"{p.name}: {p.domain.name}" for p in a.params)
    return f"{a.side} {a.name}({params})"


# ---------------------------------------------------------- expressions
_BINARY_LEVEL = {"or": 1, "and": 2, "==": 4, "!=": 4, "<": 4, "<=": 4, ">": 4, ">=": 4, "in": 4, "not in": 4,
                 "+": 5, "-": 5, "*": 6, "/": 6, "%": 6}


def _level(e: A.Expr) -> int:
    if isinstance(e, A.IfExpr):
        return 0
    if isinstance(e, A.Binary):
        return _BINARY_LEVEL[e.op]
    if isinstance(e, A.Unary):
        return 3 if e.op == "not" else 7
    if isinstance(e, A.Fold):
        return 3
    if isinstance(e, (A.Index, A.Slice, A.Attr)):
        return 8
    return 9


def expr(e: A.Expr, at_least: int = 0) -> str:
    """e as text, in parentheses if its precedence is below at_least."""
    s = _expr(e)
    return f"({s})" if _level(e) < at_least else s


def _expr(e: A.Expr) -> str:
    if isinstance(e, A.Num):
        return number(e.value)
    if isinstance(e, A.Str):
        return quote(e.value)
    if isinstance(e, A.Name):
        return e.id
    if isinstance(e, A.Call):
        return f"{e.func}({', '.join(expr(a) for a in e.args)})"
    if isinstance(e, A.ListExpr):
        return "[" + ", ".join(expr(a) for a in e.items) + "]"
    if isinstance(e, A.TupleExpr):
        return "(" + ", ".join(expr(a) for a in e.items) + ")"
    if isinstance(e, A.Index):
        return f"{expr(e.obj, 8)}[{expr(e.index)}]"
    if isinstance(e, A.Slice):
        lo = expr(e.low) if e.low is not None else ""
        hi = expr(e.high) if e.high is not None else ""
        return f"{expr(e.obj, 8)}[{lo}:{hi}]"
    if isinstance(e, A.Attr):
        return f"{expr(e.obj, 8)}.{e.name}"
    if isinstance(e, A.Unary):
        if e.op == "not":
            return f"not {expr(e.operand, 3)}"
        return f"-{expr(e.operand, 7)}"
    if isinstance(e, A.Binary):
        level = _BINARY_LEVEL[e.op]
        if level == 4:  # comparisons do not chain
            return f"{expr(e.left, 5)} {e.op} {expr(e.right, 5)}"
        return f"{_operand(e.left, level)} {e.op} {_operand(e.right, level + 1)}"
    if isinstance(e, A.IfExpr):
        return f"if {expr(e.cond, 1)} then {expr(e.then)} else {expr(e.orelse)}"
    if isinstance(e, A.Fold):
        return f"{e.kind} {over(e.over)}: {expr(e.body, 3)}"
    raise TypeError(f"not an expression: {e!r}")


def _operand(e: A.Expr, at_least: int) -> str:
    """An operand of `and`, `or` or arithmetic; a fold in parentheses, so that its end is plain to see."""
    return f"({expr(e)})" if isinstance(e, A.Fold) else expr(e, at_least)


def simple_stmt(s: A.Stmt) -> str | None:
    """The one-line text of an assignment, `say` or `reset`; None for a statement with blocks."""
    return _simple(s) if isinstance(s, (A.Assign, A.Say, A.Reset)) else None


def _simple(s: A.Assign | A.Say | A.Reset) -> str:
    if isinstance(s, A.Assign):
        target = s.target + (f".{s.field}" if s.field else "")
        return f"{target} := {expr(s.value)}"
    if isinstance(s, A.Say):
        return f"say {s.act}({', '.join(expr(a) for a in s.args)})"
    return f"reset {s.belief}"


# ------------------------------------------------------------ the printer
def _start(span: A.Span | None) -> tuple[int, int] | None:
    if span is None or span == A.NOWHERE or span.line == 0:
        return None
    return (span.line, span.column)


def _end(span: A.Span | None) -> tuple[int, int] | None:
    if span is None or span == A.NOWHERE or span.line == 0:
        return None
    return (span.end_line, span.end_column)


def _cover(stmts) -> A.Span | None:
    """A span from the first statement's start to the last one's end (for blocks the AST gives no span)."""
    spans = [s.span for s in stmts if s.span != A.NOWHERE]
    if not spans:
        return None
    a, b = spans[0], spans[-1]
    return A.Span(a.file, a.line, a.column, b.end_line, b.end_column)


def _kind(item: A.Item) -> str:
    if isinstance(item, A.ActDecl):
        return f"act-{item.side}"
    if isinstance(item, (A.ConstDecl, A.TableDecl, A.VarDecl)):
        return "variables"
    if isinstance(item, (A.Template, A.TemplateIf)):  # a template of one kind groups with that kind
        kinds = {_kind(x) for x in _template_items(item)}
        return kinds.pop() if len(kinds) == 1 else "Template"
    return type(item).__name__


def _template_items(t: A.Template | A.TemplateIf) -> tuple:
    return t.body if isinstance(t, A.Template) else t.then + t.orelse


@dataclass
class _Line:
    level: int
    text: str
    comment: str | None = None
    kind: str = "code"  # "code", "comment" (text is the comment) or "blank"


class _Formatter:
    def __init__(self, comments: list[Comment]):
        self.comments = sorted(comments, key=lambda c: (c.line, c.column))
        self.next = 0
        self.out: list[_Line] = []
        self.base = 0  # the levels a template's body is indented by

    # -- output
    def line(self, level: int, text: str) -> None:
        self.out.append(_Line(level + self.base, text))

    def blank(self) -> None:
        last = self.out[-1] if self.out else None
        # never at the top of a block: a template's first declaration or comment follows its header
        if last is not None and last.kind != "blank" and not (last.kind == "code" and last.text.endswith("{")):
            self.out.append(_Line(0, "", kind="blank"))

    def fits(self, level: int, text: str) -> bool:
        return len(INDENT) * (level + self.base) + len(text) <= WIDTH

    def render(self) -> str:
        texts: list[str] = []
        lines = self.out
        while lines and lines[-1].kind == "blank":
            lines = lines[:-1]
        i = 0
        while i < len(lines):
            ln = lines[i]
            if ln.kind == "code" and ln.comment is not None:
                j = i
                while j < len(lines) and lines[j].kind == "code" and lines[j].comment is not None:
                    j += 1
                codes = [INDENT * x.level + x.text for x in lines[i:j]]
                col = max(len(c) for c in codes) + 2
                texts.extend(c.ljust(col) + (x.comment or "") for c, x in zip(codes, lines[i:j]))  # each has one
                i = j
                continue
            texts.append("" if ln.kind == "blank" else INDENT * ln.level + ln.text)
            i += 1
        return "\n".join(texts) + "\n" if texts else ""

    # -- comments
    def pending_inside(self, span: A.Span | None) -> bool:
        """Whether a comment not yet printed lies strictly inside span."""
        start, end = _start(span), _end(span)
        if start is None or end is None:  # (both or neither)
            return False
        for c in self.comments[self.next:]:
            pos = (c.line, c.column)
            if pos >= end:
                break
            if pos > start:
                return True
        return False

    def flush(self, bound: tuple[int, int] | None, level: int, top: bool = False) -> int | None:
        """Print the comments before bound; the line of the last full-line one printed, if any."""
        if bound is None:
            return None
        last: int | None = None
        while self.next < len(self.comments):
            c = self.comments[self.next]
            if (c.line, c.column) >= bound:
                break
            self.next += 1
            if not c.own_line and last is None and self.out and self.out[-1].kind == "code":
                prev = self.out[-1]
                prev.comment = c.text if prev.comment is None else f"{prev.comment} {c.text}"
                continue
            if top and (last is None or c.line - last > 1):
                self.blank()
            self.out.append(_Line(level + self.base, c.text, kind="comment"))
            last = c.line
        return last

    # -- the file
    def module(self, items) -> None:
        self.declarations(items)
        self.flush(_END, 0, top=True)

    def declarations(self, items, nested: bool = False) -> None:
        """Top-level items, or a template's: a blank line between kinds (not at the top of a block)."""
        pads = self._pads(items)
        prev_kind = _kind(items[0]) if nested and items else None
        for i, item in enumerate(items):
            start = _start(item.span)
            kind = _kind(item)
            last = self.flush(start, 0, top=True)
            if last is not None:
                if start is not None and start[0] - last > 1:
                    self.blank()
            elif kind != prev_kind:
                self.blank()
            self.item(item, pads.get(i, 0))
            prev_kind = kind

    @staticmethod
    def _pads(items) -> dict[int, int]:
        """The width each aligned name is padded to, by item index."""
        def key(item):
            if isinstance(item, A.DomainDecl):
                return "domain", len(item.name)
            if isinstance(item, A.PredicateDecl):
                return "predicate", len(item.name) if item.single else 0
            if isinstance(item, A.FormDecl):
                return "form", len(item.name)
            if isinstance(item, A.ActDecl):
                return "act", len(act_signature(item)) if item.template is not None else 0
            return None, 0

        pads: dict[int, int] = {}
        i = 0
        while i < len(items):
            k, _ = key(items[i])
            j = i
            while j < len(items) and key(items[j])[0] == k:
                j += 1
            if k is not None:
                width = max(key(items[x])[1] for x in range(i, j))
                for x in range(i, j):
                    pads[x] = width
            i = max(j, i + 1)
        return pads

    def item(self, it: A.Item, pad: int) -> None:
        if isinstance(it, A.GameDecl):
            self.line(0, f"game {it.name}" + (f" {quote(it.title)}" if it.title is not None else ""))
        elif isinstance(it, A.ImportDecl):
            self.line(0, f"import {quote(it.path)}")
        elif isinstance(it, A.DomainDecl):
            self.line(0, f"domain {it.name.ljust(pad)} = {domain(it.domain)}")
        elif isinstance(it, A.PredicateDecl):
            if it.single:
                self.line(0, f"predicate {it.name.ljust(pad)} = {domain(it.fields[0].domain)}")
            else:
                self.fill(0, f"predicate {it.name}(", [f"{f.name}: {domain(f.domain)}" for f in it.fields], ")")
        elif isinstance(it, A.FormDecl):
            self.line(0, f"{it.name.ljust(pad)} := {formula(it.formula)}")
        elif isinstance(it, A.GoalDecl):
            self.line(0, f"goal {it.form}")
        elif isinstance(it, A.ActDecl):
            self.act(it, pad)
        elif isinstance(it, A.AllowDecl):
            self.fill(0, f"allow {', '.join(it.forms)}: ", [pattern(p) for p in it.acts])
        elif isinstance(it, A.ConstDecl):
            self.valued(0, f"const {it.name} = ", it.value)
        elif isinstance(it, A.VarDecl):
            self.var(0, it)
        elif isinstance(it, A.ParamDecl):
            self.param(0, it)
        elif isinstance(it, A.OutcomeDecl):
            self.valued(0, f"outcome {it.name}: {domain(it.domain)} = ", it.value)
        elif isinstance(it, A.SubgameDecl):
            self.line(0, f"subgame {it.name} = {quote(it.path)}")
        elif isinstance(it, A.BaselineDecl):
            self.baseline(it)
        elif isinstance(it, A.TableDecl):
            self.table(it)
        elif isinstance(it, A.RuleDecl):
            self.rule(it)
        elif isinstance(it, A.UserModel):
            self.user_model(it)
        elif isinstance(it, A.ChannelDecl):
            self.channel(it)
        elif isinstance(it, A.BeliefDecl):
            self.belief(it)
        elif isinstance(it, A.RewardDecl):
            self.reward(it)
        elif isinstance(it, A.LearningDecl):
            self.learning(it)
        elif isinstance(it, A.ReferenceDecl):
            self.reference(it)
        elif isinstance(it, A.ListDecl):
            self.list_decl(it)
        elif isinstance(it, (A.Template, A.TemplateIf)):
            self.template(0, it, lambda x: self.declarations(x, nested=True))
        else:  # pragma: no cover - a new kind of item needs a case here
            raise TypeError(f"cannot format {type(it).__name__}")

    def act(self, it: A.ActDecl, pad: int) -> None:
        """An act's line; its invocation on the same line when it fits, else on the next one, indented."""
        sig = act_signature(it)
        head = sig if it.template is None else f"{sig.ljust(pad)} {quote(it.template)}"
        inv = it.invokes
        if inv is None:
            self.line(0, head)
            return
        args = [f"{a.name} = {expr(a.value)}" for a in inv.args]
        call = f"invokes {inv.subgame}" + (f"({', '.join(args)})" if args else "")
        within = f" within {expr(inv.within)}" if inv.within is not None else ""
        if self.fits(0, f"{head} {call}{within}") and not self.pending_inside(it.span):
            self.line(0, f"{head} {call}{within}")
            return
        self.line(0, head)
        self.flush(_start(inv.span), 1)
        if args:
            self.fill(1, f"invokes {inv.subgame}(", args, f"){within}")
        else:
            self.line(1, call + within)

    def param(self, level: int, p: A.ParamDecl) -> None:
        head = f"param {p.name}: {domain(p.domain)}"
        if p.default is None:
            self.line(level, head)
        else:
            self.valued(level, f"{head} = ", p.default)

    def baseline(self, b: A.BaselineDecl) -> None:
        if not b.lines and not self.pending_inside(b.span):
            self.line(0, f"baseline {b.name} {{ }}")
            return
        self.line(0, f"baseline {b.name} {{")
        for ln in b.lines:
            self.flush(_start(ln.span), 1)
            if ln.when is None:
                self.line(1, pattern(ln.pattern))
            else:
                self.valued(1, f"{pattern(ln.pattern)} when ", ln.when)
        self.flush(_end(b.span), 1)
        self.line(0, "}")

    def var(self, level: int, v: A.VarDecl) -> None:
        head = f"var {v.name}: {domain(v.domain)}"
        if v.init is None:
            self.line(level, head)
        else:
            self.valued(level, f"{head} = ", v.init)

    # -- templates, printed as written
    def list_decl(self, it: A.ListDecl) -> None:
        rows = [r[0] if len(r) == 1 else f"({', '.join(r)})" for r in it.rows]
        one = f"list {it.name} = [{', '.join(rows)}]"
        if (self.fits(0, one) and not self.pending_inside(it.span)) or not rows:
            self.line(0, one)
            return
        self.line(0, f"list {it.name} = [")
        spans = it.row_spans if len(it.row_spans) == len(rows) else (None,) * len(rows)
        for k, (text, span) in enumerate(zip(rows, spans)):
            self.flush(_start(span), 1)
            self.line(1, text + ("," if k + 1 < len(rows) else ""))
        self.flush(_end(it.span), 1)
        self.line(0, "]")

    def template(self, level: int, t: A.Template | A.TemplateIf, body: Callable[[tuple], None]) -> None:
        """`for … { … }` or `if S.last { … } else { … }` at `level`, its items printed by `body` one level in;
        on one line when its body is one item that prints on one line and it holds no comment."""
        if isinstance(t, A.Template):
            head, branches = f"for {over(t.over)}", [t.body]
        else:
            head, branches = f"if {_test(t)}", [t.then]
        if isinstance(t, A.Template) or not t.orelse:
            one = None if self.pending_inside(t.span) else self._one_line(branches[0], body)
            if one is not None and self.fits(level, f"{head} {{ {one} }}"):
                self.line(level, f"{head} {{ {one} }}")
                return
        self.line(level, head + " {")
        self._inside(level, branches[0], body)
        cur = t
        while isinstance(cur, A.TemplateIf) and cur.orelse:
            orelse = cur.orelse
            self.flush(_start(orelse[0].span), level + 1)
            if len(orelse) == 1 and isinstance(orelse[0], A.TemplateIf):
                cur = orelse[0]
                self.line(level, f"}} else if {_test(cur)} {{")
                self._inside(level, cur.then, body)
                continue
            self.line(level, "} else {")
            self._inside(level, orelse, body)
            break
        self.base += 1
        self.flush(_end(t.span), level)
        self.base -= 1
        self.line(level, "}")

    def _inside(self, level: int, items: tuple, body: Callable[[tuple], None]) -> None:
        self.base += 1
        body(items)
        self.base -= 1

    def _one_line(self, items: tuple, body: Callable[[tuple], None]) -> str | None:
        """The text of a body of one item when it prints as one line without a comment; else None."""
        if len(items) != 1:
            return None
        mark, base, next_comment = len(self.out), self.base, self.next
        self.base = 0
        body(items)
        made = self.out[mark:]
        del self.out[mark:]
        self.base, self.next = base, next_comment
        if len(made) != 1 or made[0].kind != "code" or made[0].comment is not None:
            return None
        return made[0].text

    def respond(self, word: str, r) -> None:
        """A `respond` or `on system` item of the user model, or a template of them."""
        if isinstance(r, (A.Template, A.TemplateIf)):
            self.template(1, r, lambda xs: self.responds(word, xs))
            return
        head = f"{word} {patterns(r.patterns)}" + (f" when {expr(r.when)}" if r.when is not None else "")
        self.block(1, head, r.body, r.span)

    def responds(self, word: str, rs: tuple) -> None:
        for r in rs:
            self.flush(_start(r.span), 1)
            self.respond(word, r)

    def reward_with_templates(self, r: A.RewardDecl) -> None:
        self.line(0, "reward {")
        parts: list = []
        if r.turn is not None:
            parts.append((r.turn.span, lambda: self.line(1, f"turn {expr(r.turn)}")))
        if r.goal is not None:
            parts.append((r.goal.span, lambda: self.line(1, f"goal {expr(r.goal)}")))
        for x in r.acts + r.becomes:
            parts.append((x.span, lambda x=x: self.reward_entry(x)))
        self.parts(parts)
        self.flush(_end(r.span), 1)
        self.line(0, "}")

    def reward_entry(self, x) -> None:
        if isinstance(x, (A.Template, A.TemplateIf)):
            self.template(1, x, self.reward_entries)
        elif isinstance(x, A.RewardAct):
            self.line(1, f"on {x.side} {patterns(x.patterns)} {expr(x.value)}")
        else:
            self.line(1, f"becomes {expr(x.condition)}: {expr(x.value)}")

    def reward_entries(self, xs: tuple) -> None:
        for x in xs:
            self.flush(_start(x.span), 1)
            self.reward_entry(x)

    def table(self, it: A.TableDecl) -> None:
        """On one line when it fits and holds no comment; otherwise an entry per line."""
        head = f"const {it.name}: {it.key.name} -> {domain(it.domain)} = {{"
        entries = [f"{e.key}: {expr(e.value)}" for e in it.entries]
        one = head + ", ".join(entries) + "}"
        if self.fits(0, one) and not self.pending_inside(it.span):
            self.line(0, one)
            return
        self.line(0, head)
        for e, text in zip(it.entries, entries):
            self.flush(_start(e.span), 1)
            self.line(1, text + ",")
        self.flush(_end(it.span), 1)
        self.line(0, "}")

    # -- layout helpers
    def fill(self, level: int, prefix: str, items: list[str], suffix: str = "") -> None:
        """prefix + items joined by ", " + suffix, continued under the first item past WIDTH."""
        one = prefix + ", ".join(items) + suffix
        if self.fits(level, one) or len(items) < 2:
            self.line(level, one)
            return
        hang = " " * len(prefix)
        cur = prefix + items[0]
        for k, it in enumerate(items[1:], 1):
            tail = suffix if k == len(items) - 1 else ","
            if self.fits(level, f"{cur}, {it}{tail}"):
                cur = f"{cur}, {it}"
            else:
                self.line(level, cur + ",")
                cur = hang + it
        self.line(level, cur + suffix)

    def rate(self, prefix: str, r: A.Rate) -> None:
        """A channel's `error` or `miss`: a number as written, or an expression."""
        if isinstance(r, (int, float)):
            self.line(1, prefix + signed(r))
        else:
            self.valued(1, prefix, r)

    def valued(self, level: int, prefix: str, value: A.Expr) -> None:
        """prefix + value; a long `if … then … else if …` breaks before each else, under its `if`."""
        one = prefix + expr(value)
        if self.fits(level, one) or not isinstance(value, A.IfExpr):
            self.line(level, one)
            return
        hang = " " * len(prefix)
        e = value
        self.line(level, f"{prefix}if {expr(e.cond, 1)} then {expr(e.then)}")
        while isinstance(e.orelse, A.IfExpr):
            e = e.orelse
            self.line(level, f"{hang}else if {expr(e.cond, 1)} then {expr(e.then)}")
        self.line(level, f"{hang}else {expr(e.orelse)}")

    def block(self, level: int, header: str, body, span: A.Span | None) -> None:
        """header { body }: on one line when it is one short simple statement and holds no comment."""
        inside = self.pending_inside(span)
        if len(body) == 1 and not inside:
            one = simple_stmt(body[0])
            if one is not None and self.fits(level, f"{header} {{ {one} }}"):
                self.line(level, f"{header} {{ {one} }}")
                return
        if not body and not inside:
            self.line(level, f"{header} {{ }}")
            return
        self.line(level, f"{header} {{")
        self.stmts(body, level + 1)
        self.flush(_end(span), level + 1)
        self.line(level, "}")

    # -- statements
    def stmts(self, body, level: int) -> None:
        for s in body:
            self.flush(_start(s.span), level)
            self.stmt(s, level)

    def stmt(self, s: A.Stmt, level: int, prefix: str = "") -> None:
        if isinstance(s, A.Assign):
            self.valued(level, f"{prefix}{s.target}{'.' + s.field if s.field else ''} := ", s.value)
        elif isinstance(s, (A.Say, A.Reset)):
            self.line(level, prefix + _simple(s))
        elif isinstance(s, A.For):
            self.block(level, f"{prefix}for {s.var} in {expr(s.iterable)}", s.body, s.span)
        elif isinstance(s, A.If):
            self.if_stmt(s, level, prefix)
        elif isinstance(s, A.Choose):
            self.choose(s, level, prefix)
        elif isinstance(s, A.Maybe):
            self.maybe(s, level, prefix)
        elif isinstance(s, A.Let):
            self.valued(level, f"{prefix}let {s.name} = ", s.value)
        elif isinstance(s, A.Template):
            self.block(level, f"{prefix}for {over(s.over)}", s.body, s.span)
        else:  # pragma: no cover
            raise TypeError(f"cannot format {type(s).__name__}")

    def if_stmt(self, s: A.If, level: int, prefix: str) -> None:
        header = f"{prefix}if {expr(s.cond)}"
        if not s.orelse:
            self.block(level, header, s.then, s.span)
            return
        self.line(level, header + " {")
        self.stmts(s.then, level + 1)
        cur = s
        while True:
            orelse = cur.orelse
            self.flush(_start(orelse[0].span), level + 1)
            if len(orelse) == 1 and isinstance(orelse[0], A.If):
                cur = orelse[0]
                self.line(level, f"}} else if {expr(cur.cond)} {{")
                self.stmts(cur.then, level + 1)
                if cur.orelse:
                    continue
                self.flush(_end(cur.span), level + 1)
                break
            self.line(level, "} else {")
            self.stmts(orelse, level + 1)
            self.flush(_end(s.span), level + 1)
            break
        self.line(level, "}")

    def maybe(self, s: A.Maybe, level: int, prefix: str) -> None:
        header = f"{prefix}maybe {expr(s.probability)}"
        if not s.orelse:
            self.block(level, header, s.then, s.span)
            return
        self.line(level, header + " {")
        self.stmts(s.then, level + 1)
        self.flush(_start(s.orelse[0].span), level + 1)
        self.line(level, "} else {")
        self.stmts(s.orelse, level + 1)
        self.flush(_end(s.span), level + 1)
        self.line(level, "}")

    def choose(self, s: A.Choose, level: int, prefix: str) -> None:
        self.line(level, prefix + "choose {")
        probs = [expr(ch.probability) for ch in s.choices]
        for k, ch in enumerate(s.choices):
            body = ch.body
            self.flush(_start(body[0].span if body else ch.span), level + 1)
            # `x := a` followed by a choice starting with ( [ or - would read as a(…), a[…] or a - …
            glued = k + 1 < len(probs) and probs[k + 1][:1] in ("(", "[", "-")
            if len(body) == 1 and not (glued and isinstance(body[0], A.Assign)):
                self.stmt(body[0], level + 1, prefix=f"{probs[k]}: ")
            else:
                self.block(level + 1, f"{probs[k]}:", body, ch.span)
        self.flush(_end(s.span), level + 1)
        self.line(level, "}")

    # -- declarations with blocks
    def rule(self, r: A.RuleDecl) -> None:
        t = r.trigger
        if isinstance(t, A.TriggerAct):
            head = f"on {t.side} {patterns(t.patterns)}"
        elif isinstance(t, A.TriggerTurn):
            head = "on turn"
        else:
            head = "on start"
        if r.when is not None:
            head += f" when {expr(r.when)}"
        self.block(0, head, r.body, r.span)

    def parts(self, parts: list[tuple[A.Span | None, Callable[[], None]]]) -> None:
        """Sub-items of a block, each printed after the comments before it, in source order
        (so comments stay between the items they were written between)."""
        keyed = [((span, emit), _start(span)) for span, emit in parts]
        for (span, emit), _ in _in_source_order(keyed):
            self.flush(_start(span), 1)
            emit()

    def user_model(self, u: A.UserModel) -> None:
        self.line(0, "user model {")
        parts: list = []
        if u.coherence is not None:
            parts.append((u.coherence_span, lambda: self.line(1, f"coherence {signed(u.coherence)}")))
        if u.silence is not None:
            parts.append((u.silence.span, lambda: self.line(1, f"silence {pattern(u.silence)}")))
        for prm in u.params:
            parts.append((prm.span, lambda prm=prm: self.param(1, prm)))
        for v in u.variables:
            parts.append((v.span, lambda v=v: self.var(1, v)))
        if u.on_start:
            cover = _cover(u.on_start)
            parts.append((cover, lambda: self.block(1, "on start", u.on_start, cover)))
        for word, rs in (("on system", u.notices), ("respond", u.responses)):
            for r in rs:
                parts.append((r.span, lambda word=word, r=r: self.respond(word, r)))
        if u.otherwise is not None:
            other = _cover(u.otherwise)
            parts.append((other, lambda: self.block(1, "otherwise", u.otherwise, other)))
        self.parts(parts)
        self.flush(_end(u.span), 1)
        self.line(0, "}")

    def channel(self, c: A.ChannelDecl) -> None:
        empty = c.error is None and c.miss is None and c.false_alarm is None and not c.confusions
        if empty and c.right is None and not c.confidences and not c.carries and not self.pending_inside(c.span):
            self.line(0, f"channel {c.name} {{ }}")
            return
        self.line(0, f"channel {c.name} {{")
        parts: list = []
        for word, rate, span in (("error", c.error, c.error_span), ("miss", c.miss, c.miss_span)):
            if rate is not None:
                parts.append((span, lambda word=word, rate=rate: self.rate(f"{word} ", rate)))
        if c.false_alarm is not None:
            fa = c.false_alarm
            parts.append((fa.span, lambda: self.fill(1, "false alarm ", [rate_text(fa.rate) + (
                " " + pattern(fa.acts[0]) if fa.acts else "")] + [pattern(p) for p in fa.acts[1:]])))
        for row in c.confusions:
            parts.append((row.span, lambda row=row: self.fill(1, f"confuse {pattern(row.act)} as ", [
                f"{pattern(t.act)} {coerced(t.probability)}" for t in row.targets])))
        plain = [A.Confidence(c.right, c.wrong, None, c.right.span)] if c.right is not None and c.wrong else []
        confidences = plain + list(c.confidences)
        for conf in confidences:
            when = f" when {expr(conf.when)}" if conf.when is not None else ""
            parts.append((conf.span, lambda conf=conf, when=when: self.line(
                1, f"confidence {distribution(conf.right)} right, {distribution(conf.wrong)} wrong{when}")))
        if c.carries:
            parts.append((c.carries[0].span, lambda: self.fill(1, "carries ", [pattern(p) for p in c.carries])))
        self.parts(parts)
        self.flush(_end(c.span), 1)
        self.line(0, "}")

    def belief(self, b: A.BeliefDecl) -> None:
        self.line(0, f"belief {b.name}: {domain(b.domain)} {{")
        parts: list = []
        if b.slots is not None:
            parts.append((b.slots.span, lambda: self.valued(1, "slots ", b.slots)))
        if b.start is not None:
            parts.append((b.start.span, lambda: self.valued(1, "start ", b.start)))
        for n in b.nodes:
            given = f" given {', '.join(n.parents)}" if n.parents else ""
            head = f"node {n.name}: {domain(n.domain)}{given} = "
            parts.append((n.span, lambda n=n, head=head: self.cpt(head, n.cpt, n.span)))
        for o in b.observes:
            parts.append((o.span, lambda o=o: self.line(1, _observe(o))))
        for af in b.afters:
            parts.append((af.span, lambda af=af: self.valued(1, f"observe {af.node} after {af.subgame}: ", af.value)))
        if b.estimate is not None:
            parts.append((b.estimate_span, lambda: self.line(1, f"estimate {b.estimate}")))
        for ch in b.chains:
            parts.append((ch.span, lambda ch=ch: self.cpt(f"chain {ch.node} given {ch.parent} = ", ch.cpt, ch.span)))
        self.parts(parts)
        self.flush(_end(b.span), 1)
        self.line(0, "}")

    def cpt(self, prefix: str, cpt: A.Cpt, span: A.Span) -> None:
        if isinstance(cpt, A.CptVector):
            self.fill(1, prefix + "[", [coerced(v) for v in cpt.values], "]")
        elif isinstance(cpt, A.CptUniform):
            self.line(1, prefix + "uniform")
        elif isinstance(cpt, A.CptCall):
            self.line(1, f"{prefix}{cpt.func}({coerced(cpt.arg)})")
        else:
            self.line(1, prefix + "{")
            heads = [", ".join(k if isinstance(k, str) else signed(k) for k in r.parents) + ":" for r in cpt.rows]
            width = max(len(h) for h in heads)
            for r, h in zip(cpt.rows, heads):
                self.flush(_start(r.span), 2)
                self.line(2, f"{h.ljust(width)} {' '.join(coerced(v) for v in r.values)}")
            self.flush(_end(span), 2)
            self.line(1, "}")

    def _one_item_block(self, head: str, entries: list[tuple[str, tuple[int, int] | None]], span: A.Span) -> None:
        if len(entries) == 1 and not self.pending_inside(span) and self.fits(0, f"{head} {{ {entries[0][0]} }}"):
            self.line(0, f"{head} {{ {entries[0][0]} }}")
            return
        if not entries and not self.pending_inside(span):
            self.line(0, f"{head} {{ }}")
            return
        self.line(0, f"{head} {{")
        for text, start in entries:
            self.flush(start, 1)
            self.line(1, text)
        self.flush(_end(span), 1)
        self.line(0, "}")

    def reward(self, r: A.RewardDecl) -> None:
        if any(isinstance(x, (A.Template, A.TemplateIf)) for x in r.acts + r.becomes):
            self.reward_with_templates(r)
            return
        entries = []
        if r.turn is not None:
            entries.append((f"turn {expr(r.turn)}", _start(r.turn.span)))
        if r.goal is not None:
            entries.append((f"goal {expr(r.goal)}", _start(r.goal.span)))
        for a in r.acts:
            entries.append((f"on {a.side} {patterns(a.patterns)} {expr(a.value)}", _start(a.span)))
        for b in r.becomes:
            entries.append((f"becomes {expr(b.condition)}: {expr(b.value)}", _start(b.span)))
        self._one_item_block("reward", _in_source_order(entries), r.span)

    def learning(self, lg: A.LearningDecl) -> None:
        entries = []
        for s in lg.settings:
            text = f"{s.name} {signed(s.value)}"
            if s.decay is not None:
                text += f" decay {signed(s.decay)}"
            if s.minimum is not None:
                text += f" min {signed(s.minimum)}"
            entries.append((text, _start(s.span)))
        self._one_item_block("learning", entries, lg.span)

    def reference(self, r: A.ReferenceDecl) -> None:
        """The figures' `=` aligned; a figure that is a number keeps its sign, `+` included."""
        pairs = [reference_pair(f) for f in r.figures]
        width = max((len(p) for p in pairs), default=0)
        entries = []
        for f, p in zip(r.figures, pairs):
            figure = f"+{number(f.figure.value)}" if isinstance(f.figure, A.Num) else expr(f.figure)
            note = f" {quote(f.note)}" if f.note is not None else ""
            entries.append((f"{p.ljust(width)} = {figure}{note}", _start(f.span)))
        self._one_item_block(f"reference {r.name} {quote(r.source)}", entries, r.span)


def reference_pair(f: A.RefFigure) -> str:
    def side(c: A.RefCondition) -> str:
        return "{" + ", ".join(c.channels) + "}" if c.written_as_set else c.channels[0]

    if f.subtrahend is None:
        return f"{side(f.minuend)}: last - first"
    return f"{side(f.minuend)} - {side(f.subtrahend)}"


_Entry = TypeVar("_Entry")
_Placed = list[tuple[_Entry, tuple[int, int] | None]]  # entries and where each starts, if known


def _in_source_order(entries: _Placed[_Entry]) -> _Placed[_Entry]:
    """Entries as they were written (so comments between them stay put); as given when
    some have no position (an AST built in code)."""
    if any(start is None for _, start in entries):
        return entries
    return sorted(entries, key=lambda e: e[1] or (0, 0))  # (none is None here)


def rate_text(r: A.Rate) -> str:
    """A channel's rate as written: a number, or an expression."""
    return signed(r) if isinstance(r, (int, float)) else expr(r)


def distribution(d: A.Distribution) -> str:
    return f"{d.name}({', '.join(coerced(v) for v in d.params)})"


def _observe(o: A.Observe) -> str:
    against = f" against {expr(o.against)}" if o.against is not None else ""
    when = f" when {expr(o.when)}" if o.when is not None else ""
    return f"observe {o.node} from {o.channel} {pattern(o.pattern)}{against}{when}"


def _test(t: A.TemplateIf) -> str:
    return f"{'not ' if t.negated else ''}{t.var}.{t.test}"
