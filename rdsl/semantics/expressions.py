"""Expressions and statements: AST to the IR the runtime executes (`rdsl.semantics.ir`).

Every node carries the span of the text it came from, so the runtime can point at it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Mapping
from typing import Any

from rdsl.diagnostics import suggest
from rdsl.semantics import domains as D
from rdsl.semantics import ir as I
from rdsl.semantics.ir import INVALID
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols
from rdsl.syntax import ast as A

FUNCTIONS = {"len": (1, 1), "min": (2, 8), "max": (2, 8), "abs": (1, 1), "draw": (1, 1), "belief": (1, 1),
             "confidence": (0, 0)}
_ARITH = {"+", "-", "*", "/", "%"}


def eval_const(e: A.Expr, consts: Mapping[str, Any]) -> Any:
    """The value of an expression made of literals and constants only."""
    if isinstance(e, A.Num):
        return e.value
    if isinstance(e, A.Str):
        return e.value
    if isinstance(e, A.Name):
        if e.id in consts:
            return consts[e.id]
        return e.id  # an enumeration value; its domain decides whether it is one
    if isinstance(e, A.ListExpr):
        return tuple(eval_const(x, consts) for x in e.items)
    if isinstance(e, A.TupleExpr):
        return tuple(eval_const(x, consts) for x in e.items)
    if isinstance(e, A.Unary) and e.op == "-":
        v = eval_const(e.operand, consts)
        if isinstance(v, (int, float)):
            return -v
    if isinstance(e, A.Binary) and e.op in _ARITH:
        a, b = eval_const(e.left, consts), eval_const(e.right, consts)
        if isinstance(a, (int, float)) and isinstance(b, (int, float)):
            if e.op in "/%" and b == 0:
                raise ValueError("division by zero in a constant")
            if _too_big(e.op, a, b):  # decided before computing: squaring a big number 39 times never ends
                raise ValueError(f"a constant too large to compute (over {MAX_CONST_BITS:,} bits)")
            try:
                v = _arith(e.op, a, b)
            except OverflowError:
                v = float("inf")
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError("a constant too large to compute")
            return v
        if e.op == "+" and isinstance(a, tuple) and isinstance(b, tuple):
            if len(a) + len(b) > MAX_CONST_ITEMS:
                raise ValueError(f"a constant sequence of more than {MAX_CONST_ITEMS:,} values")
            return a + b
    raise ValueError("expected a constant expression (numbers, lists, constants)")


class Scope:
    """What a bare name means, outside of local variables."""

    def __init__(self, symbols: Symbols):
        self.sym = symbols
        self.symbols: set[str] = set()
        for dom in symbols.domains.values():
            self._add_symbols(dom)
        for f in symbols.fields:
            self._add_symbols(f.domain)
        for v in symbols.variables.values():
            self._add_symbols(v.domain)
        for side in ("system", "user"):
            for act in symbols.acts[side]:
                self.symbols.update(a for a in act.args if isinstance(a, str))

    def _add_symbols(self, dom: D.Domain) -> None:
        if isinstance(dom, D.EnumDomain):
            self.symbols.update(dom.values)
        elif isinstance(dom, D.SeqDomain):
            self._add_symbols(dom.element)

    def names(self) -> list[str]:
        sym = self.sym
        return (list(sym.consts) + list(sym.tables) + list(sym.variables) + list(sym.predicates)
                + list(sym.belief_names) + sorted(self.symbols))


class StmtChecker:
    """Expressions and statements checked against the symbol table and lowered to IR; `forms` are the
    names of the forms the forms pass lowered (an expression cannot read one)."""

    def __init__(self, symbols: Symbols, report: Report, scope: Scope, forms: Collection[str]):
        self.sym = symbols
        self.report = report
        self.scope = scope
        self.forms = forms

    # ------------------------------------------------------------ expressions
    def domain_of(self, ir: I.Node) -> D.Domain | None:
        if isinstance(ir, I.FieldValue):
            return self.sym.fields[ir.field].domain
        if isinstance(ir, I.Var):
            return self.sym.variables[ir.name].domain
        if isinstance(ir, I.TableEntry):
            table = self.sym.tables[ir.table]
            return table.domain if table is not None else None
        return None

    def expect(self, ir: I.Node, dom: D.Domain | None, span: A.Span, what: str) -> None:
        """Report an enumeration value that the expected domain does not have."""
        if dom is None or ir == INVALID:
            return
        if isinstance(ir, I.Cond):
            self.expect(ir.then, dom, span, what)
            self.expect(ir.orelse, dom, span, what)
        elif isinstance(ir, I.Sym) and isinstance(dom, D.EnumDomain) and not dom.contains(ir.name):
            hint = suggest(ir.name, dom.values) or f"the values are {', '.join(dom.values)}"
            self.report.error(span, f"'{ir.name}' is not a value of {what}", hint, code="unknown-value")
        elif (isinstance(ir, I.Const) and not isinstance(ir.value, str) and not dom.contains(_tuple(ir.value))
              and not isinstance(dom, D.RangeDomain)):
            self.report.error(span, f"{ir.value!r} is outside the domain of {what}", code="out-of-domain")
        elif (isinstance(ir, I.Const) and isinstance(dom, D.RangeDomain) and isinstance(ir.value, (int, float))
              and not dom.low <= ir.value <= dom.high):
            self.report.error(span, f"{ir.value!r} is outside the domain of {what} ({dom.describe()})",
                              code="out-of-domain")
        else:
            got, want = self.kind(ir), _DOMAIN_KIND[type(dom)]
            if got is not None and got != want:
                self.report.error(span, f"{what} takes {KIND_WORDS[want]}, not {KIND_WORDS[got]}", code="type")

    def kind(self, ir: I.Node) -> str | None:
        """What sort of value an expression gives (None when it cannot be told before running)."""
        if isinstance(ir, I.Const):
            v = ir.value
            return ("bool" if isinstance(v, bool) else "num" if isinstance(v, (int, float))
                    else "sym" if isinstance(v, str) else "seq" if isinstance(v, (tuple, list)) else None)
        if isinstance(ir, I.Sym):
            return "sym"
        if isinstance(ir, (I.FieldValue, I.Var, I.TableEntry)):
            return _DOMAIN_KIND[type(self.domain_of(ir))]
        if isinstance(ir, I.Draw):
            return _DOMAIN_KIND[type(self.sym.domains[ir.domain])]
        if isinstance(ir, (I.BeliefEstimate, I.Slice, I.ListOf)):
            return "seq"
        if isinstance(ir, (I.BeliefScore, I.Neg, I.Confidence)):
            return "num"
        if isinstance(ir, I.Not):
            return "bool"
        if isinstance(ir, I.Call):
            return "num" if ir.fn in ("len", "abs") else self.kind(ir.args[0])
        if isinstance(ir, I.Cond):
            a, b = self.kind(ir.then), self.kind(ir.orelse)
            return a if a == b else None
        if isinstance(ir, I.Binary):
            if ir.operator in ("==", "!=", "<", "<=", ">", ">=", "in", "not in", "and", "or"):
                return "bool"
            a, b = self.kind(ir.left), self.kind(ir.right)
            if ir.operator == "+" and "seq" in (a, b):
                return "seq"
            return "num" if a == b == "num" else None
        return None

    def expr(self, e: A.Expr, local: set[str]) -> I.Node:
        """An expression checked and lowered; `local` are the names bound where it stands."""
        return _EXPRESSIONS[type(e)](self, e, local)

    def _e_literal(self, e: A.Num | A.Str, local: set[str]) -> I.Node:
        return I.Const(e.value, span=e.span)

    def _e_name(self, e: A.Name, local: set[str]) -> I.Node:
        sym, n, at = self.sym, e.id, e.span
        if n in local:
            return I.Local(n, span=at)
        if n in sym.consts:
            return I.Const(sym.consts[n], span=at)
        if n in sym.variables:
            return I.Var(n, span=at)
        if n in sym.tables:
            t = sym.tables[n]
            if t is not None:  # None: already reported
                self.report.error(at, f"'{n}' is a table: read one entry, as in {n}[{t.key.values[0]}]", code="table")
            return INVALID
        if n in sym.belief_names:
            return I.BeliefEstimate(n, span=at)
        if n in sym.predicates:
            fields = sym.predicates[n].fields
            return I.FieldValue(fields[0], span=at) if fields else INVALID  # no fields: its domain was reported
        if n in self.scope.symbols:
            return I.Sym(n, span=at)
        if n in self.forms:
            self.report.error(at, f"'{n}' is a form; expressions read predicates and variables", code="unknown-name")
            return INVALID
        if n in sym.subgames:
            outcomes = ", ".join(f"{n}.{x}" for x, _ in sym.subgames[n].outcome_domains())
            self.report.error(at, f"'{n}' is a sub-game; an expression reads its outcomes", outcomes,
                              code="unknown-name")
            return INVALID
        hint = suggest(n, self.scope.names() + sorted(local))
        if "-" in n and hint is None:
            hint = "write spaces around '-' to subtract"
        self.report.error(at, f"unknown name '{n}'", hint, code="unknown-name")
        return INVALID

    def _e_attr(self, e: A.Attr, local: set[str]) -> I.Node:
        sym = self.sym
        if isinstance(e.obj, A.Name) and e.obj.id in sym.predicates and e.obj.id not in local:
            pred = sym.predicates[e.obj.id]
            for fi in pred.fields:
                if sym.fields[fi].name == e.name:
                    return I.FieldValue(fi, span=e.span)
            names = [sym.fields[fi].name for fi in pred.fields]
            self.report.error(e.span, f"predicate '{pred.name}' has no field '{e.name}'", suggest(e.name, names),
                              code="unknown-field")
            return INVALID
        if isinstance(e.obj, A.Name) and e.obj.id in sym.subgames and e.obj.id not in local:
            return self._outcome(e.obj.id, e)
        self.report.error(e.span, "only a predicate has fields ('Predicate.field')", code="unknown-field")
        return INVALID

    def _outcome(self, game: str, e: A.Attr) -> I.Node:
        """`G.x`: an outcome of the sub-game G (declared, or the built-in `turns` and `ended`), a variable of
        the root set when G's dialogue ends."""
        label = f"{game}.{e.name}"
        if label in self.sym.variables:
            return I.Var(label, span=e.span)
        names = [name for name, _ in self.sym.subgames[game].outcome_domains()]
        hint = suggest(e.name, names)
        listed = f"its outcomes are {', '.join(names)}"
        self.report.error(e.span, f"the sub-game '{game}' has no outcome '{e.name}'",
                          f"{hint} ({listed})" if hint else listed, code="unknown-outcome")
        return INVALID

    def _e_list(self, e: A.ListExpr, local: set[str]) -> I.Node:
        return I.ListOf(tuple(self.expr(x, local) for x in e.items), span=e.span)

    def _e_tuple(self, e: A.TupleExpr, local: set[str]) -> I.Node:
        return I.TupleOf(tuple(self.expr(x, local) for x in e.items), span=e.span)

    def _e_index(self, e: A.Index, local: set[str]) -> I.Node:
        if isinstance(e.obj, A.Name) and e.obj.id in self.sym.tables and e.obj.id not in local:
            table = self.sym.tables[e.obj.id]
            return self._lookup(table, e.index, local, e.span) if table is not None else INVALID
        obj, index = self.expr(e.obj, local), self.expr(e.index, local)
        if not self.typed("indexing", [(obj, "seq", e.obj.span), (index, "num", e.index.span)]):
            return INVALID
        return I.Index(obj, index, span=e.span)

    def _e_slice(self, e: A.Slice, local: set[str]) -> I.Node:
        lo = self.expr(e.low, local) if e.low is not None else None
        hi = self.expr(e.high, local) if e.high is not None else None
        obj = self.expr(e.obj, local)
        bounds = [(b, n) for b, n in ((lo, e.low), (hi, e.high)) if b is not None and n is not None]
        if not self.typed("a slice", [(obj, "seq", e.obj.span)] + [(b, "num", n.span) for b, n in bounds]):
            return INVALID
        for b, n in bounds:
            if isinstance(b, I.Const) and isinstance(b.value, float) and not b.value.is_integer():
                self.report.error(n.span, f"a slice's bound is a whole number, not {b.value}", code="type")
                return INVALID
        return I.Slice(obj, lo, hi, span=e.span)

    def _e_unary(self, e: A.Unary, local: set[str]) -> I.Node:
        inner = self.expr(e.operand, local)
        if (e.op == "-" and isinstance(inner, I.Const) and isinstance(inner.value, (int, float))
                and not isinstance(inner.value, bool)):
            return I.Const(-inner.value, span=e.span)  # a negative literal is a constant, so it is checked like one
        if e.op == "-" and not self.typed("'-'", [(inner, "num", e.operand.span)]):
            return INVALID
        return I.Not(inner, span=e.span) if e.op == "not" else I.Neg(inner, span=e.span)

    def _e_binary(self, e: A.Binary, local: set[str]) -> I.Node:
        if e.op in ("in", "not in"):
            return self._membership(e, local)
        if e.op not in ("==", "!="):
            left, right = self.expr(e.left, local), self.expr(e.right, local)
            if not self._operands(e, left, right):
                return INVALID
            return I.Binary(e.op, left, right, span=e.span)
        if isinstance(e.left, A.Name) and not self._known(e.left.id, local):
            right = self.expr(e.right, local)  # 'maybe == Asked'
            left = self._value(e.left, local, self.domain_of(right), self._what(right))
        else:
            left = self.expr(e.left, local)
            if left == INVALID and isinstance(e.right, A.Name) and not self._known(e.right.id, local):
                return INVALID  # `Broken == value`: the value's domain is the one already reported
            right = self._value(e.right, local, self.domain_of(left), self._what(left))
        self.expect(right, self.domain_of(left), e.right.span, self._what(left))
        self.expect(left, self.domain_of(right), e.left.span, self._what(right))
        return I.Binary(e.op, left, right, span=e.span)

    def _e_if(self, e: A.IfExpr, local: set[str]) -> I.Node:
        cond, then, orelse = self.expr(e.cond, local), self.expr(e.then, local), self.expr(e.orelse, local)
        a, b = (self.kind(x) if x != INVALID else None for x in (then, orelse))
        if a is not None and b is not None and a != b and {a, b} != {"num", "bool"}:
            self.report.error(e.span, f"the two branches of 'if … then … else' give {KIND_WORDS[a]} and "
                              f"{KIND_WORDS[b]}: a value has one kind", code="type")
            return INVALID
        return I.Cond(cond, then, orelse, span=e.span)

    def _lookup(self, table, key: A.Expr, local: set[str], at: A.Span) -> I.Node:
        """`t[k]`: k is checked like a value of the table's key enumeration; the IR carries the
        table whole (keys and values in the key's order)."""
        what = f"the keys of '{table.name}'"
        k = self._value(key, local, table.key, what)
        self.expect(k, table.key, key.span, what)
        if k == INVALID:
            return INVALID
        leaves = [k]
        while leaves:  # a field or variable, or one in any branch of an `if`
            x = leaves.pop()
            if isinstance(x, I.Cond):
                leaves += [x.then, x.orelse]
                continue
            dom = self.domain_of(x)
            extra = [v for v in dom.values if v not in table.key.values] if isinstance(dom, D.EnumDomain) else []
            if extra:
                self.report.error(key.span, f"{self._what(x)} can be {', '.join(repr(v) for v in extra[:3])}, which "
                             f"'{table.name}' has no entry for", f"its keys are the values of {table.key.name}",
                             code="table")
                return INVALID
        return I.TableEntry(table.name, table.key.values, table.values, k, span=at)

    def _membership(self, e: A.Binary, local: set[str]) -> I.Node:
        """`x in s`: s is a sequence; in a list literal each item is checked like `x == item`."""
        left = self.expr(e.left, local)
        dom, what = self.domain_of(left), self._what(left)
        if isinstance(e.right, A.ListExpr):
            items = []
            for x in e.right.items:
                ir = self._value(x, local, dom, what)
                self.expect(ir, dom, x.span, what)
                items.append(ir)
            return I.Binary(e.op, left, I.ListOf(tuple(items), span=e.right.span), span=e.span)
        right = self.expr(e.right, local)
        kind = self.kind(right)
        if kind is not None and kind != "seq" and right != INVALID:
            self.report.error(e.right.span, f"'{e.op}' tests membership in a sequence, not in {KIND_WORDS[kind]}",
                         "write the values as a list: x in [a, b]", code="type")
            return INVALID
        rdom = self.domain_of(right)
        if isinstance(rdom, D.SeqDomain):
            self.expect(left, rdom.element, e.left.span, f"an element of {self._what(right)}")
        return I.Binary(e.op, left, right, span=e.span)

    def _value(self, e: A.Expr, local: set[str], dom: D.Domain | None, what: str) -> I.Node:
        """An expression where a value of `dom` is expected: a bare name that names nothing
        is reported as a value the domain lacks, not as an unknown name."""
        if isinstance(e, A.Name) and isinstance(dom, D.EnumDomain) and not self._known(e.id, local):
            hint = suggest(e.id, dom.values) or f"the values are {', '.join(dom.values)}"
            self.report.error(e.span, f"'{e.id}' is not a value of {what}", hint, code="unknown-value")
            return INVALID
        return self.expr(e, local)

    def _known(self, n: str, local: set[str]) -> bool:
        sym = self.sym
        return (n in local or n in sym.consts or n in sym.tables or n in sym.variables or n in sym.belief_names
                or n in sym.predicates or n in self.scope.symbols or n in self.forms or n in sym.subgames)

    def _what(self, ir: I.Node) -> str:
        if isinstance(ir, I.FieldValue):
            return f"'{self.sym.fields[ir.field].label}'"
        if isinstance(ir, I.Var):
            return f"'{ir.name}'"
        if isinstance(ir, I.TableEntry):
            return f"the entries of '{ir.table}'"
        return "it"

    def _call(self, e: A.Call, local: set[str]) -> I.Node:
        sym = self.sym
        if e.func not in FUNCTIONS:
            self.report.error(e.span, f"unknown function '{e.func}'",
                              suggest(e.func, list(FUNCTIONS)) or f"the functions are {', '.join(FUNCTIONS)}",
                              code="unknown-function")
            return INVALID
        lo, hi = FUNCTIONS[e.func]
        if not lo <= len(e.args) <= hi:
            want = str(lo) if lo == hi else f"{lo} to {hi}"
            self.report.error(e.span, f"{e.func}() takes {want} argument(s), not {len(e.args)}", code="arity")
            return INVALID
        if e.func == "draw":
            arg = e.args[0]
            if not isinstance(arg, A.Name) or arg.id not in sym.domains:
                self.report.error(arg.span, "draw() takes the name of a domain",
                                  suggest(getattr(arg, "id", ""), list(sym.domains)), code="unknown-domain")
                return INVALID
            return I.Draw(arg.id, span=e.span)
        if e.func == "confidence":
            return I.Confidence(span=e.span)
        if e.func == "belief":
            arg = e.args[0]
            if not isinstance(arg, A.Name) or arg.id not in sym.belief_names:
                self.report.error(arg.span, "belief() takes the name of a belief",
                                  suggest(getattr(arg, "id", ""), sym.belief_names), code="unknown-name")
                return INVALID
            return I.BeliefScore(arg.id, span=e.span)
        args = tuple(self.expr(a, local) for a in e.args)
        if e.func in ("len", "abs") or len(args) == 1:  # len of a sequence; abs of a number; min/max of a sequence
            want = "num" if e.func == "abs" else "seq"
            if not self.typed(f"{e.func}()", [(args[0], want, e.args[0].span)]):
                return INVALID
        elif not self.typed(f"{e.func}()", [(a, "num", n.span) for a, n in zip(args, e.args)]):
            return INVALID
        return I.Call(e.func, args, span=e.span)

    def typed(self, what: str, operands) -> bool:
        """Each (node, kind wanted, span) is of that kind, or of a kind not known before running;
        otherwise one diagnostic at the first that is not."""
        for node, want, span in operands:
            got = self.kind(node) if node != INVALID else None
            if got is not None and got != want and not (want == "num" and got == "bool"):
                self.report.error(span, f"{what} needs {KIND_WORDS[want]}, not {KIND_WORDS[got]}", code="type")
                return False
        return True

    def _operands(self, e: A.Binary, left: I.Node, right: I.Node) -> bool:
        """The typing rule of an operator other than ==, != and the membership tests."""
        a, b = (self.kind(x) if x != INVALID else None for x in (left, right))
        if e.op in ("and", "or") or a is None or b is None:
            return True
        if e.op in ("<", "<=", ">", ">="):
            ok = (a == b and a in ("num", "sym")) or {a, b} <= {"num", "bool"}
            words = "two numbers, or two values of an enumeration (compared by name)"
        elif e.op == "+":
            ok = {a, b} <= {"num", "bool"} or "seq" in (a, b)
            words = "numbers, or a sequence and what it holds"
        else:
            ok = {a, b} <= {"num", "bool"}
            words = "numbers"
        if not ok:
            self.report.error(e.span, f"'{e.op}' takes {words}, not {KIND_WORDS[a]} and {KIND_WORDS[b]}", code="type")
        return ok

    # ------------------------------------------------------------ statements
    def block(self, stmts: tuple[A.Stmt, ...], local: set[str], side: str) -> I.Block:
        """A block's statements; a `let` takes the statements after it as its body, which see its name."""
        out = []
        for k, x in enumerate(stmts):
            if isinstance(x, A.Let):
                out.append(self._let(x, stmts[k + 1:], local, side))
                break
            s = self.stmt(x, local, side)
            if s is not None:
                out.append(s)
        return tuple(out)

    def _let(self, s: A.Let, rest: tuple[A.Stmt, ...], local: set[str], side: str) -> I.Node:
        sym = self.sym
        if s.name in local:
            self.report.error(s.span, f"'{s.name}' is already a local name here; a 'let' needs a new one", code="let")
        elif s.name in sym.variables or s.name in sym.predicates or s.name in sym.consts or s.name in sym.belief_names:
            self.report.error(s.span, f"'let {s.name}' would hide the {self._declared(s.name)} '{s.name}'; choose "
                              "another name", code="let")
        value = self.expr(s.value, local)
        return I.Let(s.name, value, self.block(rest, local | {s.name}, side), span=s.span)

    def _declared(self, name: str) -> str:
        sym = self.sym
        return ("variable" if name in sym.variables else "predicate" if name in sym.predicates
                else "constant" if name in sym.consts else "belief")

    def stmt(self, s: A.Stmt, local: set[str], side: str) -> I.Node | None:
        """A statement checked and lowered (None after an error that leaves nothing to run); `side` says
        where it stands: "rule", "user", "user-start" or "user-notice"."""
        return _STATEMENTS[type(s)](self, s, local, side)

    def _s_assign(self, s: A.Assign, local: set[str], side: str) -> I.Node | None:
        return self._assign(s, local)

    def _s_if(self, s: A.If, local: set[str], side: str) -> I.Node | None:
        return I.IfStmt(self.expr(s.cond, local), self.block(s.then, local, side), self.block(s.orelse, local, side),
                        span=s.span)

    def _s_choose(self, s: A.Choose, local: set[str], side: str) -> I.Node | None:
        choices, total, constant, bad = [], 0.0, True, False
        for ch in s.choices:
            p = self.expr(ch.probability, local)
            if not self.typed("a 'choose' weight", [(p, "num", ch.probability.span)]):
                bad = True
            elif isinstance(p, I.Const) and isinstance(p.value, (int, float)):
                if not 0.0 <= p.value <= 1.0:
                    self.report.error(ch.probability.span, f"the probability {p.value} must lie in [0, 1]",
                                      code="probability")
                    bad = True
                total += p.value
            else:
                constant = False
            choices.append(I.Choice(p, self.block(ch.body, local, side), span=ch.span))
        if constant and not bad and abs(total - 1.0) > 1e-9:
            self.report.error(s.span, f"the probabilities of 'choose' sum to {total:g}, not 1", code="probability")
        return I.Choose(tuple(choices), span=s.span)

    def _s_maybe(self, s: A.Maybe, local: set[str], side: str) -> I.Node | None:
        """A choose of two branches, the second taking what is left."""
        p = self.expr(s.probability, local)
        if not self.typed("a 'maybe' probability", [(p, "num", s.probability.span)]):
            return None
        if isinstance(p, I.Const) and not 0.0 <= p.value <= 1.0:
            self.report.error(s.probability.span, f"the probability {p.value} must lie in [0, 1]", code="probability")
        rest = I.Const(0.0, span=s.probability.span)  # the last branch runs when the draw passes the others
        return I.Choose((I.Choice(p, self.block(s.then, local, side), span=s.span),
                         I.Choice(rest, self.block(s.orelse, local, side), span=s.span)), span=s.span)

    def _s_for(self, s: A.For, local: set[str], side: str) -> I.Node | None:
        iterable = self.expr(s.iterable, local)
        if not self.typed("'for'", [(iterable, "seq", s.iterable.span)]):
            return None
        return I.For(s.var, iterable, self.block(s.body, local | {s.var}, side), span=s.span)

    def _s_say(self, s: A.Say, local: set[str], side: str) -> I.Node | None:
        if side != "user":
            self.report.error(s.span, _SAY_ELSEWHERE.get(side, "'say' belongs in the user model's responses"),
                              code="say")
            return None
        user = self.sym.acts["user"]
        acts = [a for a in user if a.name == s.act]
        if not acts:
            names = sorted({a.name for a in user})
            self.report.error(s.span, f"unknown user act '{s.act}'", suggest(s.act, names), code="unknown-act")
            return None
        if not any(len(a.args) == len(s.args) for a in acts):
            self.report.error(s.span, f"user act '{s.act}' takes {len(acts[0].args)} argument(s), not {len(s.args)}",
                              code="arity")
            return None
        args = tuple(self.expr(a, local) for a in s.args)
        for arg, node in zip(args, s.args):
            if isinstance(arg, I.Sym) and not any(a.args and arg.name in a.args for a in acts):
                labels = [a.label for a in acts]
                self.report.error(node.span, f"no user act '{s.act}({arg.name})'",
                                  suggest(f"{s.act}({arg.name})", labels), code="unknown-act")
        return I.Say(s.act, args, span=s.span)

    def _s_reset(self, s: A.Reset, local: set[str], side: str) -> I.Node | None:
        if s.belief not in self.sym.belief_names:
            self.report.error(s.span, f"unknown belief '{s.belief}'", suggest(s.belief, self.sym.belief_names),
                              code="unknown-name")
            return None
        return I.Reset(s.belief, span=s.span)

    def _assign(self, s: A.Assign, local: set[str]) -> I.Node | None:
        sym = self.sym
        predicate = s.target in sym.predicates and s.target not in local
        if predicate and not sym.predicates[s.target].fields:
            return None  # its domains were already reported: its values cannot be told apart from typos
        value = self._assigned(s, local, predicate)
        if s.target in sym.variables and s.field is None:
            var = sym.variables[s.target]
            if var.role != "var":
                self.report.error(s.span, _READ_ONLY[var.role](var), code="assign")
                return None
            self.expect(value, var.domain, s.value.span, f"'{var.name}'")
            return I.AssignVar(s.target, value, span=s.span)
        if s.target in sym.predicates:
            return self._assign_fields(s, value)
        if s.target in sym.consts or s.target in sym.tables:
            self.report.error(s.span, f"'{s.target}' is a {'constant' if s.target in sym.consts else 'table'} and "
                              "cannot be assigned", code="assign")
        elif s.target in sym.belief_names:
            self.report.error(s.span, f"'{s.target}' is a belief: it changes only with observations "
                              f"('reset {s.target}' clears it)", code="assign")
        elif s.target in sym.subgames and s.target not in local:
            outcome = f"'{s.target}.{s.field}' is an outcome of the sub-game '{s.target}': it is set when that game " \
                "ends"
            self.report.error(s.span, outcome if s.field else f"'{s.target}' is a sub-game and cannot be assigned",
                              code="assign")
        elif s.target in local:
            self.report.error(s.span, f"'{s.target}' is bound by the pattern and cannot be assigned", code="assign")
        else:
            hint = suggest(s.target, list(sym.variables) + list(sym.predicates))
            self.report.error(s.span, f"unknown variable or predicate '{s.target}'",
                              hint or "declare it with 'var NAME: DOMAIN = VALUE'", code="unknown-name")
        return None

    def _assigned(self, s: A.Assign, local: set[str], predicate: bool) -> I.Node:
        """The value of an assignment, each bare name read as a value of the domain it is assigned to."""
        sym = self.sym
        dom, what = None, ""
        if s.target in sym.variables and s.field is None:
            dom, what = sym.variables[s.target].domain, f"'{s.target}'"
        elif predicate:
            fis = [fi for fi in sym.predicates[s.target].fields if s.field is None or sym.fields[fi].name == s.field]
            if fis:
                dom, what = sym.fields[fis[0]].domain, f"'{sym.fields[fis[0]].label}'"
        if isinstance(s.value, A.TupleExpr) and predicate and s.field is None:
            fields = [sym.fields[fi] for fi in sym.predicates[s.target].fields]
            return I.TupleOf(tuple(
                self._value(x, local, fields[k].domain, f"'{fields[k].label}'") if k < len(fields)
                else self.expr(x, local) for k, x in enumerate(s.value.items)), span=s.value.span)
        return self._value(s.value, local, dom, what)

    def _assign_fields(self, s: A.Assign, value: I.Node) -> I.Node | None:
        """`P := v`, `P.f := v` or `P := (v, w, …)`."""
        sym = self.sym
        pred = sym.predicates[s.target]
        if s.field is not None:
            fis = [fi for fi in pred.fields if sym.fields[fi].name == s.field]
            if not fis:
                names = [sym.fields[fi].name for fi in pred.fields]
                self.report.error(s.span, f"predicate '{pred.name}' has no field '{s.field}'", suggest(s.field, names),
                                  code="unknown-field")
                return None
            self.expect(value, sym.fields[fis[0]].domain, s.value.span, f"'{sym.fields[fis[0]].label}'")
            return I.AssignFields((fis[0],), value, span=s.span)
        if isinstance(value, I.TupleOf) and isinstance(s.value, A.TupleExpr):
            items = value.items
            if len(items) > len(pred.fields):
                self.report.error(s.value.span, f"'{pred.name}' has {len(pred.fields)} field(s), not {len(items)}",
                                  code="arity")
                return None
            for item, fi, node in zip(items, pred.fields, s.value.items):
                self.expect(item, sym.fields[fi].domain, node.span, f"'{sym.fields[fi].label}'")
            return I.AssignFields(tuple(pred.fields[: len(items)]), value, span=s.span)
        fi = pred.fields[0]
        self.expect(value, sym.fields[fi].domain, s.value.span, f"'{sym.fields[fi].label}'")
        return I.AssignFields((fi,), value, span=s.span)


