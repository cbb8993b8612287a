"""Where each name of a game is declared and used: the symbol index behind hover, definition,
references, rename and completion.

It is built from the syntax tree (`rdsl.syntax.ast`) of a program and its sources, so it works on a
game that does not check. Names resolve as the checker resolves them (docs/language.md, section 10):
a bare name in an expression is a local, a constant, a variable, a belief, a predicate, then an
enumeration value. A *value* is one name across the game (the checker's symbols, `Sym(name)` at run
time): every enumeration that lists it and every act constant of that name declare it.

Symbols are keyed by tuples: ("domain", D), ("predicate", P), ("field", P, F), ("form", L),
("act", SIDE, A), ("value", V), ("const", C), ("var", V), ("belief", B), ("channel", C),
("node", B, N) and ("local", SCOPE, X) for pattern variables, act parameters, `for` and `let`.
"""

from __future__ import annotations

import bisect
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rdsl.syntax import ast as A

NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(?:-[A-Za-z][A-Za-z0-9_]*)*")
_TOKEN = re.compile(r'(?P<comment>//[^\n]*|#[^\n]*)|(?P<string>"[^"\\\n]*(?:\\.[^"\\\n]*)*")'
                    rf"|(?P<name>{NAME.pattern})|(?P<newline>\n)|.")
_PLACE = re.compile(r"\{\{[ \t\n]*([A-Za-z_][A-Za-z0-9_]*)[ \t\n]*\}\}")  # as rdsl.semantics.templates reads them
_FAR = (1 << 62, 0)


@dataclass(frozen=True)
class Token:
    line: int
    column: int  # 1-based, in characters, as the parser's spans
    end: int  # the column after its last character
    text: str
    string: bool = False


@dataclass(frozen=True)
class Occurrence:
    key: tuple
    file: str
    line: int
    column: int
    end: int
    decl: bool = False

    @property
    def name(self) -> str:
        return self.key[-1]


def tokens(text: str) -> list[Token]:
    """The names and strings of a file, in order; comments skipped."""
    out, line, start = [], 1, 0
    for m in _TOKEN.finditer(text):
        kind = m.lastgroup
        if kind == "newline":
            line, start = line + 1, m.end()
        elif kind in ("name", "string"):
            column = m.start() - start + 1
            out.append(Token(line, column, column + len(m.group()), m.group(), kind == "string"))
    return out


class _Tokens:
    def __init__(self, text: str):
        self.all = tokens(text)
        self.keys = [(t.line, t.column) for t in self.all]

    def find(self, name: str, after: tuple[int, int], before: tuple[int, int] = _FAR) -> Token | None:
        """The first name token `name` at or after `after`, before `before`."""
        for tok in self.all[bisect.bisect_left(self.keys, after):]:
            if (tok.line, tok.column) >= before:
                return None
            if tok.text == name and not tok.string:
                return tok
        return None

    def last_string(self, after: tuple[int, int], before: tuple[int, int]) -> Token | None:
        found = None
        for tok in self.all[bisect.bisect_left(self.keys, after):]:
            if (tok.line, tok.column) >= before:
                break
            found = tok if tok.string else found
        return found


def _start(span: A.Span) -> tuple[int, int]:
    return (span.line, span.column)


def _stop(span: A.Span) -> tuple[int, int]:
    return (span.end_line, span.end_column) if span.end_line else _FAR


