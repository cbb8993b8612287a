"""Source generation: a compiled game's rules, user model, reward and beliefs as numba-compilable Python.

Each game gets one generated module (cached on disk under its content hash, see
`kernel.py`): the training loop of `template.RUN` around `template.DIALOGUE`, with the game's
parts written in at its markers (`Generator.parts`). The parts mirror the interpreter's closures
(`rdsl/runtime/evaluate.py`) statement by statement, with every expression's type resolved
here, once:

- numbers, booleans and enumeration values are float64 (an enumeration value is its
  symbol id; ids are given in the order of the names, so `<` on values is `<` on ids);
- a sequence is a 1-D float64 array;
- a dialogue's state is a tuple of arrays, `E` (fields, variables, beliefs, the user's
  turn, the simulation's random streams), unpacked once at the top of the loop;
- a random draw is written out in place (`uniform`, `integers`); an expression that needs one
  inside a branch (`if … then … else`, `and`, `or`) becomes statements, so that only what the
  interpreter evaluates draws.

What the generator cannot express identically raises `Unsupported` with the reason,
and the interpreter runs that game instead.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from rdsl.compiler.game import CompiledGame
from rdsl.semantics import domains as D
from rdsl.semantics import ir as I
from rdsl.source import Span

NUMS = ("bool", "int", "float", "num")
# The simulator's numbers reach the kernel at run time, in its frame, not in its code: games that differ
# only in them (a --set cell, a fitted game) share one compiled kernel. Per channel plan: the error, and
# the right (r) and wrong (w) confidence's kind, parameters and Beta stream; sim_p holds the user model's
# coherence and the literal weights of its chooses (`Generator.sim_values`).
# Then each plan's constant miss rate, the confusion rows' probabilities, each channel's constant false alarm
# rate, and the confidence pairs (kind, a, b, Beta stream) of `pair_ids`, as [pair, 0 right | 1 wrong].
SIM_FIELDS = ("pl_err", "plr_k", "plr_a", "plr_b", "plr_j", "plw_k", "plw_a", "plw_b", "plw_j", "pl_miss", "pl_cf",
              "fa_p", "cp_k", "cp_a", "cp_b", "cp_j", "sim_p")
SAID_CAPACITY = 1 << 16  # user acts in one turn
E_FIELDS = ("fl, xv, qv, ql, bev, bhas, bfresh, btop, btopv, best, bestn, bscore, bok, "
            "rng, ub, us, bb, bs, bp, " + ", ".join(SIM_FIELDS) + ", said, sn, scratch, err, errv, where")
# where: [the dialogue, its turn (0 at the start), the place (an index into Generator.sites, -1 for none),
# 1 while this game's dialogue runs (in a hierarchy, the deepest game still marked is where an error was)]
ENV_STREAM = ("rng", "ub", "us")
AGENT_STREAM = ("arng", "aub", "aus")
STAR_ARGS = ("SLOTS, K, PRIOR, bev, bhas, bfresh, btop, btopv, TO_VALUE, KEEP, best, bestn, bscore, bok, scratch, "
             "err, errv")


CONTRADICTION = ("the evidence in slot {0} of belief {1} has probability {2}: recognitions that contradict each "
                 "other where a CPT has zeros (such as confusion(1.0) with a confidence of 1)")


# the interpreter's message (rdsl.runtime.evaluate.arithmetic_error), its number shown by `magnitude`
PROBABILITY = "the probability {0} of branch {branch} of this 'choose' must lie in [0, 1]"  # evaluate.probability_error
ARITHMETIC = "the arithmetic gave {0}: a number at run time must be finite and within ±2**53 (about 9.007e15)"
RATE = "the {what} {{0}} of channel '{channel}' must lie in [0, 1]"  # interpreter.rate_error


def pair_ids(program) -> tuple[list[int], list[list[int]]]:
    """Each channel's plain confidence pair, and its `confidence … when` pairs, as rows of one table."""
    plain, conditional, n = [], [], 0
    for ch in program.channels:
        plain.append(n)
        conditional.append(list(range(n + 1, n + 1 + len(ch.confidences))))
        n += 1 + len(ch.confidences)
    return plain, conditional

def param_values(game: CompiledGame, values: Mapping[str, Any]) -> np.ndarray:
    """A game's parameters as its kernel takes them (P), in Program.params order: `values` by name (an
    enumeration's value by its name), the others at their defaults; an enumeration's as its index."""
    out = np.zeros(max(len(game.program.params), 1))
    variables = {v.name: v for v in game.model.variables}
    for i, name in enumerate(game.program.params):
        v = variables[name]
        value = values.get(name, v.init)
        out[i] = v.domain.values.index(value) if isinstance(v.domain, D.EnumDomain) else float(value)
    return out


class Unsupported(Exception):
    """A construct the compiled backend does not run (the interpreter does)."""


@dataclass(frozen=True)
class Seq:
    element: str | None  # a scalar type, or None for the empty sequence


def _seq_of(dom: D.SeqDomain) -> str:
    return _scalar_type(dom.element)


def _scalar_type(dom: D.Domain) -> str:
    if isinstance(dom, D.EnumDomain):
        return "sym"
    if isinstance(dom, D.RangeDomain):
        return "int" if isinstance(dom.low, int) and isinstance(dom.step, int) else "float"
    raise Unsupported(f"sequences of sequences ({dom.name})")


def domain_type(dom: D.Domain):
    return Seq(_seq_of(dom)) if isinstance(dom, D.SeqDomain) else _scalar_type(dom)


def value_type(v: Any):
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int):
        return "int"
    if isinstance(v, float):
        return "float"
    if isinstance(v, str):
        return "sym"
    if isinstance(v, (tuple, list)):
        return Seq(_unify_all([value_type(x) for x in v]) if v else None)
    raise Unsupported(f"the value {v!r}")


def _unify(a, b):
    if a == b:
        return a
    if isinstance(a, Seq) and isinstance(b, Seq):
        if a.element is None or b.element is None:
            return a if b.element is None else b
        return Seq(_unify(a.element, b.element))
    if a in NUMS and b in NUMS:
        return "num"
    raise Unsupported(f"a value that may be {a} or {b}")


def _arith(a: str, b: str) -> str:
    """The type of a + b, a - b, a * b, a % b on numbers: int with int (booleans count as int), else float."""
    if a in ("int", "bool") and b in ("int", "bool"):
        return "int"
    if "num" in (a, b):
        return "num"
    return "float"


def _unify_all(types):
    t = types[0]
    for u in types[1:]:
        t = _unify(t, u)
    return t


def _freeze(v: Any) -> Any:
    return tuple(_freeze(x) for x in v) if isinstance(v, (list, tuple)) else v


def _walk_strings(x, out: set) -> None:
    if isinstance(x, str):
        out.add(x)
    elif isinstance(x, I.Node):
        for f in dataclasses.fields(x):
            if f.name != "span":
                _walk_strings(getattr(x, f.name), out)
    elif isinstance(x, (tuple, list)):
        for y in x:
            _walk_strings(y, out)


