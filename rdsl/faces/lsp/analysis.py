"""What `rdsl lsp` knows about one document, with no LSP in it: its diagnostics (those of `rdsl
check`), its symbol index, and what hover, completion, document symbols and rename answer.

Positions here are the parser's: lines and columns from 1, in characters. rdsl/faces/lsp/server.py
turns them into the editor's.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field
from pathlib import Path

from rdsl.compiler.compile import DEFAULT_STATE_BUDGET, compile_program
from rdsl.compiler.game import CompiledGame
from rdsl.compiler.hierarchy import compile_tree
from rdsl.diagnostics import Diagnostic, RdslError
from rdsl.faces.lsp.index import NAME, Index, Occurrence, build
from rdsl.syntax import ast as A
from rdsl.syntax import format as F
from rdsl.syntax.hierarchy import load_tree
from rdsl.syntax.parser import Program, grammar_path

MAX_LISTED = 12  # acts, forms or labels a hover lists before "and N more"


@dataclass
class Analysis:
    """One version of a document: what `rdsl check` says of it, and what is known of its names."""

    path: str  # the name diagnostics give the document (its absolute path)
    text: str
    version: int | None
    diagnostics: list[Diagnostic]
    program: Program | None = None  # None when the text (or an import) does not parse
    index: Index | None = None
    game: CompiledGame | None = None  # when the game compiles
    info: dict | None = None  # rdsl.compiler.summary.summary(game): coverage, states, allowed acts
    options: dict = field(default_factory=dict)  # how it was checked: budget, import_path, replaced

    @property
    def errors(self) -> list[Diagnostic]:
        return [d for d in self.diagnostics if d.is_error]


def analyse(path: str, text: str, version: int | None = None, *, budget: int = DEFAULT_STATE_BUDGET,
            import_path: tuple = (), replaced: dict[str, str] | None = None) -> Analysis:
    """Parse, check and compile a document's text as `rdsl check` does (`compile_file` is these two
    steps); imports are read from disk, or from `replaced` (the editor's unsaved texts, by the names
    diagnostics give them), under the rules of docs/language.md, section 1."""
    options = {"budget": budget, "import_path": tuple(import_path), "replaced": dict(replaced or {})}
    try:
        tree = load_tree(path, text, import_path, replaced)  # a root's sub-games too, each checked as alone
    except RdslError as e:
        return Analysis(path, text, version, e.diagnostics, options=options)
    program = tree.program
    index = build(program.items, program.sources.texts)
    try:
        game, diags = compile_tree(tree, budget=budget) if tree.children else compile_program(program, budget=budget)
    except RdslError as e:
        return Analysis(path, text, version, e.diagnostics, program, index, options=options)
    from rdsl.compiler.summary import summary

    return Analysis(path, text, version, diags, program, index, game, summary(game), options)


@functools.cache
def keywords() -> frozenset[str]:
    """The grammar's words (`"game"`, `"allow"`, …, and the word operators)."""
    text = grammar_path().read_text(encoding="utf-8")
    return frozenset(re.findall(r'"([a-z]+)"', text)) | {"and", "or", "not", "in"}


# ---------------------------------------------------------------- hover
def hover(a: Analysis, occ: Occurrence) -> str | None:
    """Markdown about the symbol under the cursor: what it is, and what the compiler says of it."""
    describe = _HOVERS.get(occ.key[0])
    return describe(a, occ.key) if describe is not None else None


def _code(*lines: str) -> str:
    return "```rdsl\n" + "\n".join(lines) + "\n```"


def _listed(names: list[str]) -> str:
    shown = ", ".join(f"`{n}`" for n in names[:MAX_LISTED])
    return shown + (f" and {len(names) - MAX_LISTED} more" if len(names) > MAX_LISTED else "") if names else "none"


def _decls(a: Analysis, key: tuple) -> list:
    assert a.index is not None  # a hover is of an occurrence, and only an index holds occurrences
    return [node for node, _ in a.index.declared.get(key, ())]


def _predicate_text(p: A.PredicateDecl) -> str:
    if p.single:
        return f"predicate {p.name} = {F.domain(p.fields[0].domain)}"
    return f"predicate {p.name}(" + ", ".join(f"{f.name}: {F.domain(f.domain)}" for f in p.fields) + ")"