_SAY_ELSEWHERE = {
    "user-start": "the user speaks only in response to a system act: 'say' belongs in 'respond' or 'otherwise'",
    "user-notice": "'on system' in the user model notes what the user saw, whatever it answers; "
                   "'say' belongs in 'respond' or 'otherwise'",
}


MAX_CONST_BITS = 4096  # an integer constant's size: far beyond any count a game needs
MAX_CONST_ITEMS = 10_000  # a constant sequence's length

# what an assignment to a read-only variable is told, by the variable's role
_READ_ONLY = {
    "param": lambda v: f"'{v.name}' is a parameter: it is set when the game is invoked (its default is "
                       f"{show_value(v.init)})",
    "outcome": lambda v: f"'{v.name}' is an outcome of the sub-game '{v.name.split('.')[0]}': it is set when "
                         "that game ends",
}


def param_hint(name: str, where: str) -> str:
    """The hint for the parameter `name` read where a constant is needed (`slots`, `const`, a table's entries,
    `within`); `where` says what the place takes instead."""
    return f"'{name}' is a parameter: its value is known only when the game is invoked; {where}"


def params_read(e: A.Expr, params: Collection[str]) -> list[str]:
    """The parameters among `params` that an expression names, in the order written."""
    found: list[str] = []
    stack = [e]
    while stack:
        x = stack.pop()
        if isinstance(x, A.Name) and x.id in params and x.id not in found:
            found.append(x.id)
        elif isinstance(x, tuple):
            stack.extend(reversed(x))
        elif hasattr(x, "__dataclass_fields__") and not isinstance(x, A.Span):
            stack.extend(reversed([getattr(x, f) for f in x.__dataclass_fields__]))
    return found


