"""The expression IR turned into closures, once per game: the runtime never walks the IR per turn.

Values: enumeration values are strings, numbers are numbers, sequences are tuples.
Predicate fields hold value indices; reading one decodes it, assigning encodes it
(a number assigned to a range field snaps to the nearest step, clamped: counters
saturate rather than crash a long run).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from typing import Any

from rdsl.compiler.program import Program
from rdsl.errors import RdslUserError
from rdsl.semantics import domains as D
from rdsl.semantics import ir as I
from rdsl.source import Span


class GameRuntimeError(RuntimeError, RdslUserError):
    """A game that does something impossible at run time (an index out of range, no form holds, …).

    Where it happened travels with it, filled in on the way out: `span`, the innermost statement
    (or the guard, reward or belief start) that was running; `rule`, the span of the rule it is
    in; `turn` (1 for the first turn, 0 at the start of a dialogue) and `dialogue` (from 1)."""

    def __init__(self, message: str, span=None, rule=None):
        super().__init__(message)
        self.span, self.rule = span, rule
        self.turn: int | None = None
        self.dialogue: int | None = None
        self.seed: int | None = None

    def where(self) -> tuple:
        return (str(self), self.span, self.rule, self.turn, self.dialogue)


def located(fn, span, rule):
    """`fn` that names `span` (and `rule`) on a GameRuntimeError raised inside it, unless something
    inside named a place first: the innermost place wins."""
    def run(ctx):
        try:
            return fn(ctx)
        except GameRuntimeError as e:
            if e.span is None:
                e.span, e.rule = span, rule
            raise
    return run


class Context:
    """The mutable state of one dialogue that expressions read and statements write."""

    __slots__ = ("beliefs", "conf", "fields", "locals", "rng", "said", "vars")

    def __init__(self, n_fields: int):
        self.fields: list[int] = [0] * n_fields
        self.vars: dict[str, Any] = {}
        self.beliefs: dict[str, Any] = {}
        self.locals: dict[str, Any] = {}
        self.rng: Any = None  # the dialogue's Generator, set by the environment before any draw
        self.said: list[int] | None = None
        self.conf = 1.0  # the confidence of the user act being perceived (1 when perceived exactly)


Fn = Callable[[Context], Any]
Proc = Callable[[Context], None]

# Every arithmetic result at run time is finite and within ±2**53, where a float holds every integer
# exactly: beyond it the interpreter's integers and the compiled backend's floats would part ways,
# and an infinity or a NaN would reach rewards, ranges and JSON. Anything else is a GameRuntimeError.
EXACT = 2.0 ** 53


def magnitude(x) -> str:
    """A number as an arithmetic error shows it, the same for an int and for the float it rounds to."""
    try:
        f = float(x)
    except OverflowError:
        return "a number beyond ±1.8e308"
    if math.isnan(f):
        return "NaN (not a number)"
    if math.isinf(f):
        return "infinity" if f > 0 else "-infinity"
    return f"{f:.6g}"


def arithmetic_error(x) -> GameRuntimeError:
    return GameRuntimeError(f"the arithmetic gave {magnitude(x)}: a number at run time must be finite and "
                            "within ±2**53 (about 9.007e15)")


def _exact(r):
    if -EXACT < r < EXACT:  # False for NaN
        return r
    raise arithmetic_error(r)


def probability_error(p, branch: int) -> GameRuntimeError:
    return GameRuntimeError(f"the probability {magnitude(p)} of branch {branch} of this 'choose' must lie in [0, 1]")


def _probability(f, branch: int):
    """A weight that is not a constant, checked when it is drawn (a constant one is checked at check time)."""
    def p(ctx):
        v = f(ctx)
        if v.__class__ in (int, float) and 0.0 <= v <= 1.0:  # a bool is a truth value, not a probability
            return v
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise GameRuntimeError(f"the probability of branch {branch} of this 'choose' is {v!r}, not a number")
        raise probability_error(v, branch)
    return p


def _mul(a, b):
    return _exact(a * b)


def _sub(a, b):
    return _exact(a - b)


def _mod(a, b):
    if b == 0:
        raise GameRuntimeError("modulo by zero")
    return _exact(a % b)


_BIN: dict[str, Callable[[Any, Any], Any]] = {
    "*": _mul, "%": _mod,
    "==": operator.eq, "!=": operator.ne, "<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge,
}


def _add(a, b):
    if isinstance(a, tuple) or isinstance(b, tuple):
        return (a if isinstance(a, tuple) else (a,)) + (b if isinstance(b, tuple) else (b,))
    return _exact(a + b)


def _div(a, b):
    if b == 0:
        raise GameRuntimeError("division by zero")
    try:
        return _exact(a / b)
    except OverflowError:  # integers whose quotient no float holds
        raise arithmetic_error(math.inf if (a > 0) == (b > 0) else -math.inf) from None


def _freeze(v: Any) -> Any:
    return tuple(_freeze(x) for x in v) if isinstance(v, (list, tuple)) else v


def _reader(dom: D.Domain) -> Callable[[int], Any]:
    if isinstance(dom, D.EnumDomain):
        return dom.values.__getitem__
    return _memoised(dom.value) if isinstance(dom, D.SeqDomain) else dom.value


def _memoised(fn: Callable[[Any], Any], limit: int = 1 << 16) -> Callable[[Any], Any]:
    """`fn` with a bounded memo: sequence values are encoded and decoded digit by digit."""
    memo: dict = {}

    def call(v):
        try:
            hit = memo.get(v)
        except TypeError:  # unhashable: let `fn` say what is wrong with it
            return fn(v)
        if hit is None:
            if len(memo) >= limit:
                memo.clear()
            hit = memo[v] = fn(v)
        return hit
    return call


def _writer(dom: D.Domain, label: str) -> Callable[[Any], int]:
    if isinstance(dom, D.EnumDomain):
        lookup = {v: i for i, v in enumerate(dom.values)}

        def write_enum(v):
            try:
                return lookup[v]
            except (KeyError, TypeError):
                raise GameRuntimeError(f"{label}: {v!r} is not a value of {dom.name}") from None
        return write_enum
    if isinstance(dom, D.RangeDomain):
        snap = dom.snap

        def write_number(v):
            if v.__class__ is not float and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise GameRuntimeError(f"{label}: {v!r} is not a number")
            return snap(v)
        return write_number

    def write(v):
        try:
            return dom.index(v)
        except D.DomainError as e:
            raise GameRuntimeError(f"{label}: {e}") from None
    return _memoised(write)


def _Constant(value: Any) -> Fn:
    """A compiled expression known before it runs: a plain closure (the fastest call) marked foldable."""
    f = lambda ctx: value  # noqa: E731 (the plain closure the docstring names, given an attribute below)
    f.folded = (value,)  # type: ignore[attr-defined]  # a function attribute, which mypy does not model
    return f


def _constant(f: Fn) -> Any:
    """The value of a constant expression, or None."""
    folded = getattr(f, "folded", None)
    return folded[0] if folded is not None else None


class Compiler:
    """Builds closures for a program's expressions and statements."""

    def __init__(self, program: Program):
        self.fields = program.fields
        self.readers = [_reader(f.domain) for f in program.fields]
        self.writers = [_writer(f.domain, f.label) for f in program.fields]
        self.var_domains = {v.name: v.domain for v in program.variables}
        self.domains = {d.name: d for d in program.domains}
        self.user_act_index = {(a.name, a.args): i for i, a in enumerate(program.user_acts)}
        self.rule: Span | None = None  # the span of the rule whose statements are being built (for run-time errors)

    # ------------------------------------------------------------ expressions
    def expr(self, node: I.Node) -> Fn:
        return getattr(self, "e_" + node.op)(node)

    def e_const(self, node: I.Const) -> Fn:
        return _Constant(_freeze(node.value))

    def e_sym(self, node: I.Sym) -> Fn:
        return _Constant(node.name)

    def e_var(self, node: I.Var) -> Fn:
        name = node.name
        return lambda ctx: ctx.vars[name]

    def e_local(self, node: I.Local) -> Fn:
        name = node.name
        return lambda ctx: ctx.locals[name]

    def e_field(self, node: I.FieldValue) -> Fn:
        i, read = node.field, self.readers[node.field]
        return lambda ctx: read(ctx.fields[i])

    def e_belief(self, node: I.BeliefEstimate) -> Fn:
        name = node.belief
        return lambda ctx: ctx.beliefs[name].estimate()

    def e_belief_score(self, node: I.BeliefScore) -> Fn:
        name = node.belief
        return lambda ctx: ctx.beliefs[name].score()

    def e_confidence(self, node: I.Confidence) -> Fn:
        return lambda ctx: ctx.conf

    def e_draw(self, node: I.Draw) -> Fn:
        dom = self.domains[node.domain]
        size, value = dom.size, dom.value
        return lambda ctx: value(int(ctx.rng.integers(size)))

    def e_call(self, node: I.Call) -> Fn:
        if node.fn == "len" and len(node.args) == 1:  # the usual length tests
            (arg,) = node.args
            if isinstance(arg, I.Var):
                name = arg.name
                return lambda ctx: len(ctx.vars[name])
            if isinstance(arg, I.BeliefEstimate):
                name = arg.belief
                return lambda ctx: len(ctx.beliefs[name].estimate())
        return self._call(node.fn, [self.expr(a) for a in node.args])

    def e_bin(self, node: I.Binary) -> Fn:
        if node.operator in ("in", "not in"):
            return self._membership(node)
        fast = self._compare_field(node)
        if fast is not None:
            return fast
        return self._bin(node.operator, self.expr(node.left), self.expr(node.right))

    def e_not(self, node: I.Not) -> Fn:
        f = self.expr(node.operand)
        return lambda ctx: not f(ctx)

    def e_neg(self, node: I.Neg) -> Fn:
        f = self.expr(node.operand)
        return lambda ctx: -f(ctx)

    def e_if(self, node: I.Cond) -> Fn:
        c, t, e = self.expr(node.cond), self.expr(node.then), self.expr(node.orelse)
        return lambda ctx: t(ctx) if c(ctx) else e(ctx)

    def e_index(self, node: I.Index) -> Fn:
        o, i = self.expr(node.obj), self.expr(node.index)

        def index(ctx):
            seq, k = o(ctx), i(ctx)
            try:
                return seq[k]
            except (IndexError, TypeError):
                length = len(seq) if hasattr(seq, "__len__") else "?"
                raise GameRuntimeError(f"index {k!r} outside a sequence of length {length}") from None
        return index

    def e_slice(self, node: I.Slice) -> Fn:
        o = self.expr(node.obj)
        lo = self.expr(node.low) if node.low is not None else None
        hi = self.expr(node.high) if node.high is not None else None
        if lo is None and hi is not None:
            high = hi
            return lambda ctx: o(ctx)[:high(ctx)]
        if hi is None and lo is not None:
            low = lo
            return lambda ctx: o(ctx)[low(ctx):]
        low, high = lo or (lambda ctx: None), hi or (lambda ctx: None)
        return lambda ctx: o(ctx)[low(ctx):high(ctx)]

    def e_list(self, node: I.ListOf | I.TupleOf) -> Fn:
        items = [self.expr(x) for x in node.items]
        return lambda ctx: tuple(f(ctx) for f in items)

    e_tuple = e_list

    def e_table(self, node: I.TableEntry) -> Fn:
        """A table entry; keyed by a field over the same values, it is the field's value index."""
        name, keys, key = node.table, node.keys, node.key
        values = tuple(_freeze(v) for v in node.values)
        if isinstance(key, (I.Sym, I.Const)):
            return _Constant(values[keys.index(_symbol(key))])
        if isinstance(key, I.FieldValue) and getattr(self.fields[key.field].domain, "values", None) == tuple(keys):
            i = key.field
            return lambda ctx: values[ctx.fields[i]]
        by_key, k = dict(zip(keys, values)), self.expr(key)

        def lookup(ctx):
            v = k(ctx)
            try:
                return by_key[v]
            except (KeyError, TypeError):
                raise GameRuntimeError(f"the table '{name}' has no entry for {v!r}") from None
        return lookup

    def _membership(self, node: I.Binary) -> Fn:
        """`x in s`; a field in a list of its values tests the value index against a set."""
        op, left, right = node.operator, node.left, node.right
        if (isinstance(left, I.FieldValue) and isinstance(right, I.ListOf)
                and all(isinstance(x, (I.Sym, I.Const)) for x in right.items)):
            dom = self.fields[left.field].domain
            if isinstance(dom, D.EnumDomain):
                values = [_symbol(x) for x in right.items if isinstance(x, (I.Sym, I.Const))]  # all are
                i, ks = left.field, frozenset(dom.index(v) for v in values if dom.contains(v))
                if op == "in":
                    return lambda ctx: ctx.fields[i] in ks
                return lambda ctx: ctx.fields[i] not in ks
        a, b = self.expr(left), self.expr(right)

        def member(ctx):
            seq, x = b(ctx), a(ctx)
            try:
                return (x in seq) == (op == "in")
            except TypeError:
                raise GameRuntimeError(f"'{op}' needs a sequence, not {seq!r}") from None
        return member

    def _compare_field(self, node: I.Binary) -> Fn | None:
        """`Field == value` on an enumeration compares indices: no decoding on the hot path."""
        op, left, right = node.operator, node.left, node.right
        if op not in ("==", "!="):
            return None
        if not (isinstance(left, I.FieldValue) and isinstance(right, (I.Sym, I.Const))):
            left, right = right, left
        if not (isinstance(left, I.FieldValue) and isinstance(right, (I.Sym, I.Const))):
            return None
        dom = self.fields[left.field].domain
        if not isinstance(dom, D.EnumDomain) or not dom.contains(_symbol(right)):
            return None
        i, k = left.field, dom.index(_symbol(right))
        if op == "==":
            return lambda ctx: ctx.fields[i] == k
        return lambda ctx: ctx.fields[i] != k

    def _bin(self, op: str, a: Fn, b: Fn) -> Fn:
        if op == "and":
            return lambda ctx: a(ctx) and b(ctx)
        if op == "or":
            return lambda ctx: a(ctx) or b(ctx)
        if op == "+":
            return lambda ctx: _add(a(ctx), b(ctx))
        if op == "-":
            return lambda ctx: _sub(a(ctx), b(ctx))
        if op == "/":
            return lambda ctx: _div(a(ctx), b(ctx))
        f = _BIN[op]
        kb = _constant(b)
        if kb is not None:  # `x >= 7`: the constant side is not called for
            return lambda ctx: f(a(ctx), kb)
        return lambda ctx: f(a(ctx), b(ctx))

    def _call(self, fn: str, args: list[Fn]) -> Fn:
        if fn == "len":
            (a,) = args
            return lambda ctx: len(a(ctx))
        if fn == "abs":
            (a,) = args
            return lambda ctx: abs(a(ctx))
        g = {"min": min, "max": max}[fn]
        return lambda ctx: g(*(f(ctx) for f in args))

    def _index_expr(self, node: I.Node, field: int) -> Fn:
        """An expression whose value is assigned to `field`, as the value index it encodes to:
        constants (and the branches of a conditional) are encoded once, here."""
        write = self.writers[field]
        if isinstance(node, (I.Const, I.Sym)):
            try:
                k = write(_freeze(_symbol(node)))
            except GameRuntimeError:  # not for us to report before the statement runs
                pass
            else:
                return _Constant(k)
        if isinstance(node, I.Cond):
            c, t, e = self.expr(node.cond), self._index_expr(node.then, field), self._index_expr(node.orelse, field)
            kt, ke = _constant(t), _constant(e)
            if kt is not None and ke is not None:
                return lambda ctx: kt if c(ctx) else ke
            return lambda ctx: t(ctx) if c(ctx) else e(ctx)
        f = self.expr(node)
        return lambda ctx: write(f(ctx))

    # ------------------------------------------------------------ statements
    def block(self, stmts: tuple) -> Proc:
        procs = [self.stmt(s) for s in stmts]
        if not procs:
            return lambda ctx: None
        if len(procs) == 1:
            return procs[0]

        def run(ctx):
            for p in procs:
                p(ctx)
        return run

    def stmt(self, node: I.Node) -> Proc:
        proc = getattr(self, "s_" + node.op)(node)
        return proc if getattr(proc, "safe", False) else located(proc, node.span, self.rule)

    def s_assign_var(self, node: I.AssignVar) -> Proc:
        name, f = node.name, self.expr(node.value)
        write = _writer(self.var_domains[name], name)
        dom = self.var_domains[name]

        def assign_var(ctx):
            v = f(ctx)
            idx = write(v)
            ctx.vars[name] = dom.value(idx) if isinstance(dom, D.RangeDomain) else v
        return assign_var

    def s_assign_fields(self, node: I.AssignFields) -> Proc:
        fields, value = node.fields, node.value
        if len(fields) == 1:
            i = fields[0]
            g = self._index_expr(value, i)
            k = _constant(g)
            if k is not None:
                def assign_constant(ctx):
                    ctx.fields[i] = k
                assign_constant.safe = True  # type: ignore[attr-defined]  # it cannot fail: no place to name
                return assign_constant

            def assign_one(ctx):
                ctx.fields[i] = g(ctx)
            return assign_one
        # one value per field: no tuple built
        if isinstance(value, (I.TupleOf, I.ListOf)) and len(value.items) == len(fields):
            parts = [self._index_expr(v, i) for i, v in zip(fields, value.items)]

            def assign_parts(ctx):
                # every part is read before any field is written: `Pair := (Pair.y, Pair.x)` swaps
                for i, k in zip(fields, [g(ctx) for g in parts]):
                    ctx.fields[i] = k
            return assign_parts
        f, writers = self.expr(value), [self.writers[i] for i in fields]

        def assign_many(ctx):
            values = f(ctx)
            for i, w, v in zip(fields, writers, values):
                ctx.fields[i] = w(v)
        return assign_many

    def s_if(self, node: I.IfStmt) -> Proc:
        c, t, e = self.expr(node.cond), self.block(node.then), self.block(node.orelse)

        def if_(ctx):
            if c(ctx):
                t(ctx)
            else:
                e(ctx)
        return if_

    def s_choose(self, node: I.Choose) -> Proc:
        probs = [self.expr(c.probability) if isinstance(c.probability, (I.Const, I.Sym))
                 else _probability(self.expr(c.probability), k) for k, c in enumerate(node.choices, 1)]
        bodies = [self.block(c.body) for c in node.choices]

        def choose(ctx):
            u, acc = ctx.rng.random(), 0.0
            for p, body in zip(probs, bodies):
                acc += p(ctx)
                if u < acc:
                    body(ctx)
                    return
            bodies[-1](ctx)
        return choose

    def s_let(self, node: I.Let) -> Proc:
        name, value, body = node.var, self.expr(node.value), self.block(node.body)

        def let(ctx):
            v = value(ctx)  # read where the let stands, before its name is bound
            outer = ctx.locals
            inner = ctx.locals = dict(outer)  # a copy: the dicts of pattern bindings are shared
            inner[name] = v
            try:
                body(ctx)
            finally:
                ctx.locals = outer
        return let

    def s_for(self, node: I.For) -> Proc:
        name, it, body = node.var, self.expr(node.iterable), self.block(node.body)

        def for_(ctx):
            # the loop variable lives in a copy: the dicts of pattern bindings are shared
            outer = ctx.locals
            inner = ctx.locals = dict(outer)
            try:
                for v in it(ctx):
                    inner[name] = v
                    body(ctx)
            finally:
                ctx.locals = outer
        return for_

    def s_say(self, node: I.Say) -> Proc:
        name, args = node.act, [self.expr(a) for a in node.args]
        table = self.user_act_index
        if len(args) <= 1:  # the common case: index by the argument's value alone
            by_value = {key[1][0] if key[1] else None: i for key, i in table.items()
                        if key[0] == name and len(key[1]) == len(args)}
            f = args[0] if args else (lambda ctx: None)

            def say_one(ctx):
                v = f(ctx)
                try:
                    ctx.said.append(by_value[v])
                except (KeyError, TypeError):
                    said = "" if v is None else v
                    raise GameRuntimeError(f"the user says {name}({said}), which is not a user act") from None
            return say_one

        def say(ctx):
            key = (name, tuple(f(ctx) for f in args))
            try:
                ctx.said.append(table[key])
            except KeyError:
                said = ", ".join(map(str, key[1]))
                raise GameRuntimeError(f"the user says {name}({said}), which is not a user act") from None
        return say

    def s_reset(self, node: I.Reset) -> Proc:
        name = node.belief
        return lambda ctx: ctx.beliefs[name].reset()



def _symbol(node: I.Const | I.Sym) -> Any:
    """The value a constant or an enumeration value stands for."""
    return node.name if isinstance(node, I.Sym) else node.value