def _hover_predicate(a: Analysis, key: tuple) -> str | None:
    decls = _decls(a, key)
    if not decls:
        return None
    text = _code(_predicate_text(decls[0]))
    info = next((p for p in (a.info or {}).get("predicates", ()) if p["name"] == key[1]), None)
    if info is None:
        return text
    label = (lambda f: "its value") if decls[0].single else (lambda f: f"`{f['name']}`")
    return text + "\n\n" + "\n".join(f"- {label(f)}: {f['domain']}, {f['size']:,} values" for f in info["fields"])


def _hover_field(a: Analysis, key: tuple) -> str | None:
    decls = _decls(a, key)
    if not decls:
        return None
    text = f"**field** `{key[2]}` of predicate `{key[1]}`\n\n" + _code(f"{key[2]}: {F.domain(decls[0].domain)}")
    info = next((p for p in (a.info or {}).get("predicates", ()) if p["name"] == key[1]), None)
    f = next((f for f in (info or {}).get("fields", ()) if f["name"] == key[2]), None)
    return text + (f"\n\n{f['size']:,} values" if f else "")


def _hover_form(a: Analysis, key: tuple) -> str | None:
    decls = _decls(a, key)
    if not decls:
        return None
    out = [_code(f"{key[1]} := {F.formula(decls[0].formula)}")]
    info = next((f for f in (a.info or {}).get("forms", ()) if f["name"] == key[1]), None)
    if info is None:
        out.append("_coverage, states and allowed acts appear when the game compiles_")
        return "\n\n".join(out)
    bound = f" (binds {', '.join(info['bound'])})" if info["bound"] else ""
    lines = [f"- coverage: {info['coverage']:,} propositional states",
             f"- relational states: {info['states']:,}{bound}",
             f"- allowed acts: {_listed(info['allowed'])}"]
    if info["goal"]:
        lines.append("- the goal: the dialogue ends when it holds")
    if info["shadowed"]:
        lines.append("- never the most specific form: it is never the current state")
    return "\n\n".join(out) + "\n\n" + "\n".join(lines)


def _hover_act(a: Analysis, key: tuple) -> str | None:
    decls = _decls(a, key)
    if not decls:
        return None
    out = [_code(*(F.act_signature(d) + (f" {F.quote(d.template)}" if d.template is not None else "")
                   for d in decls))]
    if a.game is not None:
        model = a.game.model
        acts = model.system_acts if key[1] == "system" else model.user_acts
        labels = [x.label for x in acts if x.name == key[2]]
        out.append(f"- {len(labels)} act{'s' if len(labels) != 1 else ''}: {_listed(labels)}")
        if key[1] == "system":
            forms = [f["name"] for f in (a.info or {}).get("forms", ()) if any(x in f["allowed"] for x in labels)]
            out.append(f"- allowed in: {_listed(forms)}")
        else:
            mine = {i for i, x in enumerate(acts) if x.name == key[2]}
            channels = [c.name for c in model.channels if mine & set(c.carries)]
            out.append(f"- carried by: {_listed(channels) if channels else 'no channel (perceived exactly)'}")
    return out[0] + ("\n\n" + "\n".join(out[1:]) if len(out) > 1 else "")


def _owner_text(node, owner) -> str:
    if isinstance(node, A.ParamConst):
        return f"a constant of {owner.side} act `{owner.name}`"
    if isinstance(owner, A.DomainDecl):
        return f"domain `{owner.name}`"
    what = {A.PredicateDecl: "predicate", A.VarDecl: "variable", A.TableDecl: "table", A.BeliefDecl: "belief",
            A.ParamDecl: "parameter", A.OutcomeDecl: "outcome"}
    kind = what.get(type(owner))
    return f"{kind} `{owner.name}`" if kind else "an enumeration"


def _hover_value(a: Analysis, key: tuple) -> str | None:
    assert a.index is not None  # as in _decls
    owners = list(dict.fromkeys(_owner_text(n, o) for n, o in a.index.declared.get(key, ())))
    if not owners:
        return None
    return f"**value** `{key[1]}` of " + ", ".join(owners)


def _hover_domain(a: Analysis, key: tuple) -> str | None:
    decls = _decls(a, key)
    if not decls:
        return None
    text = _code(f"domain {key[1]} = {F.domain(decls[0].domain)}")
    if a.game is not None:
        dom = next((d for d in a.game.model.domains if d.name == key[1]), None)
        text += f"\n\n{dom.size:,} values" if dom is not None else ""
    return text