@dataclass
class Index:
    """Every occurrence of every symbol of a program, and the syntax that declares each."""

    occurrences: list[Occurrence] = field(default_factory=list)
    declared: dict[tuple, list] = field(default_factory=dict)  # key -> [(declaring node, its item)]
    shared: set[tuple] = field(default_factory=set)  # symbols not written as themselves everywhere (templates)
    written: dict[tuple, list] = field(default_factory=dict)  # such a symbol's declarations: their spans
    _by_key: dict[tuple, list[Occurrence]] = field(default_factory=dict)
    _by_file: dict[str, list[Occurrence]] = field(default_factory=dict)

    def add(self, occ: Occurrence) -> None:
        self.occurrences.append(occ)
        self._by_key.setdefault(occ.key, []).append(occ)
        self._by_file.setdefault(occ.file, []).append(occ)

    def at(self, file: str, line: int, column: int) -> Occurrence | None:
        """The occurrence under a cursor (1-based; the column just after a name still counts)."""
        return next((o for o in self._by_file.get(file, ()) if o.line == line and o.column <= column <= o.end), None)

    def of(self, key: tuple) -> list[Occurrence]:
        return sorted(self._by_key.get(key, ()), key=lambda o: (o.file, o.line, o.column))

    def definitions(self, key: tuple) -> list[Occurrence]:
        return [o for o in self.of(key) if o.decl]

    def keys(self, kind: str) -> list[tuple]:
        """The declared symbols of a kind, in declaration order."""
        return [k for k in self.declared if k[0] == kind]

    def names(self, kind: str) -> set[str]:
        return {k[-1] for k in self.declared if k[0] == kind}


def build(items, texts: dict[str, str]) -> Index:
    """The index of a program's items (rdsl.syntax.parser.Program.items) over its sources' texts."""
    walker = _Walker(items, texts)
    for item in items:
        handler = _ITEMS.get(type(item))
        if handler is not None:
            handler(walker, item)
    return walker.index


