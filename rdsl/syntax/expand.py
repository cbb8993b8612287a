"""Templates: declarations written once over the rows of a list, expanded at compile time.

    list Slots = [(Destination, Place, place), (Time, Hour, hour), (Mode, Access, access)]
    for S, D, s in Slots {
        predicate S(status: Status, confidence: Score)
        var heard_{s}: D
        on user Inform{S}(x: D) when S.status != grounded { heard_{s} := x }
        if not S.last { allow deciding_{S}: ImplicitConfirm(S), Request({S.next}) }
    }
    goal_reached := all S in Slots: S(grounded)

`expand(items)` runs right after parsing (`load_program`), before the checker, so every later
stage sees ordinary declarations. It is a pure rewriting of the syntax tree:

* `for V, … in LIST [before|after|except X] { … }` is its body once per row, in the list's order,
  row by row. The names stand for the row's columns from the left. It may stand among the
  declarations, in the user model (`respond` or `on system` items), in a reward block and among
  statements (`for S in Slots { … }` over a declared list is a template, over anything else the
  run-time loop).
* Inside, a name equal to a template variable is replaced by its value, and a name may splice one:
  `Inform{S}`, `heard_{s}`, `{S.next}`, `{S.prev}` (the neighbours in the list). A string splices
  `{S}` likewise, outside jinja's `{{ … }}`.
* `if S.first { … } else { … }` (or `S.last`, `not S.last`) keeps one branch for each row.
* `all OVER: PART` and `any OVER: PART` write PART once per row, joined as their place joins: `∧`
  and `∨` in a formula, `and` and `or` in an expression, `,` in a list of acts and `|` among
  alternative patterns. Inside a chain of its own kind a fold's parts join the chain, so an empty
  fold there leaves nothing.

Every node made by expansion keeps the span of its text in the template and records the instance
(`Span.instance`), so a diagnostic there reads "... (in the template instance S = Time, expanded
from line 30)". A literal in a template is one literal of the text: `rdsl.compiler.parameters`
names it once, and `--set` changes it in every instance.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass

from rdsl.diagnostics import Diagnostic, RdslError, suggest
from rdsl.syntax import ast as A

_SPLICE = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)(?:\.([A-Za-z_][A-Za-z0-9_]*))?\}")
_NEIGHBOURS = {"next": 1, "prev": -1}
_TESTS = ("first", "last")

# string fields that are text (a splice `{S}` is replaced) or kept as written; every other string is a name
_TEXT = {(A.Str, "value"), (A.ActDecl, "template"), (A.GameDecl, "title")}
_VERBATIM = {(A.Binary, "op"), (A.Unary, "op"), (A.ActDecl, "side"), (A.TriggerAct, "side"), (A.RewardAct, "side"),
             (A.ImportDecl, "path"), (A.SubgameDecl, "path"), (A.Fold, "kind")}
# tuples whose folds join them: formula parts, alternative patterns ('|'), lists of acts (',')
_JOINS = {(A.And, "parts"): "all", (A.Or, "parts"): "any", (A.TriggerAct, "patterns"): "any",
          (A.Respond, "patterns"): "any", (A.RewardAct, "patterns"): "any", (A.AllowDecl, "acts"): "all",
          (A.ChannelDecl, "carries"): "all", (A.FalseAlarm, "acts"): "all"}
_JOIN_WORDS = {"any": "alternatives ('|')", "all": "a list of acts (',')"}
_FORMULA = (A.Literal, A.FormRef, A.And, A.Or)
_DECLARED = (A.DomainDecl, A.PredicateDecl, A.FormDecl, A.ConstDecl, A.TableDecl, A.VarDecl, A.BeliefDecl,
             A.ParamDecl, A.OutcomeDecl, A.BaselineDecl)


class _Fail(Exception):
    def __init__(self, diagnostic: Diagnostic):
        super().__init__(diagnostic.message)
        self.diagnostic = diagnostic


def _fail(span: A.Span, message: str, hint: str | None = None) -> _Fail:
    return _Fail(Diagnostic("error", message, span, hint, code="template"))


@dataclass(frozen=True)
class _Bound:
    """A template variable bound to one row: the list, the row's index and the column it names."""

    name: str
    list: A.ListDecl
    index: int
    column: int

    @property
    def value(self) -> str:
        return self.list.rows[self.index][self.column]