def _hover_const(a: Analysis, key: tuple) -> str | None:
    decls = _decls(a, key)
    if not decls:
        return None
    d = decls[0]
    if isinstance(d, A.TableDecl):
        return _code(f"const {d.name}: {d.key.name} -> {F.domain(d.domain)}") + f"\n\n{len(d.entries)} entries"
    text = _code(f"const {d.name} = {F.expr(d.value)}")
    value = dict(a.game.model.consts).get(d.name) if a.game is not None else None
    return text + (f"\n\n= `{value!r}`" if value is not None else "")


def _hover_var(a: Analysis, key: tuple) -> str | None:
    decls = _decls(a, key)
    if not decls:
        return None
    d = decls[0]
    if isinstance(d, A.ParamDecl):
        init = f" = {F.expr(d.default)}" if d.default is not None else ""
        text = _code(f"param {d.name}: {F.domain(d.domain)}{init}") + "\n\na parameter: set when the game is invoked"
    else:
        init = f" = {F.expr(d.init)}" if d.init is not None else ""
        text = _code(f"var {d.name}: {F.domain(d.domain)}{init}")
    variables = a.game.model.variables if a.game is not None else ()
    users = [v for v in variables if v.name == d.name and v.owner == "user"]
    return text + ("\n\nknown to the simulated user only" if users else "")


def _hover_belief(a: Analysis, key: tuple) -> str | None:
    decls = _decls(a, key)
    if not decls:
        return None
    b = decls[0]
    lines = [f"- nodes: {_listed([n.name for n in b.nodes])}", f"- estimate: `{b.estimate}`"]
    if b.slots is not None:
        lines.insert(0, f"- slots: {F.expr(b.slots)}")
    return _code(f"belief {b.name}: {F.domain(b.domain)}") + "\n\n" + "\n".join(lines)


def _hover_channel(a: Analysis, key: tuple) -> str | None:
    decls = _decls(a, key)
    if not decls:
        return None
    c = decls[0]
    lines = [f"- error: {F.rate_text(c.error) if c.error is not None else 0}"]
    if c.miss is not None:
        lines.append(f"- miss: {F.rate_text(c.miss)}")
    if c.false_alarm is not None:
        acts = F.patterns(c.false_alarm.acts) or "what it carries"
        lines.append(f"- false alarm: {F.rate_text(c.false_alarm.rate)} per user turn, of {acts}")
    lines += [f"- confuse {F.pattern(r.act)} as " + ", ".join(f"{F.pattern(t.act)} {F.coerced(t.probability)}"
                                                          for t in r.targets) for r in c.confusions]
    if c.right is not None:
        lines.append(f"- confidence: {F.distribution(c.right)} right, {F.distribution(c.wrong)} wrong")
    lines += [f"- confidence: {F.distribution(k.right)} right, {F.distribution(k.wrong)} wrong when {F.expr(k.when)}"
              for k in c.confidences if k.when is not None]
    lines.append(f"- carries: {F.patterns(c.carries) or 'nothing'}")
    return f"**channel** `{c.name}`\n\n" + "\n".join(lines)


def _hover_node(a: Analysis, key: tuple) -> str | None:
    decls = _decls(a, key)
    if not decls:
        return None
    n = decls[0]
    given = f" given {', '.join(n.parents)}" if n.parents else ""
    return f"**node** `{n.name}` of belief `{key[1]}`\n\n" + _code(f"node {n.name}: {F.domain(n.domain)}{given}")


def _hover_local(a: Analysis, key: tuple) -> str | None:
    decls = _decls(a, key)
    if not decls:
        return None
    d = decls[0]
    what = {A.PatName: "a pattern variable", A.PatTyped: "a pattern variable", A.ParamTyped: "an act parameter",
            A.For: "a 'for' variable", A.Let: "a 'let' value"}.get(type(d), "a local name")
    domain = getattr(d, "domain", None)
    return f"`{key[2]}`: {what}" + (f" over `{domain.name}`" if isinstance(domain, A.DomainRef) else "")


_HOVERS = {"predicate": _hover_predicate, "field": _hover_field, "form": _hover_form, "act": _hover_act,
           "value": _hover_value, "domain": _hover_domain, "const": _hover_const, "var": _hover_var,
           "belief": _hover_belief, "channel": _hover_channel, "node": _hover_node, "local": _hover_local}