# ---------------------------------------------------------------- the walk
class _Walker:
    def __init__(self, items, texts: dict[str, str]):
        self.texts = texts
        self._tokens: dict[str, _Tokens] = {}
        self.index = Index()
        self._seen: dict[tuple, tuple] = {}  # (file, line, column) -> the key found there
        self.domains = {i.name: i.domain for i in items if isinstance(i, A.DomainDecl)}
        self.predicates = {i.name: i for i in items if isinstance(i, A.PredicateDecl)}
        self.consts = {i.name for i in items if isinstance(i, (A.ConstDecl, A.TableDecl))}
        models = [i for i in items if isinstance(i, A.UserModel)]
        self.variables = {i.name for i in items if isinstance(i, (A.VarDecl, A.ParamDecl))}
        self.variables |= {v.name for m in models for v in m.variables}
        self.variables |= {p.name for m in models for p in m.params}
        self.beliefs = {i.name for i in items if isinstance(i, A.BeliefDecl)}
        self.acts: dict[tuple[str, str], list[A.ActDecl]] = {}
        for i in items:
            if isinstance(i, A.ActDecl):
                self.acts.setdefault((i.side, i.name), []).append(i)

    def tokens(self, file: str) -> _Tokens:
        if file not in self._tokens:
            self._tokens[file] = _Tokens(self.texts.get(file, ""))
        return self._tokens[file]

    def emit(self, key: tuple, span: A.Span, name: str, after=None, before=None, decl=False,
             node=None, owner=None) -> Token | None:
        """Record the name token `name` found at or after `after` (default: the span's start)."""
        if not span.line:
            return None
        tok = self.tokens(span.file).find(name, after or _start(span), before or _stop(span))
        if tok is None:  # made by a template (`Inform{S}`, or S standing for a list's row): not renamed
            self.index.shared.add(key)
            if decl:
                self.index.written.setdefault(key, []).append(span)
                self.index.declared.setdefault(key, []).append((node, owner))
            return None
        self.record(Occurrence(key, span.file, tok.line, tok.column, tok.end, decl))
        if decl:
            self.index.declared.setdefault(key, []).append((node, owner))
        return tok

    def record(self, occ: Occurrence) -> None:
        """Each spot once; a spot two symbols are found at is text that writes both (a template's)."""
        spot = (occ.file, occ.line, occ.column)
        if spot not in self._seen:
            self._seen[spot] = occ.key
            self.index.add(occ)
        elif self._seen[spot] != occ.key:
            self.index.shared.update((self._seen[spot], occ.key))

    def declare(self, key: tuple, node, span: A.Span, owner=None, after=None) -> Token | None:
        return self.emit(key, span, key[-1], after=after, decl=True, node=node, owner=owner)

    # -- what a name means
    def locals(self, scope) -> frozenset:
        """The local names a rule's (or response's, or observation's) patterns bind."""
        return frozenset(k[2] for k in self.index.declared if k[0] == "local" and k[1] == scope)

    def enum_values(self, d, seen: frozenset = frozenset()) -> set[str]:
        if isinstance(d, A.EnumDomain):
            return set(d.values)
        if isinstance(d, A.SeqDomain):
            return self.enum_values(d.element, seen)
        if isinstance(d, A.DomainRef) and d.name in self.domains and d.name not in seen:
            return self.enum_values(self.domains[d.name], seen | {d.name})
        return set()

    def act_constants(self, side: str, name: str) -> set[str]:
        out: set[str] = set()
        for decl in self.acts.get((side, name), ()):
            for p in decl.params:
                out |= {p.value} if isinstance(p, A.ParamConst) else self.enum_values(p.domain)
        return out

    def resolve(self, name: str, local: frozenset, scope) -> tuple:
        """The symbol a bare name in an expression reads, in the checker's order."""
        if name in local:
            return ("local", scope, name)
        for kind, names in (("const", self.consts), ("var", self.variables), ("belief", self.beliefs),
                            ("predicate", self.predicates)):
            if name in names:
                return (kind, name)
        return ("value", name)

    # -- domains and patterns
    def domain(self, d, owner=None) -> None:
        if isinstance(d, A.DomainRef):
            self.emit(("domain", d.name), d.span, d.name)
        elif isinstance(d, A.SeqDomain):
            self.domain(d.element, owner)
        elif isinstance(d, A.EnumDomain):
            after = _start(d.span)
            for v in d.values:
                tok = self.emit(("value", v), d.span, v, after=after, decl=True, node=d, owner=owner)
                after = (tok.line, tok.end) if tok else after

    def pattern(self, p: A.ActPattern, side: str, scope=None) -> None:
        """An act pattern; with a scope, its bare names that are not constants bind locals there."""
        if p.name != A.ANY_ACT:
            self.emit(("act", side, p.name), p.span, p.name)
        constants = self.act_constants(side, p.name)
        for arg in p.args:
            if isinstance(arg, A.PatName) and arg.name in self.consts and arg.name not in constants:
                self.emit(("const", arg.name), arg.span, arg.name, node=arg)  # a const's number (`Say(Five)`)
            elif isinstance(arg, A.PatName):
                binds = scope is not None and arg.name not in constants
                key = ("local", scope, arg.name) if binds else ("value", arg.name)
                self.emit(key, arg.span, arg.name, decl=binds, node=arg)
            elif isinstance(arg, A.PatTyped) and scope is not None:
                self.emit(("local", scope, arg.name), arg.span, arg.name, decl=True, node=arg)
            domain = getattr(arg, "domain", None)
            if domain is not None:
                self.domain(domain)

    # -- expressions and statements
    def expr(self, e, local: frozenset, scope) -> None:
        if e is not None:
            _EXPRS.get(type(e), _children)(self, e, local, scope)

    def block(self, stmts, local: frozenset, scope) -> None:
        for s in stmts:
            if isinstance(s, A.Let):
                self.expr(s.value, local, scope)
                self.emit(("local", scope, s.name), s.span, s.name, decl=True, node=s)
                local = local | {s.name}
            else:
                _STMTS[type(s)](self, s, local, scope)

    def template(self, a: A.ActDecl, scope) -> None:
        tok = self.tokens(a.span.file).last_string(_start(a.span), _stop(a.span))
        if tok is None:
            return
        params = {p.name for p in a.params if isinstance(p, A.ParamTyped)}
        for m in _PLACE.finditer(tok.text):
            name = m.group(1)
            key = ("local", scope, name) if name in params else self.resolve(name, frozenset(), scope)
            if key[0] == "value":
                continue
            column = tok.column + m.start(1)
            self.record(Occurrence(key, a.span.file, tok.line, column, column + len(name)))


def _children(w: _Walker, e, local, scope) -> None:
    """Any expression: its sub-expressions."""
    for name in ("obj", "index", "low", "high", "operand", "left", "right", "cond", "then", "orelse"):
        w.expr(getattr(e, name, None), local, scope)
    for x in getattr(e, "items", ()) or ():
        w.expr(x, local, scope)


def _name(w: _Walker, e: A.Name, local, scope) -> None:
    w.emit(w.resolve(e.id, local, scope), e.span, e.id)