@dataclass(frozen=True)
class _Env:
    bound: tuple[tuple[str, _Bound], ...] = ()
    frames: tuple[tuple[str, int], ...] = ()  # ("S = Time", the template's line), outermost first

    def get(self, name: str) -> _Bound | None:
        return next((b for n, b in self.bound if n == name), None)

    def names(self) -> list[str]:
        return [n for n, _ in self.bound]

    def note(self) -> str:
        if not self.frames:
            return ""
        rows = ", ".join(label for label, _ in self.frames)
        lines = [line for _, line in self.frames]
        if len(set(lines)) == 1:
            where = f"line {lines[0]}"
        else:
            where = "lines " + ", ".join(map(str, lines[:-1])) + f" and {lines[-1]}"
        return f"in the template instance {rows}, expanded from {where}"


def expand(items: tuple[A.Item, ...]) -> tuple[A.Item, ...]:
    """The items with every template expanded and every list declaration gone (RdslError on a mistake)."""
    if not any(_has_templates(i) for i in items):
        return items
    return _Expander(items).run()


def _has_templates(tree) -> bool:
    """Whether a tree holds anything expansion changes (a list, a template, a fold, a splice). A loop
    over a stack, not recursion: a legal sum of 20,000 terms nests deeper than Python's recursion limit."""
    stack = [tree]
    while stack:
        x = stack.pop()
        if isinstance(x, (A.ListDecl, A.Template, A.TemplateIf, A.Fold)):
            return True
        if isinstance(x, str):
            if _SPLICE.search(x) is not None:
                return True
        elif isinstance(x, tuple):
            stack.extend(x)
        elif dataclasses.is_dataclass(x) and not isinstance(x, (type, A.Span)):
            stack.extend(getattr(x, f.name) for f in dataclasses.fields(x))
    return False


