"""The expression IR turned into closures, once per game: the runtime never walks the IR per turn.

Values: enumeration values are strings, numbers are numbers, sequences are tuples.
Predicate fields hold value indices; reading one decodes it, assigning encodes it
(a number assigned to a range field snaps to the nearest step, clamped: counters
saturate rather than crash a long run).
"""

from __future__ import annotations

import operator
from typing import Any, Callable

from rdsl.semantics import domains as D
from rdsl.semantics.model import Model


class GameRuntimeError(RuntimeError):
    """A game that does something impossible at run time (an index out of range, no form holds, …)."""


class Context:
    """The mutable state of one dialogue that expressions read and statements write."""

    __slots__ = ("fields", "vars", "beliefs", "locals", "rng", "said", "conf")

    def __init__(self, n_fields: int):
        self.fields: list[int] = [0] * n_fields
        self.vars: dict[str, Any] = {}
        self.beliefs: dict[str, Any] = {}
        self.locals: dict[str, Any] = {}
        self.rng = None
        self.said: list[int] | None = None
        self.conf = 1.0  # the confidence of the user act being perceived (1 when perceived exactly)


Fn = Callable[[Context], Any]
Proc = Callable[[Context], None]

_BIN: dict[str, Callable[[Any, Any], Any]] = {
    "*": operator.mul, "%": operator.mod,
    "==": operator.eq, "!=": operator.ne, "<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge,
}


def _add(a, b):
    if isinstance(a, tuple) or isinstance(b, tuple):
        return (a if isinstance(a, tuple) else (a,)) + (b if isinstance(b, tuple) else (b,))
    return a + b


def _div(a, b):
    if b == 0:
        raise GameRuntimeError("division by zero")
    return a / b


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

        def write(v):
            if v.__class__ is not float and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise GameRuntimeError(f"{label}: {v!r} is not a number")
            return snap(v)
        return write

    def write(v):
        try:
            return dom.index(v)
        except D.DomainError as e:
            raise GameRuntimeError(f"{label}: {e}") from None
    return _memoised(write)


def _Constant(value: Any) -> Fn:
    """A compiled expression known before it runs: a plain closure (the fastest call) marked foldable."""
    f = lambda ctx: value  # noqa: E731
    f.folded = (value,)
    return f


def _constant(f: Fn) -> Any:
    """The value of a constant expression, or None."""
    folded = getattr(f, "folded", None)
    return folded[0] if folded is not None else None