# ---------------------------------------------------------------- completion
@dataclass(frozen=True)
class Completion:
    label: str
    kind: str  # a symbol kind of the index, or "keyword"
    detail: str = ""


_PATTERN_SIDE = [(re.compile(r"\b(on\s+system|respond)\s+(?:[^{]*\|\s*)?[\w-]*$"), "system"),
                 (re.compile(r"^\s*allow\s[^:]*:.*?[\w-]*$"), "system"),
                 (re.compile(r"\b(on\s+user|carries|silence|say|from\s+[\w-]+)\s+(?:[^{]*[|,]\s*)?[\w-]*$"), "user")]
_FORMS = re.compile(r"^\s*(allow\s[^:]*|goal\s+[\w-]*)$")
_ATTR = re.compile(r"([A-Za-z_][\w-]*)\.[\w-]*$")


def completions(index: Index, prefix: str) -> list[Completion]:
    """What may be written at the end of `prefix` (the line up to the cursor)."""
    m = _ATTR.search(prefix)
    if m and m.group(1) in index.names("predicate"):
        return [Completion(k[2], "field", f"field of {k[1]}") for k in index.keys("field") if k[1] == m.group(1)]
    call = _open_call(prefix)
    if call is not None:
        return _arguments(index, *call)
    if _FORMS.search(prefix):
        return [Completion(k[1], "form") for k in index.keys("form")]
    for pattern, side in _PATTERN_SIDE:
        if pattern.search(prefix):
            return [Completion(k[2], "act", f"{side} act") for k in index.keys("act") if k[1] == side]
    return _everything(index)


def _open_call(prefix: str) -> tuple[str, int, bool] | None:
    """The name before the innermost '(' still open at the end of `prefix`, the argument's index, and
    whether it follows `say` (whose arguments are expressions)."""
    depth, commas = 0, 0
    for i in range(len(prefix) - 1, -1, -1):
        c = prefix[i]
        if c in ")]}":
            depth += 1
        elif c in "[{":
            if depth == 0:
                return None
            depth -= 1
        elif c == "(":
            if depth == 0:
                m = re.search(rf"(\bsay\s+)?({NAME.pattern})\s*$", prefix[:i])
                return (m.group(2), commas, bool(m.group(1))) if m else None
            depth -= 1
        elif c == "," and depth == 0:
            commas += 1
    return None


def _arguments(index: Index, name: str, k: int, said: bool) -> list[Completion]:
    """A literal's argument (the field's values, its own name, '_') or an act pattern's (its constants)."""
    decls = [n for n, _ in index.declared.get(("predicate", name), ())]
    if decls and k < len(decls[0].fields):
        f = decls[0].fields[k]
        values = _enum_values(index, f.domain)
        out = [Completion(v, "value", f"a value of {name}") for v in values]
        if not decls[0].single:
            out.append(Completion(f.name, "field", "binds the field"))
        return [*out, Completion("_", "keyword", "leaves the field free")]
    acts = [n for side in ("system", "user") for n, _ in index.declared.get(("act", side, name), ())]
    if acts and not said:
        consts = sorted({v for a in acts for p in a.params
                         for v in ([p.value] if isinstance(p, A.ParamConst) else _enum_values(index, p.domain))})
        return [Completion(c, "value", f"an argument of {name}") for c in consts] + [Completion("_", "keyword")]
    return _everything(index)


def _enum_values(index: Index, d, seen: frozenset = frozenset()) -> list[str]:
    if isinstance(d, A.EnumDomain):
        return list(d.values)
    decl = [n for n, _ in index.declared.get(("domain", getattr(d, "name", None)), ())]
    if isinstance(d, A.DomainRef) and decl and d.name not in seen:
        return _enum_values(index, decl[0].domain, seen | {d.name})
    return []


def _everything(index: Index) -> list[Completion]:
    out = []
    for kind in ("predicate", "form", "var", "const", "belief", "domain", "channel", "value"):
        out += [Completion(k[-1], kind) for k in index.keys(kind)]
    out += [Completion(k[2], "act", f"{k[1]} act") for k in index.keys("act")]
    return out + [Completion(w, "keyword") for w in sorted(keywords())]