class _Expander:
    def __init__(self, items: tuple[A.Item, ...]):
        self.items = items
        self.errors: list[Diagnostic] = []
        self.lists: dict[str, A.ListDecl] = {}

    def run(self) -> tuple[A.Item, ...]:
        for item in self.items:
            if isinstance(item, A.ListDecl):
                self._declare(item)
        out: list = []
        for item in self.items:
            if isinstance(item, A.ListDecl):
                continue
            try:
                out.extend(self.seq((item,), _Env(), A.Module, "items"))
            except _Fail as e:
                self.errors.append(e.diagnostic)
        self._list_names_free(out)
        if self.errors:
            raise RdslError(self.errors)
        return tuple(out)

    # ------------------------------------------------------------ lists
    def _declare(self, d: A.ListDecl) -> None:
        if d.name in self.lists:
            self.errors.append(Diagnostic("error", f"duplicate list '{d.name}'", d.span,
                                          f"first defined at {self.lists[d.name].span}", code="duplicate"))
            return
        if not d.rows:
            self.errors.append(Diagnostic("error", f"the list '{d.name}' is empty: a template over it would write "
                                                   "nothing", d.span, "give it one row or more", code="template"))
            return
        width = len(d.rows[0])
        for k, row in enumerate(d.rows[1:], 1):
            if len(row) != width:
                span = d.row_spans[k] if k < len(d.row_spans) else d.span
                self.errors.append(Diagnostic(
                    "error", f"row {k + 1} of the list '{d.name}' has {len(row)} name(s); its first row has {width}",
                    span, "every row names the same columns", code="template"))
                return
        self.lists[d.name] = d

    def _list_names_free(self, items: list) -> None:
        declared: dict[str, object] = {i.name: i for i in items if isinstance(i, _DECLARED)}
        declared.update((v.name, v) for u in items if isinstance(u, A.UserModel) for v in u.variables)
        declared.update((p.name, p) for u in items if isinstance(u, A.UserModel) for p in u.params)
        for name, d in self.lists.items():
            if name in declared:
                kind = type(declared[name]).__name__.removesuffix("Decl").lower()
                self.errors.append(Diagnostic("error", f"the list '{name}' has the name of a {kind}", d.span,
                                              "give the list a name of its own", code="duplicate"))

    def rows(self, over: A.Over, env: _Env, span: A.Span) -> list[tuple[A.ListDecl, int]]:
        """The rows an `over` runs over, checked: (list, row index) in the list's order."""
        span = self.span(span, env)
        d = self.lists.get(over.list)
        if d is None:
            hint = suggest(over.list, self.lists) or ("declare it: list NAME = [ROW, …]" if not self.lists else
                                                       f"lists: {', '.join(self.lists)}")
            raise _fail(span, f"unknown list '{over.list}'", hint)
        width = len(d.rows[0])
        if len(over.names) > width:
            raise _fail(span, f"{len(over.names)} names for the rows of '{d.name}', which have {width} column(s)",
                        "name the columns from the left; fewer names leave the last columns unnamed")
        for k, name in enumerate(over.names):
            if name in over.names[:k] or env.get(name) is not None:
                raise _fail(span, f"the template variable '{name}' is already bound here",
                            "give each template variable its own name")
        indices = list(range(len(d.rows)))
        if over.relation is not None:
            assert over.anchor is not None  # the parser makes relation and anchor together (_Relation)
            i = self._anchor(over, over.anchor, d, env, span)
            indices = {"before": indices[:i], "after": indices[i + 1:],
                       "except": indices[:i] + indices[i + 1:]}[over.relation]
        return [(d, i) for i in indices]

    def _anchor(self, over: A.Over, anchor: str, d: A.ListDecl, env: _Env, span: A.Span) -> int:
        """The row `before X`, `after X` or `except X` (X: over.anchor) is relative to: X is a variable of an
        enclosing template over the same list, or the first name of one of its rows."""
        bound = env.get(anchor)
        if bound is not None and bound.list is d:
            return bound.index
        firsts = [row[0] for row in d.rows]
        if bound is None and anchor in firsts:
            return firsts.index(anchor)
        outer = [n for n, b in env.bound if b.list is d]
        raise _fail(span, f"'{over.relation} {anchor}': '{anchor}' is neither a variable of an enclosing "
                          f"template over '{d.name}' nor a row of it",
                    f"did you mean '{outer[0]}'?" if outer else suggest(anchor, firsts) or
                    f"its rows: {', '.join(firsts)}")

    def instances(self, over: A.Over, env: _Env, span: A.Span) -> list[_Env]:
        """One environment per row: the names bound to its columns, the instance noted."""
        out = []
        for d, i in self.rows(over, env, span):
            bound = tuple((name, _Bound(name, d, i, k)) for k, name in enumerate(over.names))
            label = f"{over.names[0]} = {d.rows[i][0]}" if over.names else f"row {i + 1} of {d.name}"
            out.append(_Env(env.bound + bound, (*env.frames, (label, span.line))))
        return out

    # ------------------------------------------------------------ sequences
    def seq(self, xs: tuple, env: _Env, owner: type, field: str) -> list:
        """A tuple's elements, each expanded; templates, template tests and joining folds spliced in."""
        out: list = []
        for x in xs:
            if isinstance(x, A.Template):
                out.extend(self.template(x, env, owner, field))
            elif isinstance(x, A.TemplateIf):
                branch = x.then if self.test(x.var, x.test, x.negated, env, x.span) else x.orelse
                out.extend(self.seq(branch, env, owner, field))
            elif isinstance(x, A.For) and isinstance(x.iterable, A.Name) and x.iterable.id in self.lists:
                over = A.Over((x.var,), x.iterable.id, None, None, x.span)
                out.extend(self.template(A.Template(over, x.body, x.span), env, owner, field))
            elif isinstance(x, A.If) and self._is_test(x.cond, env):
                out.extend(self.seq(x.then if self._decide(x.cond, env) else x.orelse, env, owner, field))
            elif isinstance(x, A.Fold) and _JOINS.get((owner, field)) == x.kind:
                out.extend(self.node(x.body, e) for e in self.instances(x.over, env, x.span))
            elif isinstance(x, A.Fold) and (owner, field) in _JOINS and _fold_place(x) == "pattern":
                want = _JOINS[(owner, field)]
                raise _fail(self.span(x.span, env), f"'{x.kind}' does not join {_JOIN_WORDS[want]}: write '{want}'",
                            "'any' joins alternatives with '|'; 'all' joins a list of acts with ','")
            elif isinstance(x, A.ListDecl):
                raise _fail(self.span(x.span, env), "a list is declared at the top level: it cannot stand inside "
                                                    "a template", "move the 'list' declaration out of the template")
            elif isinstance(x, (A.GameDecl, A.ImportDecl, A.SubgameDecl)) and env.frames:
                word = {A.GameDecl: "game", A.ImportDecl: "import", A.SubgameDecl: "subgame"}[type(x)]
                raise _fail(self.span(x.span, env), f"'{word}' cannot stand inside a template",
                            f"move the '{word}' out of the template")
            else:
                out.append(self.value(owner, field, x, env))
        return out

    def template(self, t: A.Template, env: _Env, owner: type, field: str) -> list:
        out: list = []
        made: dict[str, _Env] = {}  # a declared name -> the instance that made it
        for inner in self.instances(t.over, env, t.span):
            produced = self.seq(t.body, inner, owner, field)
            if owner is A.Module:
                self._clashes(produced, inner, made)
            out.extend(produced)
        return out

    def _clashes(self, produced: list, inner: _Env, made: dict[str, _Env]) -> None:
        """Two instances of one template that declare the same name: the name needs a template variable."""
        for item in produced:
            key = _declared_name(item)
            if key is None:
                continue
            if key in made and made[key] is not inner:
                first = made[key].frames[-1][0]
                raise _fail(item.span, f"the instances {first} and {inner.frames[-1][0]} of the template both declare "
                                       f"{key}", "make the name from a template variable, as in heard_{S}")
            made[key] = inner

    # ------------------------------------------------------------ template tests
    def test(self, var: str, test: str, negated: bool, env: _Env, span: A.Span) -> bool:
        b = env.get(var)
        if b is None:
            raise _fail(self.span(span, env), f"unknown template variable '{var}'", self._hint(var, env))
        if test not in _TESTS:
            raise _fail(self.span(span, env), f"a template test is '{var}.first' or '{var}.last', not '{var}.{test}'")
        last = len(b.list.rows) - 1
        holds = b.index == 0 if test == "first" else b.index == last
        return holds != negated

    def _is_test(self, cond: A.Expr, env: _Env) -> bool:
        if isinstance(cond, A.Unary) and cond.op == "not":
            cond = cond.operand
        return (isinstance(cond, A.Attr) and isinstance(cond.obj, A.Name) and env.get(cond.obj.id) is not None
                and cond.name in _TESTS)

    def _decide(self, cond: A.Expr, env: _Env) -> bool:
        """The value of a test `_is_test` accepted: `[not] V.first` or `[not] V.last`."""
        negated = isinstance(cond, A.Unary)
        attr = cond.operand if isinstance(cond, A.Unary) else cond
        assert isinstance(attr, A.Attr) and isinstance(attr.obj, A.Name)  # _is_test held
        return self.test(attr.obj.id, attr.name, negated, env, cond.span)

    # ------------------------------------------------------------ nodes
    def value(self, owner: type, field: str, v, env: _Env):
        if isinstance(v, str):
            if (owner, field) in _VERBATIM:
                return v
            return self.text(v, env) if (owner, field) in _TEXT else self.name(v, env)
        if isinstance(v, A.Span):
            return self.span(v, env)
        if isinstance(v, tuple):
            out = tuple(self.seq(v, env, owner, field))
            if v and not out and _JOINS.get((owner, field)) == "any":
                raise _fail(self._where(env), "every alternative here is a fold with no rows: no act pattern is left",
                            "the fold needs a row, or another alternative beside it")
            return v if len(out) == len(v) and all(a is b for a, b in zip(out, v)) else out
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return self.node(v, env)
        return v

    def node(self, x, env: _Env):
        if isinstance(x, A.Fold):
            return self.fold(x, env)
        if isinstance(x, (A.And, A.Or)):
            return self.junction(x, env)
        if isinstance(x, A.Binary) and x.op in ("and", "or"):
            return self.chain(x, env)
        if isinstance(x, A.Attr) and isinstance(x.obj, A.Name) and env.get(x.obj.id) is not None:
            if x.name in _TESTS:
                raise _fail(self.span(x.span, env),
                            f"'{x.obj.id}.{x.name}' is a template test: it stands alone as the condition of an 'if'",
                            f"write 'if {x.obj.id}.{x.name} {{ … }}'")
            if x.name in _NEIGHBOURS:
                raise _fail(self.span(x.span, env),
                            f"a neighbour is spliced in braces: write '{{{x.obj.id}.{x.name}}}'")
        return self._fields(x, env)

    def _fields(self, x, env: _Env):
        """x with each field expanded (x itself when nothing changes)."""
        outer, span = self._at, getattr(x, "span", None)
        if isinstance(span, A.Span) and span.line:
            self._at = span
        try:
            changed = {}
            for f in dataclasses.fields(x):
                old = getattr(x, f.name)
                new = self.value(type(x), f.name, old, env)
                if new is not old:
                    changed[f.name] = new
            return dataclasses.replace(x, **changed) if changed else x
        finally:
            self._at = outer

    def span(self, s: A.Span, env: _Env) -> A.Span:
        return dataclasses.replace(s, instance=env.note()) if env.frames else s

    # ------------------------------------------------------------ names and strings
    def name(self, v: str, env: _Env) -> str:
        b = env.get(v)
        if b is not None:
            return b.value
        if "{" not in v:
            return v
        return _SPLICE.sub(lambda m: self._splice(m, v, env), v)

    def text(self, v: str, env: _Env) -> str:
        """A string with `{S}` spliced outside jinja's `{{ … }}`."""
        if "{" not in v or not env.frames:
            return v
        out, i = [], 0
        while i < len(v):
            if v.startswith(("{{", "}}"), i):
                out.append(v[i:i + 2])
                i += 2
                continue
            m = _SPLICE.match(v, i)
            if m:
                out.append(self._splice(m, v, env))
                i = m.end()
            else:
                out.append(v[i])
                i += 1
        return "".join(out)

    def _splice(self, m: re.Match, whole: str, env: _Env) -> str:
        var, attr = m.group(1), m.group(2)
        b = env.get(var)
        where = self._where
        if b is None:
            raise _fail(where(env), f"unknown template variable '{var}' in '{whole}'", self._hint(var, env))
        if attr is None:
            return b.value
        if attr not in _NEIGHBOURS:
            raise _fail(where(env), f"'{{{var}.{attr}}}' is not a neighbour: a name splices '{{{var}}}', "
                                    f"'{{{var}.next}}' or '{{{var}.prev}}'")
        k = b.index + _NEIGHBOURS[attr]
        if not 0 <= k < len(b.list.rows):
            end = "last" if attr == "next" else "first"
            test = "not " + var + "." + end
            raise _fail(where(env), f"'{{{var}.{attr}}}' is undefined in the {end} row of '{b.list.name}'",
                        f"keep it out of that row: 'if {test} {{ … }}'")
        return b.list.rows[k][b.column]

    def _hint(self, var: str, env: _Env) -> str:
        names = env.names()
        return suggest(var, names) or (f"the template variables here: {', '.join(names)}" if names
                                       else "a template variable is bound by 'for NAME in LIST { … }'")

    # the span a name's error is reported at: the innermost node being expanded (set by the walk)
    _at: A.Span = A.NOWHERE

    def _where(self, env: _Env) -> A.Span:
        return self.span(self._at, env)

    # ------------------------------------------------------------ folds
    def fold(self, x: A.Fold, env: _Env):
        """A fold standing alone: its parts joined into one formula or expression."""
        place = _fold_place(x)  # a fold of act patterns always stands in a list of them (the grammar)
        parts = [self.node(x.body, e) for e in self.instances(x.over, env, x.span)]
        if not parts:
            raise _fail(self.span(x.span, env),
                        f"'{x.kind} … in {_over_text(x.over)}' has no rows here, and nothing is left to write",
                        "the fold needs a row, or other parts beside it")
        span = self.span(x.span, env)
        if place == "formula":
            if len(parts) == 1:
                return parts[0]
            return (A.And if x.kind == "all" else A.Or)(tuple(parts), span)
        return _chain("and" if x.kind == "all" else "or", parts, span)

    def junction(self, x: A.And | A.Or, env: _Env):
        parts = self.seq(x.parts, env, type(x), "parts")
        if not parts:
            raise _fail(self.span(x.span, env), "every part of this formula is a fold with no rows here: nothing is "
                                                "left to write")
        if len(parts) == 1:
            return parts[0]
        if len(parts) == len(x.parts) and all(a is b for a, b in zip(parts, x.parts)):
            return x
        return type(x)(tuple(parts), self.span(x.span, env))

    def chain(self, x: A.Binary, env: _Env):
        """`a and all …: b and c`: the fold's parts join the chain (an and-fold in `and`, an or-fold in `or`)."""
        kind = "all" if x.op == "and" else "any"
        parts = _spine(x)
        if not any(isinstance(p, A.Fold) and p.kind == kind for p in parts):
            return self._fields(x, env)
        out: list[A.Expr] = []
        for p in parts:
            if isinstance(p, A.Fold) and p.kind == kind:
                out.extend(self.node(p.body, e) for e in self.instances(p.over, env, p.span))
            else:
                out.append(self.node(p, env))
        if not out:
            raise _fail(self.span(x.span, env), f"every part of this '{x.op}' is a fold with no rows here: nothing is "
                                                "left to write")
        return _chain(x.op, out, self.span(x.span, env))