def _too_big(op: str, a, b) -> bool:
    """Whether `a op b` on integers could exceed MAX_CONST_BITS (floats overflow to inf, refused after)."""
    if not (isinstance(a, int) and isinstance(b, int)):
        return False
    bits = max(abs(a).bit_length(), abs(b).bit_length())
    if op == "*":
        bits = abs(a).bit_length() + abs(b).bit_length()
    elif op in "+-":
        bits += 1
    return bits > MAX_CONST_BITS


def _arith(op: str, a, b):
    return {"+": lambda: a + b, "-": lambda: a - b, "*": lambda: a * b,
            "/": lambda: a / b if isinstance(a, float) or isinstance(b, float) or a % b else a // b,
            "%": lambda: a % b}[op]()


_DOMAIN_KIND = {D.EnumDomain: "sym", D.RangeDomain: "num", D.SeqDomain: "seq"}
KIND_WORDS = {"sym": "a value of an enumeration", "num": "a number", "seq": "a sequence", "bool": "a truth value"}


def show_value(v: Any) -> str:
    """A constant as a message quotes it: 'happy', [a, b], 150."""
    if isinstance(v, str):
        return f"'{v}'"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(str(x) for x in v) + "]"
    return str(v)


def _tuple(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


_EXPRESSIONS: dict[type, Callable[..., I.Node]] = {
    A.Num: StmtChecker._e_literal, A.Str: StmtChecker._e_literal, A.Name: StmtChecker._e_name,
    A.Attr: StmtChecker._e_attr, A.Call: StmtChecker._call, A.ListExpr: StmtChecker._e_list,
    A.TupleExpr: StmtChecker._e_tuple, A.Index: StmtChecker._e_index, A.Slice: StmtChecker._e_slice,
    A.Unary: StmtChecker._e_unary, A.Binary: StmtChecker._e_binary, A.IfExpr: StmtChecker._e_if,
}
_STATEMENTS: dict[type, Callable[..., I.Node | None]] = {
    A.Assign: StmtChecker._s_assign, A.If: StmtChecker._s_if, A.Choose: StmtChecker._s_choose,
    A.Maybe: StmtChecker._s_maybe, A.For: StmtChecker._s_for, A.Say: StmtChecker._s_say,
    A.Reset: StmtChecker._s_reset,
}