class Generator:
    """Builds the module source for one compiled game; `tables` are the arrays it refers to."""

    def __init__(self, game: CompiledGame):
        self.game = game
        m = self.m = game.model
        self.p = game.program  # what runs; the model names things
        strings: set[str] = set()
        for d in list(m.domains) + [f.domain for f in m.fields] + [v.domain for v in m.variables] + \
                [b.element for b in m.beliefs] + [o.domain for o in m.outcomes]:
            self._domain_strings(d, strings)
        _walk_strings([a.args for a in m.system_acts + m.user_acts], strings)
        _walk_strings([v.init for v in m.variables], strings)
        _walk_strings([h.binds for h in self._handlers()], strings)
        _walk_strings(self._all_ir(), strings)
        self.symbols = sorted(strings)
        self.sym = {s: i for i, s in enumerate(self.symbols)}
        self.tables: dict[str, np.ndarray] = {}
        self.lines: list[str] = []
        self._n = 0
        self.scalar_vars = {v.name: j for j, v in
                            enumerate(x for x in m.variables if not isinstance(x.domain, D.SeqDomain))}
        self.seq_vars = {v.name: j for j, v in enumerate(x for x in m.variables if isinstance(x.domain, D.SeqDomain))}
        self.var_domain = {v.name: v.domain for v in m.variables}
        self.belief_index = {b.name: i for i, b in enumerate(m.beliefs)}
        self.reads_belief = False  # whether the statement being generated reads a belief
        self.sim_values: list[float] = []  # sim_p: the user model's coherence, then its chooses' literal weights
        self.in_user = False  # generating the user model: its literal choose weights are simulator numbers
        self.errors: list[tuple[str, tuple]] = [(CONTRADICTION, ("int", "belief", "float"))]  # "@0" is the belief's
        # the places run-time errors name, as the interpreter's closures do: (the innermost statement, or the
        # guard, reward or belief start, that runs; the rule it is in); `where[2]` holds the current one
        self.sites: list[tuple[Any, Any]] = []
        self.rule_at: Span | None = None
        self.site_now = -1

    @staticmethod
    def _domain_strings(d: D.Domain, out: set) -> None:
        if isinstance(d, D.EnumDomain):
            out.update(d.values)
        elif isinstance(d, D.SeqDomain):
            Generator._domain_strings(d.element, out)

    def _handlers(self) -> list:
        r = self.p.rules
        return [*r.on_system, *r.on_user, *r.on_turn, *r.on_start, *self.p.user.responses, *self.p.user.notices]

    def _all_ir(self) -> list:
        p = self.p
        out: list = [h.when for h in self._handlers()] + [h.body for h in self._handlers()]
        out += [p.user.otherwise, p.user.on_start, p.reward.turn, p.reward.goal,
                [(b.condition, b.value) for b in p.reward.becomes], [item.value for item in p.reward.acts],
                [b.start for b in p.beliefs], [value for _, value in p.outcomes],
                [(inv.args, inv.binds) for inv in p.invocations if inv is not None],
                [(a.value, a.values) for b in p.beliefs for a in b.afters]]
        return out

    # ------------------------------------------------------------ helpers
    def fresh(self, stem: str = "t") -> str:
        self._n += 1
        return f"{stem}{self._n}"

    def table(self, values, dtype=np.float64, stem: str = "T") -> str:
        arr = np.ascontiguousarray(np.array(values, dtype=dtype))
        for name, existing in self.tables.items():
            if name.startswith(stem) and existing.dtype == arr.dtype and existing.shape == arr.shape \
                    and np.array_equal(existing, arr, equal_nan=True):
                return name
        name = f"{stem}{len(self.tables)}"
        self.tables[name] = arr
        return name

    def sym_id(self, s: str) -> float:
        return float(self.sym[s])

    def scalar(self, v: Any) -> str:
        if isinstance(v, str):
            return repr(self.sym_id(v))
        if isinstance(v, (bool, int, float)):
            return repr(float(v))
        raise Unsupported(f"the value {v!r}")

    def sym_table(self, dom: D.EnumDomain) -> str:
        return self.table([self.sym_id(v) for v in dom.values], stem="S")

    def to_index_table(self, dom: D.EnumDomain) -> str:
        """Symbol id -> the value's index in the domain, -1 for symbols outside it."""
        t = np.full(len(self.symbols), -1, dtype=np.int64)
        for i, v in enumerate(dom.values):
            t[self.sym[v]] = i
        return self.table(t, np.int64, stem="X")

    def range_values(self, dom: D.RangeDomain) -> str:
        if dom.size > 1_000_000:
            raise Unsupported(f"a range of {dom.size} values ({dom.name})")
        return self.table([float(dom.value(i)) for i in range(dom.size)], stem="R")

    def element_values(self, dom: D.EnumDomain | D.RangeDomain) -> str:
        if isinstance(dom, D.EnumDomain):
            return self.sym_table(dom)
        return self.range_values(dom)

    def domain_values(self, dom: D.Domain) -> str:
        if isinstance(dom, D.SeqDomain):
            raise Unsupported(f"drawing a sequence of {dom.name}")
        return self.element_values(dom)

    # ------------------------------------------------------------ expressions
    def truth(self, code: str, t) -> str:
        if t == "bool":
            return code
        if t in NUMS:
            return f"({code} != 0.0)"
        if isinstance(t, Seq):
            return f"(len({code}) > 0)"
        return f"({code} >= 0.0)"  # a symbol: a non-empty name is true

    def expr(self, ir: I.Node, env: dict, d: int) -> tuple[str, Any]:
        handler = getattr(self, "e_" + ir.op, None)
        if handler is None:
            raise Unsupported(f"the expression {ir.op!r}")
        return handler(ir, env, d)

    def e_const(self, ir, env, d):
        v = _symbol(ir)
        t = value_type(v)
        if isinstance(t, Seq):
            if not v:
                return "np.empty(0)", t
            return f"{self.table([self.scalar_float(x) for x in v])}.copy()", t
        return self.scalar(v), t

    def scalar_float(self, v):
        if isinstance(v, str):
            return self.sym_id(v)
        if isinstance(v, (bool, int, float)):
            return float(v)
        raise Unsupported(f"a nested sequence {v!r}")

    e_sym = e_const

    def e_var(self, ir, env, d):
        name = ir.name
        if name in self.seq_vars:
            j = self.seq_vars[name]
            return f"qv[{j}, :ql[{j}]]", domain_type(self.var_domain[name])
        return f"xv[{self.scalar_vars[name]}]", domain_type(self.var_domain[name])

    def e_local(self, ir, env, d):
        if ir.name not in env:
            raise Unsupported(f"the local {ir.name!r} outside its binding")
        return env[ir.name]

    def e_field(self, ir, env, d):
        i = ir.field
        dom = self.m.fields[i].domain
        if isinstance(dom, D.EnumDomain):
            return f"{self.sym_table(dom)}[fl[{i}]]", "sym"
        if isinstance(dom, D.RangeDomain):
            return f"{self.range_values(dom)}[fl[{i}]]", _scalar_type(dom)
        values = self.element_values(dom.element)
        return f"seq_decode(fl[{i}], {dom.min_length}, {dom.element.size}, {values})", domain_type(dom)

    def e_belief(self, ir, env, d):
        b = self.belief_index[ir.belief]
        self.reads_belief = True
        return f"star_estimate({b}, {STAR_ARGS})", Seq(_scalar_type(self.m.beliefs[b].element))

    def e_belief_score(self, ir, env, d):
        b = self.belief_index[ir.belief]
        self.reads_belief = True
        return f"star_score({b}, {STAR_ARGS})", "float"

    def e_confidence(self, ir, env, d):
        return "conf", "float"

    def e_draw(self, ir, env, d):
        dom = next(x for x in self.m.domains if x.name == ir.domain)
        t = domain_type(dom)
        k = self.integers(d, str(dom.size), ENV_STREAM)
        return f"{self.domain_values(dom)}[{k}]", t

    def uniform(self, d: int, stream: tuple[str, str, str]) -> str:
        """Lines that take the next number of a uniform stream (`Draws.random`); its variable."""
        rng, block, state = stream
        v = self.fresh("u")
        self.emit(d, f"if {state}[0] >= {state}[1]:")
        self.emit(d + 1, f"uniform_block({rng}, {block})")
        self.emit(d + 1, f"{state}[1] = BLOCK")
        self.emit(d + 1, f"{state}[0] = 0")
        self.emit(d, f"{v} = {block}[{state}[0]]")
        self.emit(d, f"{state}[0] += 1")
        return v

    def integers(self, d: int, n: str, stream) -> str:
        """`Draws.integers(n)`: uniform on 0..n-1."""
        u = self.uniform(d, stream)
        k = self.fresh("k")
        self.emit(d, f"{k} = int({u} * {n})")
        self.emit(d, f"if {k} >= {n}:")
        self.emit(d + 1, f"{k} = {n} - 1")
        return k

    def e_call(self, ir, env, d):
        fn, args = ir.fn, [self.expr(a, env, d) for a in ir.args]
        if fn == "len":
            (code, t), = args
            if not isinstance(t, Seq):
                raise Unsupported(f"len of a {t}")
            return f"float(len({code}))", "int"
        if fn == "abs":
            (code, t), = args
            if t not in NUMS:
                raise Unsupported(f"abs of a {t}")
            return f"abs({code})", "num" if t == "bool" else t
        if len(args) == 1:
            code, t = args[0]
            if not isinstance(t, Seq) or t.element is None:
                raise Unsupported(f"{fn} of a {t}")
            return f"seq_max({code}, {fn == 'max'})", t.element
        t = _unify_all([a[1] for a in args])
        if isinstance(t, Seq):
            raise Unsupported(f"{fn} of sequences")
        code = args[0][0]
        for c, _ in args[1:]:
            code = f"v{fn}({code}, {c})"
        return code, t

    def e_not(self, ir, env, d):
        code, t = self.expr(ir.operand, env, d)
        return f"(not {self.truth(code, t)})", "bool"

    def e_neg(self, ir, env, d):
        code, t = self.expr(ir.operand, env, d)
        if t not in NUMS:
            raise Unsupported(f"minus a {t}")
        return f"(-{code})", "num" if t == "bool" else t

    def e_if(self, ir, env, d):
        """A conditional; a branch that needs statements (a draw) becomes an `if` statement, so only
        the chosen branch runs, as in the interpreter."""
        c, tc = self.expr(ir.cond, env, d)
        (a, ta), pre_a = self.capture(lambda: self.expr(ir.then, env, d + 1))
        (b, tb), pre_b = self.capture(lambda: self.expr(ir.orelse, env, d + 1))
        t = _unify(ta, tb)
        if not pre_a and not pre_b:
            return f"({a} if {self.truth(c, tc)} else {b})", t
        v = self.fresh()
        self.emit(d, f"if {self.truth(c, tc)}:")
        self.lines += pre_a
        self.emit(d + 1, f"{v} = {a}")
        self.emit(d, "else:")
        self.lines += pre_b
        self.emit(d + 1, f"{v} = {b}")
        return v, t

    def capture(self, fn):
        """fn()'s result, and the lines it emitted (taken out of the output)."""
        saved, self.lines = self.lines, []
        try:
            result = fn()
        finally:
            captured, self.lines = self.lines, saved
        return result, captured

    def e_index(self, ir, env, d):
        o, to = self.expr(ir.obj, env, d)
        i, ti = self.expr(ir.index, env, d)
        if not isinstance(to, Seq):
            raise Unsupported(f"indexing a {to}")
        element = to.element or "num"
        if ti in ("int", "bool"):
            return f"seq_item({o}, {i}, errv)", element
        if ti == "float":
            return f"float_index({o}, {i}, errv)", element
        raise Unsupported(f"an index that may be {ti}")

    def e_slice(self, ir, env, d):
        o, to = self.expr(ir.obj, env, d)
        if not isinstance(to, Seq):
            raise Unsupported(f"slicing a {to}")
        bounds = []
        for b in (ir.low, ir.high):
            if b is None:
                bounds += ["0.0", "False"]
                continue
            code, t = self.expr(b, env, d)
            if t not in ("int", "bool"):
                raise Unsupported(f"a slice bound that is a {t}")
            bounds += [code, "True"]
        return f"seq_slice({o}, {bounds[0]}, {bounds[2]}, {bounds[1]}, {bounds[3]})", to

    def e_table(self, ir, env, d):
        name, keys, values, key = ir.table, ir.keys, ir.values, ir.key
        types = [value_type(v) for v in values]
        t = _unify_all(types)
        if isinstance(t, Seq):
            raise Unsupported(f"the table {name} of sequences")
        vals = [self.scalar_float(v) for v in values]
        if isinstance(key, I.FieldValue) and getattr(self.m.fields[key.field].domain, "values", None) == tuple(keys):
            return f"{self.table(vals)}[fl[{key.field}]]", t
        k, tk = self.expr(key, env, d)
        if tk != "sym":
            raise Unsupported(f"the table {name} keyed by a {tk}")
        lookup = np.full(len(self.symbols), np.nan)
        present = np.zeros(len(self.symbols), dtype=np.bool_)
        for kk, v in zip(keys, vals):
            lookup[self.sym[kk]] = v
            present[self.sym[kk]] = True
        v = self.fresh()
        self.emit(d, f"{v} = {k}")
        self.emit(d, f"if not table_has({self.table(present, np.bool_, 'P')}, {v}):")
        self.fail(d + 1, f"the table '{name}' has no entry for {{0}}", [(v, "sym")])
        return f"{self.table(lookup)}[int({v})]", t

    def e_list(self, ir, env, d):
        items = [self.expr(x, env, d) for x in ir.items]
        if not items:
            return "np.empty(0)", Seq(None)
        t = _unify_all([x[1] for x in items])
        if isinstance(t, Seq):
            raise Unsupported("a sequence of sequences")
        if all(isinstance(x, (I.Sym, I.Const)) for x in ir.items):
            return f"{self.table([self.scalar_float(_symbol(x)) for x in ir.items])}.copy()", Seq(t)
        return f"np.array([{', '.join('float(' + c + ')' for c, _ in items)}])", Seq(t)

    e_tuple = e_list

    def e_bin(self, ir, env, d):
        op = ir.operator
        a, ta = self.expr(ir.left, env, d)
        if op in ("and", "or"):
            (b, tb), pre_b = self.capture(lambda: self.expr(ir.right, env, d + 1))
            if ta != "bool" or tb != "bool":
                raise Unsupported(f"'{op}' of a {ta} and a {tb}")
            if not pre_b:
                return f"({a} {op} {b})", "bool"
            v = self.fresh()  # the right side needs statements: they run only when it is read
            self.emit(d, f"{v} = {a}")
            self.emit(d, f"if {'' if op == 'and' else 'not '}{v}:")
            self.lines += pre_b
            self.emit(d + 1, f"{v} = {b}")
            return v, "bool"
        b, tb = self.expr(ir.right, env, d)
        if op in ("in", "not in"):
            if not isinstance(tb, Seq):
                raise Unsupported(f"'{op}' a {tb}")
            if isinstance(ta, Seq):
                raise Unsupported(f"'{op}' with a sequence on the left")
            same = tb.element is None or (ta == "sym") == (tb.element == "sym")
            test = f"seq_has({b}, {a})" if same else f"(seq_has({b}, {a}) and False)"
            return (test if op == "in" else f"(not {test})"), "bool"
        if op in ("==", "!="):
            if isinstance(ta, Seq) and isinstance(tb, Seq):
                comparable = ta.element is None or tb.element is None or \
                    (ta.element == "sym") == (tb.element == "sym")
                test = f"seq_eq({a}, {b})" if comparable else f"(seq_eq({a}, {b}) and False)"
            elif isinstance(ta, Seq) or isinstance(tb, Seq) or (ta == "sym") != (tb == "sym"):
                test = self._never(a, b)
            else:
                test = f"({a} == {b})"
            return (test if op == "==" else f"(not {test})"), "bool"
        if op in ("<", "<=", ">", ">="):
            if isinstance(ta, Seq) or isinstance(tb, Seq) or (ta == "sym") != (tb == "sym"):
                raise Unsupported(f"'{op}' between a {ta} and a {tb}")
            return f"({a} {op} {b})", "bool"
        if op == "+":
            if isinstance(ta, Seq) or isinstance(tb, Seq):
                ea = ta.element if isinstance(ta, Seq) else ta
                eb = tb.element if isinstance(tb, Seq) else tb
                element = ea if eb is None else eb if ea is None else _unify(ea, eb)
                if not isinstance(tb, Seq):
                    return f"cat_item({a}, {b})", Seq(element)
                if not isinstance(ta, Seq):
                    return f"item_cat({a}, {b})", Seq(element)
                return f"cat({a}, {b})", Seq(element)
        if ta not in NUMS or tb not in NUMS:
            raise Unsupported(f"'{op}' between a {ta} and a {tb}")
        if op == "/":
            return self.exact(f"divide({a}, {b})", d), "float"
        if op == "%":
            return self.exact(f"modulo({a}, {b})", d), _arith(ta, tb)
        if op in ("+", "-", "*"):
            return self.exact(f"({a} {op} {b})", d), _arith(ta, tb)
        raise Unsupported(f"the operator {op!r}")

    def exact(self, code: str, d: int) -> str:
        """An arithmetic result, checked as the interpreter's `_exact` checks it: finite and within ±2**53."""
        v = self.fresh()
        self.emit(d, f"{v} = {code}")
        self.emit(d, f"if not (-EXACT < {v} < EXACT):")
        self.fail(d + 1, ARITHMETIC, [(v, "magnitude")])
        return v

    def _never(self, a: str, b: str) -> str:
        """Values of different kinds are never equal; both sides are still evaluated, as the interpreter
        evaluates them (reading a belief may find contradictory evidence)."""
        return f"never({a}, {b})"

    # ------------------------------------------------------------ statements
    def emit(self, depth: int, line: str) -> None:
        self.lines.append("    " * depth + line)

    def block(self, stmts, env: dict, depth: int) -> None:
        if not stmts:
            self.emit(depth, "pass")
        for s in stmts:
            handler = getattr(self, "s_" + s.op, None)
            if handler is None:
                raise Unsupported(f"the statement {s.op!r}")
            site = self.place(depth, s.span)
            self.reads_belief = False
            handler(s, env, depth)
            self.site_now = site  # the statements inside it had their own places
            self.check_beliefs(depth)

    def place(self, depth: int, span) -> int:
        """A line that says where the code that follows is, in the rule being generated."""
        self.sites.append((span, self.rule_at))
        self.site_now = len(self.sites) - 1
        self.emit(depth, f"where[2] = {self.site_now}")
        return self.site_now

    def check_beliefs(self, depth: int) -> None:
        """After code that read a belief: the interpreter's error for contradictory evidence (errv holds
        the slot, the belief and the evidence's probability), at the place that read it."""
        if self.reads_belief:
            self.emit(depth, "if err[0]:")
            self.emit(depth + 1, f"where[2] = {self.site_now}")
            self.emit(depth + 1, "raise GameRuntimeError('@0')")
            self.reads_belief = False

    def fail(self, depth: int, template: str, values=()) -> None:
        """Raise the interpreter's GameRuntimeError here. The message is formatted in Python from
        `template` and the values the lines store in errv (`kernel.Kernel.message`): numba raises
        constant messages only."""
        kinds = []
        for j, (code, t) in enumerate(values):
            if isinstance(t, Seq):  # a sequence does not fit in errv: the message says what it was
                template = template.replace(f"{{{j}}}", "a sequence")
                kinds.append("float")
                continue
            self.emit(depth, f"errv[{j}] = float({code})")
            kinds.append(t)
        self.errors.append((template, tuple(kinds)))
        self.emit(depth, f"raise GameRuntimeError('@{len(self.errors) - 1}')")

    def seq_failure(self, depth: int, label: str, v: str, dom: D.SeqDomain) -> None:
        """Why SeqDomain.index refuses v, as the interpreter says it."""
        el = dom.element
        p = self.fresh("p")
        if isinstance(el, D.EnumDomain):
            args = f"{self.to_index_table(el)}, 0.0, 1.0, True"
            bad = f"{label}: {{0}} is not a value of {el.name}"
        else:
            args = f"NO_INDEX, {float(el.low)!r}, {float(el.step)!r}, False"
            bad = f"{label}: {{0}} is not a value of {el.name} ({el.describe()})"
        self.emit(depth, f"{p} = seq_problem({v}, {dom.min_length}, {dom.max_length}, {el.size}, {args}, errv)")
        self.emit(depth, f"if {p} == 1:")
        self.fail(depth + 1, f"{label}: a sequence of length {{0}} is outside {dom.name} "
                             f"(length {dom.min_length}..{dom.max_length})", [("errv[0]", "int")])
        self.fail(depth, bad, [("errv[0]", _seq_of(dom))])

    def s_assign_var(self, s, env, depth):
        name, (code, t) = s.name, self.expr(s.value, env, depth)
        dom = self.var_domain[name]
        if isinstance(dom, D.SeqDomain):
            j = self.seq_vars[name]
            if not isinstance(t, Seq):
                return self.fail(depth, f"{name}: {{0}} is not a sequence of {dom.name}", [(code, t)])
            v = self.fresh()
            self.emit(depth, f"{v} = {code}")
            self.emit(depth, f"if not {self.seq_check(v, dom)}:")
            self.seq_failure(depth + 1, name, v, dom)
            self.emit(depth, f"ql[{j}] = len({v})")
            self.emit(depth, f"qv[{j}, :len({v})] = {v}")
            return
        j = self.scalar_vars[name]
        if isinstance(dom, D.EnumDomain):
            if t != "sym":
                return self.fail(depth, f"{name}: {{0}} is not a value of {dom.name}", [(code, t)])
            v = self.fresh()
            self.emit(depth, f"{v} = {code}")
            self.emit(depth, f"if {self.to_index_table(dom)}[int({v})] < 0:")
            self.fail(depth + 1, f"{name}: {{0}} is not a value of {dom.name}", [(v, t)])
            self.emit(depth, f"xv[{j}] = {v}")
            return
        if t not in ("int", "float", "num"):
            return self.fail(depth, f"{name}: {{0}} is not a number", [(code, t)])
        self.emit(depth, f"xv[{j}] = {self.range_values(dom)}[{self.snap(code, dom)}]")

    def snap(self, code: str, dom: D.RangeDomain) -> str:
        return f"snap({code}, {float(dom.low)!r}, {float(dom.step)!r}, {dom.size})"

    def seq_check(self, v: str, dom: D.SeqDomain) -> str:
        el = dom.element
        if isinstance(el, D.EnumDomain):
            return (f"seq_problem({v}, {dom.min_length}, {dom.max_length}, {el.size}, {self.to_index_table(el)}, "
                    f"0.0, 1.0, True, errv) == 0")
        return (f"seq_problem({v}, {dom.min_length}, {dom.max_length}, {el.size}, NO_INDEX, {float(el.low)!r}, "
                f"{float(el.step)!r}, False, errv) == 0")

    def field_index(self, code: str, t, i: int, depth: int) -> str:
        """Lines that encode a value for field i; returns the variable holding its index."""
        f = self.m.fields[i]
        dom = f.domain
        k = self.fresh("k")
        if isinstance(dom, D.EnumDomain):
            if t != "sym":
                self.fail(depth, f"{f.label}: {{0}} is not a value of {dom.name}", [(code, t)])
                self.emit(depth, f"{k} = 0")
                return k
            v = self.fresh()
            self.emit(depth, f"{v} = {code}")
            self.emit(depth, f"{k} = {self.to_index_table(dom)}[int({v})]")
            self.emit(depth, f"if {k} < 0:")
            self.fail(depth + 1, f"{f.label}: {{0}} is not a value of {dom.name}", [(v, t)])
            return k
        if isinstance(dom, D.RangeDomain):
            if t not in ("int", "float", "num"):
                self.fail(depth, f"{f.label}: {{0}} is not a number", [(code, t)])
                self.emit(depth, f"{k} = 0")
                return k
            self.emit(depth, f"{k} = {self.snap(code, dom)}")
            return k
        if not isinstance(t, Seq):
            self.fail(depth, f"{f.label}: {{0}} is not a sequence of {dom.name}", [(code, t)])
            self.emit(depth, f"{k} = 0")
            return k
        el = dom.element
        offsets = self.table([dom._offset(n) for n in range(dom.min_length, dom.max_length + 1)], np.int64, "O")
        if isinstance(el, D.EnumDomain):
            args = f"{self.to_index_table(el)}, 0.0, 1.0, True"
        else:
            args = f"NO_INDEX, {float(el.low)!r}, {float(el.step)!r}, False"
        v = self.fresh()
        self.emit(depth, f"{v} = {code}")
        self.emit(depth, f"{k} = seq_encode({v}, {dom.min_length}, {dom.max_length}, {el.size}, {offsets}, {args})")
        self.emit(depth, f"if {k} < 0:")
        self.seq_failure(depth + 1, f.label, v, dom)
        return k

    def constant_index(self, ir, i: int, env: dict, depth: int):
        """The value index a constant (or a conditional between constants) encodes to in field i, as
        code, or None: encoded here, once, as the interpreter's `_index_expr` does."""
        if isinstance(ir, (I.Sym, I.Const)):
            v = _symbol(ir)
            if isinstance(v, bool):  # not a number to a range: the interpreter refuses it when it runs
                return None
            dom = self.m.fields[i].domain
            try:
                return str(dom.index(_freeze(v)) if not isinstance(dom, D.RangeDomain) else dom.snap(v))
            except (D.DomainError, TypeError):
                return None
        if isinstance(ir, I.Cond):
            a, b = self.constant_index(ir.then, i, env, depth), self.constant_index(ir.orelse, i, env, depth)
            if a is not None and b is not None:
                code, t = self.expr(ir.cond, env, depth)
                return f"({a} if {self.truth(code, t)} else {b})"
        return None

    def s_assign_fields(self, s, env, depth):
        fields, value = s.fields, s.value
        if len(fields) == 1:
            folded = self.constant_index(value, fields[0], env, depth)
            if folded is not None:
                self.emit(depth, f"fl[{fields[0]}] = {folded}")
                return
            code, t = self.expr(value, env, depth)
            k = self.field_index(code, t, fields[0], depth)
            self.emit(depth, f"fl[{fields[0]}] = {k}")
            return
        if isinstance(value, (I.TupleOf, I.ListOf)) and len(value.items) == len(fields):
            parts = []
            for item, i in zip(value.items, fields):
                folded = self.constant_index(item, i, env, depth)
                parts.append((folded, "index") if folded is not None else self.expr(item, env, depth))
            held = []
            for (code, t), i in zip(parts, fields):
                if t == "index":  # read now, in order, like the other parts
                    v = self.fresh("k")
                    self.emit(depth, f"{v} = {code}")
                    held.append(v)
                    continue
                v = self.fresh()
                self.emit(depth, f"{v} = {code}")
                held.append(self.field_index(v, t, i, depth))
            for i, k in zip(fields, held):
                self.emit(depth, f"fl[{i}] = {k}")
            return
        if isinstance(value, I.Cond):
            code, t = self.expr(value.cond, env, depth)
            self.emit(depth, f"if {self.truth(code, t)}:")
            self.s_assign_fields(replace(s, value=value.then), env, depth + 1)
            self.emit(depth, "else:")
            self.s_assign_fields(replace(s, value=value.orelse), env, depth + 1)
            return
        code, t = self.expr(value, env, depth)
        if not isinstance(t, Seq) or t.element is None:
            raise Unsupported(f"assigning a {t} to several fields")
        v = self.fresh()
        self.emit(depth, f"{v} = {code}")
        held = []
        for j, i in enumerate(fields):  # zip: as many fields as the sequence has values
            k = self.fresh("k")
            self.emit(depth, f"{k} = -1")
            self.emit(depth, f"if len({v}) > {j}:")
            inner = self.field_index(f"{v}[{j}]", t.element, i, depth + 1)
            self.emit(depth + 1, f"{k} = {inner}")
            held.append(k)
        for i, k in zip(fields, held):
            self.emit(depth, f"if {k} >= 0:")
            self.emit(depth + 1, f"fl[{i}] = {k}")

    def s_if(self, s, env, depth):
        code, t = self.expr(s.cond, env, depth)
        c = self.fresh("c")
        self.emit(depth, f"{c} = {self.truth(code, t)}")
        self.check_beliefs(depth)  # before the branches, which are places of their own
        self.emit(depth, f"if {c}:")
        self.block(s.then, env, depth + 1)
        if s.orelse:
            self.emit(depth, "else:")
            self.block(s.orelse, env, depth + 1)

    def sim_value(self, value: float) -> str:
        """A simulator's number, read from the frame's sim_p (the same float the interpreter uses)."""
        self.sim_values.append(value)
        return f"sim_p[{len(self.sim_values) - 1}]"

    def s_choose(self, s, env, depth):
        u, acc = self.uniform(depth, ENV_STREAM), self.fresh("acc")
        self.emit(depth, f"{acc} = 0.0")
        branches = [(c.probability, c.body) for c in s.choices]
        for n, (p, body) in enumerate(branches):
            if self.in_user and isinstance(p, I.Const) and isinstance(p.value, (int, float)) \
                    and not isinstance(p.value, bool):
                code, t = self.sim_value(float(p.value)), "float"
            else:
                code, t = self.expr(p, env, depth)
            if t not in NUMS:
                raise Unsupported(f"a choose weight that is a {t}")
            if not isinstance(p, (I.Const, I.Sym)):  # the interpreter's `_probability`
                w = self.fresh("w")
                self.emit(depth, f"{w} = {code}")
                self.check_beliefs(depth)
                self.emit(depth, f"if not (0.0 <= {w} <= 1.0):")
                self.fail(depth + 1, PROBABILITY.replace("{branch}", str(n + 1)), [(w, "magnitude")])
                code = w
            self.emit(depth, f"{acc} += {code}")
            self.check_beliefs(depth)
            if n == len(branches) - 1:
                self.block(body, env, depth)
                break
            self.emit(depth, f"if {u} < {acc}:")
            self.block(body, env, depth + 1)
            self.emit(depth, "else:")
            depth += 1

    def s_let(self, s, env, depth):
        code, t = self.expr(s.value, env, depth)
        v = self.fresh("let")
        self.emit(depth, f"{v} = {'np.copy(' + code + ')' if isinstance(t, Seq) else code}")  # a value, not a view
        self.check_beliefs(depth)
        self.block(s.body, {**env, s.var: (v, t)}, depth)

    def s_for(self, s, env, depth):
        name, (code, t), body = s.var, self.expr(s.iterable, env, depth), s.body
        if not isinstance(t, Seq):
            raise Unsupported(f"'for' over a {t}")
        items, i = self.fresh("it"), self.fresh("i")
        local = self.fresh("L")
        self.emit(depth, f"{items} = np.copy({code})")
        self.check_beliefs(depth)
        self.emit(depth, f"for {i} in range(len({items})):")
        self.emit(depth + 1, f"{local} = {items}[{i}]")
        self.block(body, {**env, name: (local, t.element or "num")}, depth + 1)

    def s_say(self, s, env, depth):
        name, args = s.act, [self.expr(a, env, depth) for a in s.args]
        candidates = [(i, a.args) for i, a in enumerate(self.m.user_acts)
                      if a.name == name and len(a.args) == len(args)]
        if not args:
            if not candidates:
                return self.fail(depth, f"the user says {name}(), which is not a user act")
            self.emit(depth, f"push(said, sn, {candidates[0][0]})")
            return
        if len(args) == 1 and args[0][1] == "sym":
            lookup = np.full(len(self.symbols), -1, dtype=np.int64)
            for i, (v,) in reversed(candidates):
                if isinstance(v, str):
                    lookup[self.sym[v]] = i
            k, v = self.fresh("k"), self.fresh()
            self.emit(depth, f"{v} = {args[0][0]}")
            self.emit(depth, f"{k} = {self.table(lookup, np.int64, 'A')}[int({v})]")
            self.emit(depth, f"if {k} < 0:")
            self.fail(depth + 1, f"the user says {name}({{0}}), which is not a user act", [(v, "name")])
            self.emit(depth, f"push(said, sn, {k})")
            return
        held = []
        for code, t in args:
            if isinstance(t, Seq):
                raise Unsupported("a user act with a sequence argument")
            v = self.fresh()
            self.emit(depth, f"{v} = {code}")
            held.append((v, t))
        k = self.fresh("k")
        self.emit(depth, f"{k} = -1")
        first = True
        for i, values in candidates:
            tests = []
            for (v, t), x in zip(held, values):
                if (t == "sym") != isinstance(x, str):
                    break  # an argument of the other kind: not this act
                tests.append(f"{v} == {self.scalar(x)}")
            else:
                self.emit(depth, f"{'if' if first else 'elif'} {' and '.join(tests)}:")
                self.emit(depth + 1, f"{k} = {i}")
                first = False
        self.emit(depth, f"if {k} < 0:")
        shown = ", ".join(f"{{{j}}}" for j in range(len(held)))
        self.fail(depth + 1, f"the user says {name}({shown}), which is not a user act",
                  [(v, "name" if t == "sym" else t) for v, t in held])
        self.emit(depth, f"push(said, sn, {k})")

    def s_reset(self, s, env, depth):
        self.emit(depth, f"belief_reset({self.belief_index[s.belief]}, SLOTS, bhas, bfresh, bok)")

    def rule_dispatch(self, rules, n_acts: int, act_var: str, depth: int, then=None) -> None:
        """Each rule's occurrences of the act in order, its pattern variables bound from tables;
        `then(depth)` after a body that ran (the user model stops at its first response)."""
        for r in rules:
            self.rule_at = r.span
            self.rule_body(r, n_acts, act_var, depth, then)
            self.rule_at = None

    def rule_body(self, r, n_acts: int, act_var: str, depth: int, then) -> None:
        counts = np.zeros(n_acts, dtype=np.int64)
        for a in r.acts:
            counts[a] += 1
        most = int(counts.max()) if len(counts) else 0
        if most == 0:
            return
        names = sorted({n for binds in r.binds for n, _ in binds})
        o = self.fresh("o")
        self.emit(depth, f"for {o} in range({self.table(counts, np.int64, 'C')}[{act_var}]):")
        env = {}
        for n in names:
            values = np.full((most, len(counts)), np.nan)
            kinds = set()
            seen = np.zeros(len(counts), dtype=np.int64)
            for a, binds in zip(r.acts, r.binds):
                d = dict(binds)
                if n in d:
                    values[seen[a], a] = self.scalar_float(d[n])
                    kinds.add(value_type(d[n]))
                seen[a] += 1
            t = _unify_all(sorted(kinds, key=str))
            local = self.fresh("L")
            self.emit(depth + 1, f"{local} = {self.table(values, stem='B')}[{o}, {act_var}]")
            env[n] = (local, t)
        inner = depth + 1
        if r.when is not None:
            self.place(inner, r.when.span)
            self.reads_belief = False
            code, t = self.expr(r.when, env, inner)
            when = self.fresh("w")
            self.emit(inner, f"{when} = {self.truth(code, t)}")
            self.check_beliefs(inner)
            self.emit(inner, f"if {when}:")
            inner += 1
        self.block(r.body, env, inner)
        if then is not None:
            then(inner)

    def reward_items(self, side: str, act_var: str, depth: int) -> None:
        n = len(self.m.system_acts) if side == "system" else len(self.m.user_acts)
        for item in self.p.reward.acts:
            if item.side != side:
                continue
            acts, value = item.acts, item.value
            counts = np.zeros(n, dtype=np.int64)
            for a in acts:
                counts[a] += 1
            o = self.fresh("o")
            self.emit(depth, f"for {o} in range({self.table(counts, np.int64, 'C')}[{act_var}]):")
            self.place(depth + 1, value.span)
            self.reads_belief = False
            code, _ = self.number(value, depth + 1)
            self.emit(depth + 1, f"reward += {code}")
            self.check_beliefs(depth + 1)

    def number(self, ir, depth: int) -> tuple[str, str]:
        code, t = self.expr(ir, {}, depth)
        if t not in NUMS:
            raise Unsupported(f"a reward that is a {t}")
        return code, t


    # ------------------------------------------------------------ the parts of the turn
    def part(self, make) -> list[str]:
        """The lines one part of the turn needs, at depth 0."""
        _, lines = self.capture(make)
        return lines or ["pass"]

    def observe_clauses(self, b: int, spec) -> None:
        """`observe … when` guards and `against` values, read when a turn's first recognition is routed
        (as DialogueEnv._clauses): into gate[b, k] and against_v[b, k]."""
        for k, o in enumerate(spec.observes):
            if o.when is not None:
                self.emit(0, f"gate[{b}, {k}] = {self.when(o.when, {}, 0)}")
            if o.against is not None:
                self.place(0, o.against.span)
                if isinstance(o.against, I.FieldValue):
                    index = f"fl[{o.against.field}]"
                else:
                    dom, x = self.var_domain[o.against.name], f"xv[{self.scalar_vars[o.against.name]}]"
                    if isinstance(dom, D.RangeDomain):  # a number: its index in the range
                        index = f"int(round(({x} - {float(dom.low)!r}) / {float(dom.step)!r}))"
                    else:
                        assert isinstance(dom, D.EnumDomain)  # a scalar variable's (scalar_vars has no sequence)
                        index = f"{self.to_index_table(dom)}[int({x})]"
                states = self.table(list(o.against_states), np.int64, stem="X")
                self.emit(0, f"against_v[{b}, {k}] = {states}[{index}]")

    def when(self, ir, env: dict, depth: int) -> str:
        """A rule's condition, in a variable (its draws and belief checks come first)."""
        self.place(depth, ir.span)
        self.reads_belief = False
        code, t = self.expr(ir, env, depth)
        w = self.fresh("w")
        self.emit(depth, f"{w} = {self.truth(code, t)}")
        self.check_beliefs(depth)
        return w

    def add_reward(self, ir, depth: int, target: str = "reward") -> None:
        self.place(depth, ir.span)
        self.reads_belief = False
        self.emit(depth, f"{target} += {self.number(ir, depth)[0]}")
        self.check_beliefs(depth)

    def parts(self) -> dict[str, list[str]]:
        """Each marker of `template.DIALOGUE` and `template.RUN` and its lines."""
        p, n_sys, n_user = self.p, len(self.p.system_acts), len(self.p.user_acts)
        out = {}
        self.sim_values = []

        def on_start():
            for h in p.rules.on_start:  # the interpreter runs start rules' bodies (a `when` is not read)
                self.rule_at = h.span
                self.block(h.body, {}, 0)
                self.rule_at = None
            self.in_user = True
            self.block(p.user.on_start, {}, 0)
            self.in_user = False

        def becomes_init():
            for k, b in enumerate(p.reward.becomes):
                self.emit(0, f"held[{k}] = {self.when(b.condition, {}, 0)}")

        def system():
            if p.reward.turn is not None:
                self.add_reward(p.reward.turn, 0)
            self.reward_items("system", "act", 0)
            self.invocations(0)
            self.rule_dispatch(p.rules.on_system, n_sys, "act", 0)

        def respond():
            self.in_user = True
            self.rule_dispatch(p.user.notices, n_sys, "act", 0)
            self.emit(0, "sn[0] = 0")
            u = self.uniform(0, ENV_STREAM)
            self.emit(0, f"if {u} < {self.sim_value(float(p.user.coherence))}:")
            self.emit(1, "matched = False")

            def matched(depth):
                self.emit(depth, "matched = True")
                self.emit(depth, "break")
            for r in p.user.responses:
                self.emit(1, "if not matched:")
                self.rule_dispatch([r], n_sys, "act", 2, then=matched)
            self.emit(1, "if not matched:")
            self.block(p.user.otherwise, {}, 2)
            self.emit(0, "else:")
            k = self.integers(1, str(n_user), ENV_STREAM)
            self.emit(1, f"push(said, sn, {k})")
            self.in_user = False

        def user():
            self.reward_items("user", "u", 0)
            self.rule_dispatch(p.rules.on_user, n_user, "u", 0)

        def end_turn():
            for r in p.rules.on_turn:
                self.rule_at = r.span
                if r.when is None:
                    self.block(r.body, {}, 0)
                else:
                    self.emit(0, f"if {self.when(r.when, {}, 0)}:")
                    self.block(r.body, {}, 1)
                self.rule_at = None

        def becomes():
            if not p.reward.becomes:
                return
            paid = self.fresh("paid")
            self.emit(0, f"{paid} = 0.0")
            for k, b in enumerate(p.reward.becomes):
                now = self.when(b.condition, {}, 0)
                self.emit(0, f"if {now} and not held[{k}]:")
                self.add_reward(b.value, 1, paid)
                self.emit(0, f"held[{k}] = {now}")
            self.emit(0, f"reward += {paid}")

        def goal():
            if p.reward.goal is not None:
                self.add_reward(p.reward.goal, 0)

        def starts():
            for b, spec in enumerate(p.beliefs):
                self.observe_clauses(b, spec)
                if spec.start is None:
                    self.emit(0, f"starts[{b}] = 0")
                    continue
                self.place(0, spec.start.span)
                self.reads_belief = False
                self.emit(0, f"starts[{b}] = int({self.number(spec.start, 0)[0]})")
                self.check_beliefs(0)

        for name, make in (("ON_START", on_start), ("BECOMES_INIT", becomes_init), ("SYSTEM", system),
                           ("RESPOND", respond), ("USER", user), ("END_TURN", end_turn), ("BECOMES", becomes),
                           ("GOAL", goal), ("STARTS", starts)):
            out[name] = self.part(make)
        out["AGENT_UNIFORM"] = self.part(lambda: self.emit(0, f"explore_u = {self.uniform(0, AGENT_STREAM)}"))
        out["AGENT_INTEGERS"] = self.part(
            lambda: self.emit(0, f"explore_k = {self.integers(0, 'n_allowed', AGENT_STREAM)}"))
        out["PERCEIVE_UNIFORM"] = self.part(lambda: self.emit(0, f"perceive_u = {self.uniform(0, ENV_STREAM)}"))
        out["PERCEIVE_INTEGERS"] = self.part(
            lambda: self.emit(0, f"perceive_k = {self.integers(0, 'n_options', ENV_STREAM)}"))
        out["CONFIDENCE_UNIFORM"] = self.part(
            lambda: self.emit(0, f"confidence_u = {self.uniform(0, ENV_STREAM)}"))
        out.update(self.channel_parts())
        # last, so that a game's other parts (their names and places) are those of its twin without parameters
        out["PARAMS"], out["OUTCOMES"] = self.part(self.params), self.part(self.outcomes)
        out["BASELINE"] = self.part(self.baselines)
        out.update(self.hierarchy_parts(out["STARTS"]))
        return out

    # ------------------------------------------------------------ a game another invokes (docs/design/hierarchy.md)
    def params(self) -> None:
        """The parameters from P (an enumeration's value as its index in the domain, a number as itself, snapped
        into the range as an assignment would: Interpreter.var_writer)."""
        for i, name in enumerate(self.p.params):
            dom = self.var_domain[name]
            if isinstance(dom, D.EnumDomain):
                self.emit(0, f"xv[{self.scalar_vars[name]}] = {self.sym_table(dom)}[int(P[{i}])]")
            elif isinstance(dom, D.RangeDomain):
                self.emit(0, f"xv[{self.scalar_vars[name]}] = {self.range_values(dom)}[{self.snap(f'P[{i}]', dom)}]")
            else:
                raise Unsupported(f"the parameter {name} over {dom.name}")

    def outcomes(self) -> None:
        """The declared outcomes into outc, in declaration order, in the dialogue's final context: an
        enumeration's value as its index in the outcome's domain (-1 outside it), a number as itself."""
        for i, spec in enumerate(self.m.outcomes):
            self.place(0, spec.value.span)
            self.reads_belief = False
            code, t = self.expr(spec.value, {}, 0)
            self.check_beliefs(0)
            if isinstance(spec.domain, D.EnumDomain):
                if t != "sym":
                    raise Unsupported(f"the outcome {spec.name}: a {t} for {spec.domain.name}")
                self.emit(0, f"outc[{i}] = float({self.to_index_table(spec.domain)}[int({code})])")
            elif t in ("int", "float", "num"):
                self.emit(0, f"outc[{i}] = {code}")
            else:
                raise Unsupported(f"the outcome {spec.name}: a {t}")

    # ------------------------------------------------------------ a game that invokes others (§2.6, §5.1 K3)
    def hierarchy_parts(self, starts: list[str]) -> dict[str, list[str]]:
        """The markers of a game with sub-games: its children's contexts from CH, their traces' room, the
        invoking acts (arguments, the child's dialogue, its outcomes into the invoker's variables), the
        `observe … after` evidence, and the invocation's share of the agent's reward and of the total.
        A game without sub-games gets the plain lines (nothing changes for it)."""
        n = len(self.game.children)
        unpack = [f"E_{i}, W_{i}, C_{i}, A_{i}, S_{i}, O_{i}, P_{i}, outc_{i}, epc_{i}, se_{i} = CH[{i}]"
                  for i in range(n)]
        ends = [f"se_{i}[ep - o0] = S_{i}[10][0]" for i in range(n)]  # each child's trace at each session's end
        room = [f"room = room and S_{i}[10][0] + max_turns * {self._worst(i)} <= len(S_{i}[8])" for i in range(n)]
        pack = "cha = (" + "".join(f"A_{i}, " for i in range(n)) + ")"
        if not n:
            return {"CH_UNPACK": ["pass"], "CH_ROOM": ["pass"], "CH_PACK": ["cha = ()"], "CH_ENDS": ["pass"],
                    "INVOKE_INIT": ["pass"],
                    "AFTER": ["pass"], "AGENT_REWARD": ["agent_r = reward"], "TOTAL": ["pass"]}
        return {"CH_UNPACK": unpack, "CH_ROOM": room, "CH_PACK": [pack], "CH_ENDS": ends,
                "INVOKE_INIT": ["inv_disc = 0.0", "inv_total = 0.0"], "AFTER": self.part(lambda: self._afters(starts)),
                "AGENT_REWARD": ["agent_r = reward + inv_disc"], "TOTAL": ["total += inv_total"]}

    def baselines(self) -> None:
        """The act of baseline `scripted` (DialogueEnv.baseline): the first line whose guard holds (read only
        when no earlier line gave an act) and whose pattern matches an allowed act (the first such, in act
        order), else the first allowed act."""
        if not self.p.baselines:
            self.emit(0, "act = AL_ACTS[base]")
            return
        mask = self.table(np.asarray(self.game.mask, dtype=np.bool_), np.bool_, "M")
        for k, b in enumerate(self.p.baselines):
            self.emit(0, f"{'if' if k == 0 else 'elif'} scripted == {k}:")
            self.emit(1, "act = -1")
            depth = 1
            for acts, guard in b.lines:
                inner = depth
                if guard is not None:
                    self.emit(depth, f"if {self.when(guard, {}, depth)}:")
                    inner += 1
                for j, a in enumerate(acts):
                    self.emit(inner, f"{'if' if j == 0 else 'elif'} {mask}[form, {a}]:")
                    self.emit(inner + 1, f"act = {a}")
                if not acts:
                    self.emit(inner, "pass")
                self.emit(depth, "if act < 0:")
                depth += 1
            self.emit(depth, "act = AL_ACTS[base]")
        self.emit(0, "else:")
        self.emit(1, "act = AL_ACTS[base]")

    def _worst(self, child: int) -> int:
        """The most turns one invocation of this child may take (its largest `within`)."""
        return max([inv.limit for inv in self.p.invocations if inv is not None and inv.subgame == child] + [1])

    def invocations(self, depth: int) -> None:
        """§2.6 steps 2-4 for each invoking act, after its rewards and before its rules."""
        for act, inv in enumerate(self.p.invocations):
            if inv is None:
                continue
            i, child = inv.subgame, self.game.children[inv.subgame]
            self.emit(depth, f"if act == {act}:")
            d = depth + 1
            self.emit(d, f"P_{i}[:] = {self.table(param_values(child, {}))}")  # those not given: their defaults
            env = {name: (self.scalar(v), value_type(v)) for name, v in inv.binds}
            variables = {v.name: v for v in child.model.variables}
            for name, node in inv.args:  # in written order, in this game's context
                k = child.program.params.index(name)
                self.place(d, node.span)
                self.reads_belief = False
                code, t = self.expr(node, env, d)
                self.check_beliefs(d)
                dom = variables[name].domain
                if (t == "sym") != isinstance(dom, D.EnumDomain) or isinstance(t, Seq):
                    raise Unsupported(f"the argument {name} = a {t} for {dom.name}")
                if isinstance(dom, D.EnumDomain):
                    table = np.array([dom.values.index(s) if s in dom.values else -1 for s in self.symbols])
                    self.emit(d, f"P_{i}[{k}] = float({self.table(table, np.int64, 'X')}[int({code})])")
                else:
                    self.emit(d, f"P_{i}[{k}] = {code}")
            self.emit(d, "where[2] = -1")
            limited = ", ".join([str(inv.limit)] + [f"S_{i}[{j}]" for j in range(1, 12)])
            r = self.fresh("inv")
            self.emit(d, f"{r} = dialogues_{i}(epc_{i}[0], epc_{i}[0] + 1, E_{i}, W_{i}, C_{i}, A_{i}, ({limited}), "
                         f"arng, aub, aus, O_{i}, False, P_{i}, outc_{i}, True, gamma, ())")
            self.emit(d, f"epc_{i}[0] += 1")
            self.emit(d, f"A_{i} = {r}[1]")
            self.emit(d, f"inv_total = {r}[2]")
            self.emit(d, f"inv_disc = {r}[3]")
            self.emit(d, f"dur = 1 + {r}[5]")
            self._write_outcomes(d, i, child, r)
            self.emit(d, f"after_g = {i}")

    def _write_outcomes(self, d: int, i: int, child: CompiledGame, r: str) -> None:
        """G.turns, G.ended, then G's outcomes into this game's variables, as DialogueEnv.finish writes them."""
        name = self.m.subgames[i].name
        self._store(d, f"{name}.turns", f"float({r}[4])")
        ended = self.var_domain[f"{name}.ended"]
        assert isinstance(ended, D.EnumDomain)
        self.emit(d, f"xv[{self.scalar_vars[f'{name}.ended']}] = {self.sym_id('goal')!r} if {r}[6] else "
                     f"{self.sym_id('limit')!r}")
        for j, spec in enumerate(child.model.outcomes):
            self._store(d, f"{name}.{spec.name}", f"outc_{i}[{j}]")

    def _store(self, d: int, var: str, code: str) -> None:
        """A sub-game's result into variable `var`: an enumeration's from its index, a number snapped."""
        dom, j = self.var_domain[var], self.scalar_vars[var]
        if isinstance(dom, D.EnumDomain):
            self.emit(d, f"if {code} < 0:")
            self.fail(d + 1, f"{var}: the sub-game's value is not a value of {dom.name}")
            self.emit(d, f"xv[{j}] = {self.sym_table(dom)}[int({code})]")
        elif isinstance(dom, D.RangeDomain):
            self.emit(d, f"xv[{j}] = {self.range_values(dom)}[{self.snap(code, dom)}]")
        else:
            raise Unsupported(f"the sub-game's result {var} over {dom.name}")

    def _afters(self, starts: list[str]) -> None:
        """`observe … after G`, after the false alarms: per belief, then per line, EXPR's state on NODE with
        confidence 1, a recognition of the source G (its slot counter after the channels')."""
        n_ch = len(self.p.channels)
        for g in range(len(self.game.children)):
            lines = [(b, spec, a) for b, spec in enumerate(self.p.beliefs) for a in spec.afters if a.subgame == g]
            if not lines:
                continue
            self.emit(0, f"if after_g == {g} and after_on[{g}]:")
            for b, spec, a in lines:
                node = [x.name for x in spec.nodes].index(a.node)
                self.place(1, a.value.span)
                self.reads_belief = False
                code, _ = self.expr(a.value, {}, 1)
                self.check_beliefs(1)
                table = np.array([a.states[a.values.index(s)] if s in a.values else -1 for s in self.symbols])
                st = self.fresh("st")
                self.emit(1, f"{st} = {self.table(table, np.int64, 'X')}[int({code})]")
                self.emit(1, "if not started:")
                self.emit(2, "conf = 1.0")
                self.lines.extend("        " + x if x else x for x in starts)
                self.emit(2, "counters[:, :] = 0")
                self.emit(2, "started = True")
                self.emit(1, f"slot = starts[{b}] + counters[{b}, {n_ch + g}]")
                self.emit(1, f"counters[{b}, {n_ch + g}] += 1")
                self.emit(1, f"if 0 <= slot < SLOTS[{b}]:")
                self.emit(2, "if n_pend >= pend.shape[0]:")
                self.emit(3, 'raise GameRuntimeError("more than 65,536 recognitions for beliefs in one turn")')
                for k, v in enumerate((str(b), str(node), "slot", st, "0")):
                    self.emit(2, f"pend[n_pend, {k}] = {v}")
                self.emit(2, "pconf[n_pend] = 1.0")
                self.emit(2, "n_pend += 1")

    # ------------------------------------------------------------ channels closer to real recognisers
    def channel_parts(self) -> dict[str, list[str]]:
        """The markers of a recognition that is not plain and of a false alarm: the channels' rates that are
        expressions (`miss_p`, `err_p`, `fa`) and the confidence pair whose `when` holds (`pair`), each by
        channel, read where DialogueEnv._recognise and _alarm read them; and their draws."""
        chans = self.p.channels
        _, conditional = pair_ids(self.p)

        def by_channel(make):
            def emit():
                first = True
                for ci, ch in enumerate(chans):
                    lines = self.part(lambda ch=ch, ci=ci: make(ch, ci))
                    if lines == ["pass"]:
                        continue
                    self.emit(0, f"{'if' if first else 'elif'} ci == {ci}:")
                    self.lines.extend("    " + x for x in lines)
                    first = False
            return self.part(emit)

        def rate(node, what, ch, target):
            if node is not None:
                self.rate(node, what, ch.name, target)

        def pair(ch, ci):
            depth = 0
            for c, pid in zip(ch.confidences, conditional[ci]):
                self.emit(depth, f"if {self.when(c.when, {}, depth)}:")
                self.emit(depth + 1, f"pair = {pid}")
                self.emit(depth, "else:")
                depth += 1
            if ch.confidences:
                self.emit(depth, "pass")

        return {
            "CHANNEL_MISS": by_channel(lambda ch, ci: rate(ch.miss_expr, "miss rate", ch, "miss_p")),
            "CHANNEL_ERROR": by_channel(lambda ch, ci: rate(ch.error_expr, "error rate", ch, "err_p")),
            "CHANNEL_PAIR": by_channel(pair),
            "ALARM_RATE": by_channel(lambda ch, ci: rate(ch.false_alarm_expr, "false alarm rate", ch, "fa")),
            "ALARM_PAIR": by_channel(pair),
            "MISS_UNIFORM": self.part(lambda: self.emit(0, f"miss_u = {self.uniform(0, ENV_STREAM)}")),
            "ALARM_UNIFORM": self.part(lambda: self.emit(0, f"alarm_u = {self.uniform(0, ENV_STREAM)}")),
            "ALARM_INTEGERS": self.part(lambda: self.emit(0, f"alarm_k = {self.integers(0, 'n_fa', ENV_STREAM)}")),
        }

    def rate(self, node, what: str, channel: str, target: str) -> None:
        """`target = node`, refused outside [0, 1] with the interpreter's message (interpreter.rate_error)."""
        self.place(0, node.span)
        self.reads_belief = False
        code, t = self.expr(node, {}, 0)
        if t not in NUMS or t == "bool":
            raise Unsupported(f"a channel's {what} that is a {t}")
        v = self.fresh("r")
        self.emit(0, f"{v} = {code}")
        self.check_beliefs(0)
        self.emit(0, f"if not (0.0 <= {v} <= 1.0):")
        self.fail(1, RATE.format(what=what, channel=channel), [(v, "magnitude")])
        self.emit(0, f"{target} = {v}")


def fill(template: str, parts: dict[str, list[str]]) -> str:
    """The template with each `#@NAME` line replaced by its part, indented to the marker."""
    out: list[str] = []
    for line in template.split("\n"):
        stripped = line.strip()
        if stripped.startswith("#@"):
            indent = line[:len(line) - len(line.lstrip())]
            out.extend(indent + x if x else x for x in parts[stripped[2:]])
        else:
            out.append(line)
    return "\n".join(out)


def _symbol(node: I.Sym | I.Const) -> Any:
    """The value a constant or an enumeration value stands for."""
    return node.name if isinstance(node, I.Sym) else node.value