class Compiler:
    """Builds closures for a model's expressions and statements."""

    def __init__(self, model: Model):
        self.model = model
        self.readers = [_reader(f.domain) for f in model.fields]
        self.writers = [_writer(f.domain, f.label) for f in model.fields]
        self.var_domains = {v.name: v.domain for v in model.variables}
        self.domains = {d.name: d for d in model.domains}
        self.user_act_index = {(a.name, a.args): i for i, a in enumerate(model.user_acts)}

    # ------------------------------------------------------------ expressions
    def expr(self, ir: tuple) -> Fn:
        op = ir[0]
        if op in ("const", "sym"):
            return _Constant(_freeze(ir[1]))
        if op == "var":
            name = ir[1]
            return lambda ctx: ctx.vars[name]
        if op == "local":
            name = ir[1]
            return lambda ctx: ctx.locals[name]
        if op == "field":
            i, read = ir[1], self.readers[ir[1]]
            return lambda ctx: read(ctx.fields[i])
        if op == "belief":
            name = ir[1]
            return lambda ctx: ctx.beliefs[name].estimate()
        if op == "belief_score":
            name = ir[1]
            return lambda ctx: ctx.beliefs[name].score()
        if op == "confidence":
            return lambda ctx: ctx.conf
        if op == "draw":
            dom = self.domains[ir[1]]
            size, value = dom.size, dom.value
            return lambda ctx: value(int(ctx.rng.integers(size)))
        if op == "call":
            if ir[1] == "len" and len(ir) == 3 and ir[2][0] in ("var", "belief"):  # the usual length tests
                name = ir[2][1]
                if ir[2][0] == "var":
                    return lambda ctx: len(ctx.vars[name])
                return lambda ctx: len(ctx.beliefs[name].estimate())
            return self._call(ir[1], [self.expr(a) for a in ir[2:]])
        if op == "bin" and ir[1] in ("in", "not in"):
            return self._membership(ir)
        if op == "bin":
            fast = self._compare_field(ir)
            if fast is not None:
                return fast
            return self._bin(ir[1], self.expr(ir[2]), self.expr(ir[3]))
        if op == "not":
            f = self.expr(ir[1])
            return lambda ctx: not f(ctx)
        if op == "neg":
            f = self.expr(ir[1])
            return lambda ctx: -f(ctx)
        if op == "if":
            c, t, e = self.expr(ir[1]), self.expr(ir[2]), self.expr(ir[3])
            return lambda ctx: t(ctx) if c(ctx) else e(ctx)
        if op == "index":
            o, i = self.expr(ir[1]), self.expr(ir[2])

            def index(ctx):
                seq, k = o(ctx), i(ctx)
                try:
                    return seq[k]
                except (IndexError, TypeError):
                    raise GameRuntimeError(f"index {k!r} outside a sequence of length {len(seq) if hasattr(seq, '__len__') else '?'}") from None
            return index
        if op == "slice":
            o = self.expr(ir[1])
            lo = self.expr(ir[2]) if ir[2] is not None else None
            hi = self.expr(ir[3]) if ir[3] is not None else None
            if lo is None and hi is not None:
                return lambda ctx: o(ctx)[:hi(ctx)]
            if hi is None and lo is not None:
                return lambda ctx: o(ctx)[lo(ctx):]
            lo, hi = lo or (lambda ctx: None), hi or (lambda ctx: None)
            return lambda ctx: o(ctx)[lo(ctx):hi(ctx)]
        if op == "table":
            return self._table(ir)
        if op in ("list", "tuple"):
            items = [self.expr(x) for x in ir[1:]]
            return lambda ctx: tuple(f(ctx) for f in items)
        raise AssertionError(f"unknown IR {op!r}")

    def _table(self, ir: tuple) -> Fn:
        """A table entry; keyed by a field over the same values, it is the field's value index."""
        _, name, keys, values, key = ir
        values = tuple(_freeze(v) for v in values)
        if key[0] in ("sym", "const"):
            return _Constant(values[keys.index(key[1])])
        if key[0] == "field" and getattr(self.model.fields[key[1]].domain, "values", None) == tuple(keys):
            i = key[1]
            return lambda ctx: values[ctx.fields[i]]
        by_key, k = dict(zip(keys, values)), self.expr(key)

        def lookup(ctx):
            v = k(ctx)
            try:
                return by_key[v]
            except (KeyError, TypeError):
                raise GameRuntimeError(f"the table '{name}' has no entry for {v!r}") from None
        return lookup

    def _membership(self, ir: tuple) -> Fn:
        """`x in s`; a field in a list of its values tests the value index against a set."""
        op, left, right = ir[1], ir[2], ir[3]
        if left[0] == "field" and right[0] == "list" and all(x[0] in ("sym", "const") for x in right[1:]):
            dom = self.model.fields[left[1]].domain
            if isinstance(dom, D.EnumDomain):
                i, ks = left[1], frozenset(dom.index(x[1]) for x in right[1:] if dom.contains(x[1]))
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

    def _compare_field(self, ir: tuple) -> Fn | None:
        """`Field == value` on an enumeration compares indices: no decoding on the hot path."""
        op, left, right = ir[1], ir[2], ir[3]
        if op not in ("==", "!=") or left[0] != "field" or right[0] not in ("sym", "const"):
            left, right = right, left
        if op not in ("==", "!=") or left[0] != "field" or right[0] not in ("sym", "const"):
            return None
        dom = self.model.fields[left[1]].domain
        if not isinstance(dom, D.EnumDomain) or not dom.contains(right[1]):
            return None
        i, k = left[1], dom.index(right[1])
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
            return lambda ctx: a(ctx) - b(ctx)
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

    def _index_expr(self, ir: tuple, field: int) -> Fn:
        """An expression whose value is assigned to `field`, as the value index it encodes to:
        constants (and the branches of a conditional) are encoded once, here."""
        write = self.writers[field]
        if ir[0] in ("const", "sym"):
            try:
                k = write(_freeze(ir[1]))
            except GameRuntimeError:  # not for us to report before the statement runs
                pass
            else:
                return _Constant(k)
        if ir[0] == "if":
            c, t, e = self.expr(ir[1]), self._index_expr(ir[2], field), self._index_expr(ir[3], field)
            kt, ke = _constant(t), _constant(e)
            if kt is not None and ke is not None:
                return lambda ctx: kt if c(ctx) else ke
            return lambda ctx: t(ctx) if c(ctx) else e(ctx)
        f = self.expr(ir)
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

    def stmt(self, s: tuple) -> Proc:
        op = s[0]
        if op == "assign_var":
            name, f = s[1], self.expr(s[2])
            write = _writer(self.var_domains[name], name)
            dom = self.var_domains[name]

            def assign_var(ctx):
                v = f(ctx)
                idx = write(v)
                ctx.vars[name] = dom.value(idx) if isinstance(dom, D.RangeDomain) else v
            return assign_var
        if op == "assign_fields":
            fields, value = s[1], s[2]
            if len(fields) == 1:
                i = fields[0]
                g = self._index_expr(value, i)
                k = _constant(g)
                if k is not None:
                    def assign_constant(ctx):
                        ctx.fields[i] = k
                    return assign_constant

                def assign_one(ctx):
                    ctx.fields[i] = g(ctx)
                return assign_one
            if value[0] in ("tuple", "list") and len(value) - 1 == len(fields):  # one value per field, no tuple built
                parts = [self._index_expr(v, i) for i, v in zip(fields, value[1:])]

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
        if op == "if":
            c, t, e = self.expr(s[1]), self.block(s[2]), self.block(s[3])

            def if_(ctx):
                if c(ctx):
                    t(ctx)
                else:
                    e(ctx)
            return if_
        if op == "choose":
            probs = [self.expr(p) for p, _ in s[1]]
            bodies = [self.block(b) for _, b in s[1]]

            def choose(ctx):
                u, acc = ctx.rng.random(), 0.0
                for p, body in zip(probs, bodies):
                    acc += p(ctx)
                    if u < acc:
                        body(ctx)
                        return
                bodies[-1](ctx)
            return choose
        if op == "for":
            name, it, body = s[1], self.expr(s[2]), self.block(s[3])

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
        if op == "say":
            name, args = s[1], [self.expr(a) for a in s[2]]
            table = self.user_act_index
            if len(args) <= 1:  # the common case: index by the argument's value alone
                by_value = {key[1][0] if key[1] else None: i for key, i in table.items() if key[0] == name and len(key[1]) == len(args)}
                f = args[0] if args else (lambda ctx: None)

                def say_one(ctx):
                    v = f(ctx)
                    try:
                        ctx.said.append(by_value[v])
                    except (KeyError, TypeError):
                        raise GameRuntimeError(f"the user says {name}({'' if v is None else v}), which is not a user act") from None
                return say_one

            def say(ctx):
                key = (name, tuple(f(ctx) for f in args))
                try:
                    ctx.said.append(table[key])
                except KeyError:
                    raise GameRuntimeError(f"the user says {name}({', '.join(map(str, key[1]))}), which is not a user act") from None
            return say
        if op == "reset":
            name = s[1]
            return lambda ctx: ctx.beliefs[name].reset()
        raise AssertionError(f"unknown statement {op!r}")