# ---------------------------------------------------------------- document symbols
@dataclass
class Symbol:
    name: str
    kind: str
    detail: str
    span: A.Span  # the whole declaration
    selection: tuple[int, int, int]  # line, column, end column of its name
    children: list[Symbol] = field(default_factory=list)


def symbols(a: Analysis) -> list[Symbol]:
    """The outline of the document's own declarations (not its imports'), in order."""
    assert a.program is not None  # the outline is asked of a document that parses
    out = []
    for item in a.program.items:
        if item.span.file != a.path:
            continue
        made = _SYMBOLS.get(type(item))
        sym = made(a.index, item) if made is not None else None
        if sym is not None:
            out.append(sym)
    return out


def _named(index: Index, key: tuple, node, kind: str, detail: str, children=()) -> Symbol | None:
    occ = next((o for o in index.definitions(key) if _inside(o, node.span)), None)
    span = node.span
    if occ is None and span not in index.written.get(key, ()):
        return None
    where = (occ.line, occ.column, occ.end) if occ else (span.line, span.column, span.column)  # a template writes it
    return Symbol(key[-1], kind, detail, span, where, [c for c in children if c])


def _inside(o: Occurrence, span: A.Span) -> bool:
    return o.file == span.file and (span.line, span.column) <= (o.line, o.column) <= (span.end_line, span.end_column)


def _anonymous(name: str, kind: str, span: A.Span) -> Symbol:
    return Symbol(name, kind, "", span, (span.line, span.column, span.column))


def _sym_predicate(index, p: A.PredicateDecl):
    fields = [] if p.single else [_named(index, ("field", p.name, f.name), f, "field", F.domain(f.domain))
                                  for f in p.fields]
    return _named(index, ("predicate", p.name), p, "predicate", _predicate_text(p).split(" ", 2)[-1], fields)


def _sym_belief(index, b: A.BeliefDecl):
    nodes = [_named(index, ("node", b.name, n.name), n, "node", F.domain(n.domain)) for n in b.nodes]
    return _named(index, ("belief", b.name), b, "belief", F.domain(b.domain), nodes)


def _sym_rule(index, r: A.RuleDecl):
    t = r.trigger
    name = f"on {t.side} {F.patterns(t.patterns)}" if isinstance(t, A.TriggerAct) else (
        "on turn" if isinstance(t, A.TriggerTurn) else "on start")
    return _anonymous(name, "rule", r.span)


_SYMBOLS = {
    A.GameDecl: lambda index, g: Symbol(g.name, "game", g.title or "", g.span, (g.span.line, g.span.column,
                                                                                  g.span.column)),
    A.DomainDecl: lambda index, d: _named(index, ("domain", d.name), d, "domain", F.domain(d.domain)),
    A.PredicateDecl: _sym_predicate,
    A.FormDecl: lambda index, f: _named(index, ("form", f.name), f, "form", F.formula(f.formula)),
    A.ActDecl: lambda index, a: _named(index, ("act", a.side, a.name), a, "act", F.act_signature(a)),
    A.ConstDecl: lambda index, c: _named(index, ("const", c.name), c, "const", F.expr(c.value)),
    A.TableDecl: lambda index, t: _named(index, ("const", t.name), t, "const", f"{t.key.name} -> {F.domain(t.domain)}"),
    A.VarDecl: lambda index, v: _named(index, ("var", v.name), v, "var", F.domain(v.domain)),
    A.ParamDecl: lambda index, v: _named(index, ("var", v.name), v, "var", F.domain(v.domain)),
    A.ChannelDecl: lambda index, c: _named(index, ("channel", c.name), c, "channel", F.patterns(c.carries)),
    A.BeliefDecl: _sym_belief,
    A.RuleDecl: _sym_rule,
    A.UserModel: lambda index, m: _anonymous("user model", "model", m.span),
    A.RewardDecl: lambda index, r: _anonymous("reward", "reward", r.span),
    A.LearningDecl: lambda index, x: _anonymous("learning", "learning", x.span),
    A.GoalDecl: lambda index, g: _anonymous(f"goal {g.form}", "goal", g.span),
}


# ---------------------------------------------------------------- rename
class Refused(Exception):
    """A rename that is not made; the message says why."""