def _call(w: _Walker, e: A.Call, local, scope) -> None:
    named = {"draw": "domain", "belief": "belief"}.get(e.func)
    for arg in e.args:
        if named and isinstance(arg, A.Name):
            w.emit((named, arg.id), arg.span, arg.id)
        else:
            w.expr(arg, local, scope)


def _attr(w: _Walker, e: A.Attr, local, scope) -> None:
    obj = e.obj
    if isinstance(obj, A.Name) and obj.id in w.predicates and obj.id not in local:
        w.emit(("predicate", obj.id), obj.span, obj.id)
        w.emit(("field", obj.id, e.name), e.span, e.name, after=_stop(obj.span))
    else:
        w.expr(obj, local, scope)


_Walk = Callable[[_Walker, Any, frozenset, Any], None]  # one kind of node: (walker, node, local names, scope)
_EXPRS: dict[type, _Walk] = {A.Name: _name, A.Call: _call, A.Attr: _attr,
                             A.Num: lambda *a: None, A.Str: lambda *a: None}


def _assign(w: _Walker, s: A.Assign, local, scope) -> None:
    key = w.resolve(s.target, local, scope)
    tok = w.emit(key, s.span, s.target)
    if s.field is not None and key[0] == "predicate" and tok is not None:
        w.emit(("field", s.target, s.field), s.span, s.field, after=(tok.line, tok.end))
    w.expr(s.value, local, scope)


def _if(w: _Walker, s: A.If, local, scope) -> None:
    w.expr(s.cond, local, scope)
    w.block(s.then, local, scope)
    w.block(s.orelse, local, scope)


def _choose(w: _Walker, s: A.Choose, local, scope) -> None:
    for c in s.choices:
        w.expr(c.probability, local, scope)
        w.block(c.body, local, scope)


def _maybe(w: _Walker, s: A.Maybe, local, scope) -> None:
    w.expr(s.probability, local, scope)
    w.block(s.then, local, scope)
    w.block(s.orelse, local, scope)


def _for(w: _Walker, s: A.For, local, scope) -> None:
    w.emit(("local", scope, s.var), s.span, s.var, decl=True, node=s)
    w.expr(s.iterable, local, scope)
    w.block(s.body, local | {s.var}, scope)


def _say(w: _Walker, s: A.Say, local, scope) -> None:
    w.emit(("act", "user", s.act), s.span, s.act)
    for arg in s.args:
        w.expr(arg, local, scope)


def _reset(w: _Walker, s: A.Reset, local, scope) -> None:
    w.emit(("belief", s.belief), s.span, s.belief)


_STMTS: dict[type, _Walk] = {
    A.Assign: _assign, A.If: _if, A.Choose: _choose, A.Maybe: _maybe, A.For: _for, A.Say: _say, A.Reset: _reset}


# ---------------------------------------------------------------- items
def _scope(span: A.Span) -> tuple:
    return (span.file, span.line, span.column)


def _domain_decl(w: _Walker, d: A.DomainDecl) -> None:
    w.declare(("domain", d.name), d, d.span, owner=d)
    w.domain(d.domain, owner=d)


def _predicate(w: _Walker, p: A.PredicateDecl) -> None:
    w.declare(("predicate", p.name), p, p.span, owner=p)
    for f in p.fields:
        if not p.single:
            w.declare(("field", p.name, f.name), f, f.span, owner=p)
        w.domain(f.domain, owner=p)


def _formula(w: _Walker, f) -> None:
    if isinstance(f, A.FormRef):
        w.emit(("form", f.name), f.span, f.name)
    elif isinstance(f, A.Literal):
        _literal(w, f)
    else:
        for part in f.parts:
            _formula(w, part)


def _literal(w: _Walker, lit: A.Literal) -> None:
    w.emit(("predicate", lit.predicate), lit.span, lit.predicate)
    decl = w.predicates.get(lit.predicate)
    fields = decl.fields if decl is not None else ()
    single = decl.single if decl is not None else False
    for k, arg in enumerate(lit.args):
        if not isinstance(arg, A.ArgName):
            continue
        f = fields[k] if k < len(fields) else None
        if f is not None and arg.name == f.name and arg.name not in w.enum_values(f.domain):
            if not single:  # a binding: the field's own name
                w.emit(("field", lit.predicate, f.name), arg.span, arg.name)
        else:
            w.emit(("value", arg.name), arg.span, arg.name)