def _spine(x: A.Binary) -> list[A.Expr]:
    """The operands of a left-nested chain of one operator: ((a op b) op c) -> [a, b, c]."""
    op, parts = x.op, []
    y: A.Expr = x
    while isinstance(y, A.Binary) and y.op == op:
        parts.append(y.right)
        y = y.left
    parts.append(y)
    return parts[::-1]


def _chain(op: str, parts: list, span: A.Span):
    left = parts[0]
    for p in parts[1:]:
        left = A.Binary(op, left, p, span)
    return left


def _fold_place(x: A.Fold) -> str:
    body = x.body
    while isinstance(body, A.Fold):
        body = body.body
    if isinstance(body, A.ActPattern):
        return "pattern"
    return "formula" if isinstance(body, _FORMULA) else "expression"


def _over_text(o: A.Over) -> str:
    return o.list + (f" {o.relation} {o.anchor}" if o.relation else "")


def _declared_name(item) -> str | None:
    if isinstance(item, A.ActDecl):
        params = ", ".join(p.value if isinstance(p, A.ParamConst) else f"{p.name}: {p.domain.name}"
                           for p in item.params)
        return f"the {item.side} act '{item.name}({params})'"
    if isinstance(item, _DECLARED):
        return f"'{item.name}'"
    return None