_NAMESPACES = {  # what a new name may not already be, by the kind renamed
    "domain": ("domain",),
    "predicate": ("predicate", "form", "const", "var", "belief", "value"),
    "const": ("predicate", "const", "var", "belief", "value"),
    "var": ("predicate", "const", "var", "belief", "value"),
    "belief": ("predicate", "const", "var", "belief", "value"),
    "form": ("form", "predicate"),
    "value": ("value", "predicate", "const", "var", "belief", "field"),
    "channel": ("channel",),
}
_WORDS = {"domain": "domain", "predicate": "predicate", "form": "form", "const": "constant", "var": "variable",
          "belief": "belief", "value": "value", "channel": "channel", "field": "field", "act": "act",
          "node": "node", "local": "local name"}


def target(a: Analysis, file: str, line: int, column: int) -> Occurrence:
    """The symbol a rename at this position renames."""
    if a is None or a.index is None:
        raise Refused("the game does not parse; fix its syntax first")
    occ = a.index.at(file, line, column)
    if occ is None:
        raise Refused("there is no name of the game here to rename")
    if occ.key not in a.index.declared:
        raise Refused(f"'{occ.name}' is not declared in this game, so it cannot be renamed")
    if occ.key in a.index.shared:
        raise Refused(f"'{occ.name}' is written once for several names (by a template); rename it by hand")
    return occ


def rename(a: Analysis, file: str, line: int, column: int, new: str) -> dict[str, list[tuple[int, int, int]]]:
    """Every occurrence (declaration and uses) of the symbol at a position, by file, to be replaced by
    `new`; Refused if `new` is not a name, is taken, or the renamed game would not check as this does."""
    occ = target(a, file, line, column)
    assert a.index is not None  # target() refuses a document with no index
    if not NAME.fullmatch(new) or new == "_":
        raise Refused(f"'{new}' is not a name: letters, digits and '_', not starting with a digit")
    if new in keywords():
        raise Refused(f"'{new}' is a keyword of rdsl")
    if new == occ.name:
        return {}
    clash = _clash(a.index, occ.key, new)
    if clash:
        raise Refused(f"'{new}' is already {clash} of this game")
    edits: dict[str, list[tuple[int, int, int]]] = {}
    for o in a.index.of(occ.key):
        edits.setdefault(o.file, []).append((o.line, o.column, o.end))
    _verify(a, edits, new)
    return edits


def _clash(index: Index, key: tuple, new: str) -> str | None:
    kind = key[0]
    taken = [k for k in index.declared if k[-1] == new]
    if kind in _NAMESPACES:
        hit = next((k for k in taken if k[0] in _NAMESPACES[kind]), None)
    elif kind in ("act", "field", "node"):  # within their side, predicate or belief
        hit = next((k for k in taken if k[:2] == key[:2]), None)
        if kind == "field" and hit is None and ("value", new) in index.declared:
            hit = ("value", new)  # P(new) would read as the value
    else:  # a local: its scope's names and what it would hide
        hit = next((k for k in taken if k[:2] == key[:2] or k[0] in ("predicate", "const", "var", "belief", "value")),
                   None)
    return f"the name of a {_WORDS[hit[0]]}" if hit else None


def apply(text: str, edits: list[tuple[int, int, int]], new: str) -> str:
    """`text` with each (line, column, end) replaced by `new` (one-line spans, parser positions)."""
    lines = text.split("\n")
    for line, column, end in sorted(edits, reverse=True):
        s = lines[line - 1]
        lines[line - 1] = s[: column - 1] + new + s[end - 1:]
    return "\n".join(lines)


def _verify(a: Analysis, edits: dict, new: str) -> None:
    """The renamed game must parse, and check if this one did: a reference the index missed shows."""
    assert a.program is not None  # a rename is of a document with an index, so with a program
    texts = {f: apply(t, edits.get(f, ()), new) for f, t in a.program.sources.texts.items()}
    replaced = {**a.options.get("replaced", {}), **{f: t for f, t in texts.items() if f != a.path}}
    after = analyse(a.path, texts[a.path], budget=a.options.get("budget", DEFAULT_STATE_BUDGET),
                    import_path=a.options.get("import_path", ()), replaced=replaced)
    if after.program is None or (not a.errors and after.errors) or len(after.errors) > len(a.errors):
        first = (after.errors or after.diagnostics)[0]
        where = f"{Path(first.span.file).name}:{first.span.line}:{first.span.column}"
        raise Refused(f"renamed, the game would not check ({where}: {first.message})")