def _form(w: _Walker, f: A.FormDecl) -> None:
    w.declare(("form", f.name), f, f.span, owner=f)
    _formula(w, f.formula)


def _goal(w: _Walker, g: A.GoalDecl) -> None:
    w.emit(("form", g.form), g.span, g.form)


def _act(w: _Walker, a: A.ActDecl) -> None:
    scope = _scope(a.span)
    w.declare(("act", a.side, a.name), a, a.span, owner=a)
    for p in a.params:
        if isinstance(p, A.ParamConst):
            w.emit(("value", p.value), p.span, p.value, decl=True, node=p, owner=a)
        else:
            w.emit(("local", scope, p.name), p.span, p.name, decl=True, node=p)
            w.domain(p.domain)
    if a.template is not None:
        w.template(a, scope)
    if a.invokes is not None:  # the arguments read the act's parameters; their names are the sub-game's
        local = w.locals(scope)
        for e in (*(arg.value for arg in a.invokes.args), a.invokes.within):
            w.expr(e, local, scope)


def _allow(w: _Walker, a: A.AllowDecl) -> None:
    for name, span in zip(a.forms, a.form_spans or (a.span,) * len(a.forms)):
        w.emit(("form", name), span, name)
    for p in a.acts:
        w.pattern(p, "system")


def _const(w: _Walker, c: A.ConstDecl) -> None:
    w.declare(("const", c.name), c, c.span, owner=c)
    w.expr(c.value, frozenset(), None)


def _table(w: _Walker, t: A.TableDecl) -> None:
    w.declare(("const", t.name), t, t.span, owner=t)
    w.domain(t.key)
    w.domain(t.domain, owner=t)
    for entry in t.entries:
        w.emit(("value", entry.key), entry.span, entry.key)
        w.expr(entry.value, frozenset(), None)


def _var(w: _Walker, v: A.VarDecl | A.ParamDecl) -> None:
    w.declare(("var", v.name), v, v.span, owner=v)
    w.domain(v.domain, owner=v)
    w.expr(v.init if isinstance(v, A.VarDecl) else v.default, frozenset(), None)


def _outcome(w: _Walker, o: A.OutcomeDecl) -> None:
    w.domain(o.domain, owner=o)
    w.expr(o.value, frozenset(), None)


def _baseline(w: _Walker, b: A.BaselineDecl) -> None:
    for line in b.lines:
        scope = _scope(line.span)
        w.pattern(line.pattern, "system", scope)
        w.expr(line.when, w.locals(scope), scope)


def _rule(w: _Walker, r: A.RuleDecl) -> None:
    scope = _scope(r.span)
    if isinstance(r.trigger, A.TriggerAct):
        for p in r.trigger.patterns:
            w.pattern(p, r.trigger.side, scope)
    local = w.locals(scope)
    w.expr(r.when, local, scope)
    w.block(r.body, local, scope)


def _responds(w: _Walker, responses) -> None:
    for r in responses:
        scope = _scope(r.span)
        for p in r.patterns:
            w.pattern(p, "system", scope)
        local = w.locals(scope)
        w.expr(r.when, local, scope)
        w.block(r.body, local, scope)


def _user(w: _Walker, m: A.UserModel) -> None:
    for p in m.params:
        _var(w, p)
    for v in m.variables:
        _var(w, v)
    if m.silence is not None:
        w.pattern(m.silence, "user")
    _responds(w, m.responses + m.notices)
    w.block(m.otherwise or (), frozenset(), _scope(m.span))
    w.block(m.on_start, frozenset(), _scope(m.span))


def _channel(w: _Walker, c: A.ChannelDecl) -> None:
    w.declare(("channel", c.name), c, c.span, owner=c)
    for p in c.carries:
        w.pattern(p, "user")
    alarm = c.false_alarm
    rates = (c.error, c.miss, alarm.rate if alarm is not None else None, *(k.when for k in c.confidences))
    for e in rates:  # a rate written as a number is no expression
        if e is not None and not isinstance(e, (int, float)):
            w.expr(e, frozenset(), None)
    for p in (*(alarm.acts if alarm is not None else ()), *(x for r in c.confusions for x in (r.act, *(
            t.act for t in r.targets)))):
        w.pattern(p, "user")


def _belief(w: _Walker, b: A.BeliefDecl) -> None:
    w.declare(("belief", b.name), b, b.span, owner=b)
    w.domain(b.domain, owner=b)
    for e in (b.slots, b.start):
        w.expr(e, frozenset(), None)
    for n in b.nodes:
        _node(w, b, n)
    for o in b.observes:
        tok = w.emit(("node", b.name, o.node), o.span, o.node)
        w.emit(("channel", o.channel), o.span, o.channel, after=(tok.line, tok.end) if tok else None)
        scope = _scope(o.span)
        w.pattern(o.pattern, "user", scope)
        local = w.locals(scope)
        for guard in (getattr(o, "against", None), getattr(o, "when", None)):  # `against EXPR`, `when EXPR`
            w.expr(guard, local, scope)
    for af in b.afters:  # `observe NODE after G: EXPR`
        w.emit(("node", b.name, af.node), af.span, af.node)
        w.expr(af.value, frozenset(), None)
    if b.estimate is not None:
        w.emit(("node", b.name, b.estimate), b.estimate_span, b.estimate)
    for c in b.chains:
        tok = w.emit(("node", b.name, c.node), c.span, c.node)
        w.emit(("node", b.name, c.parent), c.span, c.parent, after=(tok.line, tok.end) if tok else None)
        _cpt(w, c.cpt)


def _node(w: _Walker, b: A.BeliefDecl, n: A.BeliefNode) -> None:
    w.declare(("node", b.name, n.name), n, n.span, owner=b)
    w.domain(n.domain, owner=b)
    after = _stop(n.domain.span) if n.domain.span.line else None
    for parent in n.parents:
        tok = w.emit(("node", b.name, parent), n.span, parent, after=after)
        after = (tok.line, tok.end) if tok else after
    _cpt(w, n.cpt)


def _cpt(w: _Walker, cpt) -> None:
    for row in getattr(cpt, "rows", ()):
        after = _start(row.span)
        for name in row.parents:
            if not isinstance(name, str):  # a number of a range: no name to find or rename
                continue
            tok = w.emit(("value", name), row.span, name, after=after)
            after = (tok.line, tok.end) if tok else after


def _reward(w: _Walker, r: A.RewardDecl) -> None:
    for e in (r.turn, r.goal):
        w.expr(e, frozenset(), None)
    for ra in r.acts:
        for p in ra.patterns:
            w.pattern(p, ra.side)
        w.expr(ra.value, frozenset(), None)
    for b in r.becomes:
        w.expr(b.condition, frozenset(), None)
        w.expr(b.value, frozenset(), None)


def _reference(w: _Walker, r: A.ReferenceDecl) -> None:
    """A reference block's conditions name channels (or `joint`); its figures are expressions."""
    for figure in r.figures:
        for condition in (figure.minuend, figure.subtrahend):
            if condition is None:
                continue
            after = _start(condition.span)
            for name in condition.channels:
                if name == "joint" and not condition.written_as_set:
                    continue
                tok = w.emit(("channel", name), condition.span, name, after=after)
                after = (tok.line, tok.end) if tok else after
        w.expr(figure.figure, frozenset(), None)


_ITEMS: dict[type, Callable[[_Walker, Any], None]] = {
    A.DomainDecl: _domain_decl, A.PredicateDecl: _predicate, A.FormDecl: _form, A.GoalDecl: _goal,
    A.ActDecl: _act, A.AllowDecl: _allow, A.ConstDecl: _const, A.TableDecl: _table, A.VarDecl: _var,
    A.RuleDecl: _rule, A.UserModel: _user, A.ChannelDecl: _channel, A.BeliefDecl: _belief, A.RewardDecl: _reward,
    A.ReferenceDecl: _reference, A.ParamDecl: _var, A.OutcomeDecl: _outcome, A.BaselineDecl: _baseline,
}
