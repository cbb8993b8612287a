"""The interpreter: a game's lowered program as Python closures, built once per game.

`Interpreter.of(game)` compiles `game.program` (rdsl.compiler.program) with
`evaluate.Compiler` the first time a game is run and hands the same object to every
`DialogueEnv` of that game after: it holds tables and closures only, never the state of
a dialogue, so environments are cheap to make and many may share it (threads included:
its one cache, the form index, holds pure results).
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Callable
from typing import Any

from rdsl.compiler.game import CompiledGame
from rdsl.compiler.networks import CompiledNetwork, belief_network
from rdsl.compiler.program import PERFECT, Handler, Program, reads_user_variables
from rdsl.runtime.evaluate import Compiler, GameRuntimeError, _constant, _writer, located, magnitude
from rdsl.semantics.domains import EnumDomain, RangeDomain
from rdsl.semantics.ir import FieldValue

_BUILT: dict[int, Interpreter] = {}
_LOCK = threading.Lock()


class Interpreter:
    """Closures for every rule, response, reward and belief start of one program, and the tables
    that route recognitions and find the current form."""

    @classmethod
    def of(cls, game: CompiledGame) -> Interpreter:
        key = id(game)
        with _LOCK:
            built = _BUILT.get(key)
            if built is None or built.game() is not game:
                built = _BUILT[key] = cls(game)
                weakref.finalize(game, _BUILT.pop, key, None)
        return built

    def __init__(self, game: CompiledGame):
        self.game = weakref.ref(game)
        p: Program = game.program
        self.program = p
        c = self._compiler = Compiler(p)
        n_sys, n_user = len(p.system_acts), len(p.user_acts)
        self.on_system = self._by_act(p.rules.on_system, n_sys)
        self.on_user = self._by_act(p.rules.on_user, n_user)
        self.on_turn = [self._handler(h)[1:] for h in p.rules.on_turn]
        self.on_start = [self._handler(h)[2] for h in p.rules.on_start]
        self.responses = self._by_act(p.user.responses, n_sys)
        self.notices = self._by_act(p.user.notices, n_sys)
        self.otherwise = c.block(p.user.otherwise)
        self.user_start = c.block(p.user.on_start)
        r = p.reward
        self.turn_reward = self._expr(r.turn)
        self.goal_reward = self._expr(r.goal)
        self.becomes = [(self._expr(b.condition), self._expr(b.value)) for b in r.becomes]
        self.system_rewards: list[list] = [[] for _ in range(n_sys)]
        self.user_rewards: list[list] = [[] for _ in range(n_user)]
        for item in r.acts:
            f = self._expr(item.value)
            for a in item.acts:
                (self.system_rewards if item.side == "system" else self.user_rewards)[a].append(f)
        self.belief_starts = [self._expr(b.start) for b in p.beliefs]
        # per belief, per observe: (guard or None, `against` value -> node state index, or None)
        self.observe_clauses = [[(self._expr(o.when), self._against(o)) for o in b.observes] for b in p.beliefs]
        self.clauses_matter = any(w is not None or a is not None for row in self.observe_clauses for w, a in row)
        self.reward_reads_user = reads_user_variables(p)
        self.networks = [CompiledNetwork.from_spec(belief_network(b)) for b in p.beliefs]
        self.carriers: list[list[int]] = [[] for _ in p.user_acts]
        for ci, ch in enumerate(p.channels):
            for u in ch.carries:
                self.carriers[u].append(ci)
        self.channel_rates = [self._rates(ch) for ch in p.channels]
        self.mask_rows = game.mask.tolist()  # indexed once per turn: lists beat numpy there
        self._index_forms()
        self._plans: dict[tuple[frozenset[int], bool], list] = {}
        self._hierarchy(game)

    # ------------------------------------------------------------ sub-games (docs/design/hierarchy.md)
    def _hierarchy(self, game: CompiledGame) -> None:
        """What a game of a hierarchy runs beside its turns: its parameters' writers, its outcomes, per system
        act its invocation (or None), and per sub-game the `observe … after` evidence its end brings."""
        p = self.program
        params = set(p.params)
        self.param_writers = {v.name: self.var_writer(v.name) for v in p.variables if v.name in params}
        self.outcome_fns = [(name, self._expr(node)) for name, node in p.outcomes]
        self.invocations: list[tuple[int, list, dict, int] | None] = [None] * len(p.system_acts)
        for act, inv in enumerate(p.invocations):
            if inv is not None:
                self.invocations[act] = (inv.subgame, [(name, self._expr(v)) for name, v in inv.args],
                                         dict(inv.binds), inv.limit)
        self.invoking = frozenset(a for a, inv in enumerate(self.invocations) if inv is not None)
        self.subgame_names = [g.name for g in game.model.subgames]
        self.afters: list[list[tuple[int, str, Any, dict]]] = [[] for _ in self.subgame_names]
        for b, spec in enumerate(p.beliefs):
            for after in spec.afters:
                self.afters[after.subgame].append((b, after.node, self._expr(after.value),
                                                   dict(zip(after.values, after.states))))
        # per baseline: its lines, (the acts its pattern matches in act order, guard or None)
        self.baselines = [(b.name, [(acts, self._expr(when)) for acts, when in b.lines]) for b in p.baselines]

    def var_writer(self, name: str) -> Callable[[Any], Any]:
        """A variable's value as an assignment stores it (a number snapped into its range), or a GameRuntimeError."""
        dom = self._compiler.var_domains[name]
        write = _writer(dom, name)
        if isinstance(dom, RangeDomain):
            return lambda v: dom.value(write(v))

        def store(v):
            write(v)
            return v
        return store

    def _against(self, o) -> tuple | None:
        """`observe … against X`: X's expression, and its value's index among the node's states."""
        if o.against is None:
            return None
        fields, variables = self.program.fields, {v.name: v for v in self.program.variables}
        dom = fields[o.against.field].domain if isinstance(o.against, FieldValue) else variables[o.against.name].domain
        if isinstance(dom, RangeDomain):  # a number: its index in the range, as assignments check it
            return self._expr(o.against), _ByIndex(dom, o.against_states)
        assert isinstance(dom, EnumDomain), dom  # the checker allows `against` over enumerations and ranges
        return self._expr(o.against), dict(zip(dom.values, o.against_states))

    def _expr(self, node, rule=None):
        """A guard, reward or belief start: an expression that is a place of its own for errors."""
        if node is None:
            return None
        f = self._compiler.expr(node)
        return f if _constant(f) is not None else located(f, node.span, rule)  # a constant cannot fail

    def _handler(self, h: Handler) -> tuple[Any, Any, Any]:
        """(the handler, its guard, its body), its statements naming the rule on errors."""
        c = self._compiler
        c.rule = h.span
        try:
            return h, self._expr(h.when, h.span), c.block(h.body)
        finally:
            c.rule = None

    def _by_act(self, handlers: tuple[Handler, ...], n_acts: int) -> list[list[tuple[dict, Any, Any]]]:
        """Per act, what answers it in order: (bindings, guard, body). A handler's closures are built
        once and shared by its acts; the bindings are dicts the bodies read (never write: `for` binds
        in a copy)."""
        table: list[list] = [[] for _ in range(n_acts)]
        for h in handlers:
            _, when, body = self._handler(h)
            for act, binds in zip(h.acts, h.binds):
                table[act].append((dict(binds), when, body))
        return table

    # ------------------------------------------------------------ channels
    def _rate(self, node, what: str, channel: str):
        """A channel's rate that is an expression: its closure, which refuses a value outside [0, 1]."""
        if node is None:
            return None
        f = self._compiler.expr(node)

        def rate(ctx):
            v = f(ctx)
            if v.__class__ in (int, float) and 0.0 <= v <= 1.0:
                return v
            raise rate_error(what, channel, v)
        return located(rate, node.span, None)

    def _rates(self, ch) -> tuple:
        """A channel's expressions: (miss, error, false alarm) closures or None, and [(when, Confidence)]."""
        return (self._rate(ch.miss_expr, "miss rate", ch.name), self._rate(ch.error_expr, "error rate", ch.name),
                self._rate(ch.false_alarm_expr, "false alarm rate", ch.name),
                [(self._expr(c.when), c) for c in ch.confidences])

    def plans(self, channels: frozenset[int], noise: bool, routes: list[dict]) -> list:
        """Per user act, what each channel that carries it does: (channel, error, confusions, right, wrong,
        beliefs, more), where beliefs pairs each belief the recognition may concern with its routes, and more
        is None for a plain recognition (`Channel.plain`), else (miss, miss closure, error closure, the act's
        confusion row, [(guard, Confidence)])."""
        key = (channels, noise)
        hit = self._plans.get(key)
        if hit is not None:
            return hit
        out = []
        for u, carriers in enumerate(self.carriers):
            row = []
            for ci in carriers:
                ch = self.program.channels[ci]
                right, wrong, error = (ch.right, ch.wrong, ch.error) if noise else (PERFECT, PERFECT, 0.0)
                more = None
                if noise and not ch.plain(u):
                    miss_fn, error_fn, _, confidences = self.channel_rates[ci]
                    more = (ch.miss, miss_fn, error_fn, ch.rows[u] if ch.rows else (), confidences)
                errs = error > 0 or (more is not None and more[2] is not None)
                options = list(ch.confusions[u]) if errs else []
                heard = {u, *options, *(t for t, _ in (more[3] if more is not None else ()))}
                beliefs = [(b, r[ci]) for b, r in enumerate(routes) if ci in r and heard & r[ci].keys()]
                row.append((ci, error, options, right, wrong, beliefs, more))
            out.append(row)
        self._plans[key] = out
        return out

    def alarms(self, channels: frozenset[int], noise: bool, routes: list[dict]) -> list:
        """The channels that may hear a spurious act, in order: (channel, rate, rate closure, acts, wrong,
        beliefs, [(guard, Confidence)]); none without noise."""
        out = []
        for ci, ch in enumerate(self.program.channels):
            if not (noise and ch.alarms):
                continue
            beliefs = [(b, r[ci]) for b, r in enumerate(routes) if ci in r and set(ch.false_alarms) & r[ci].keys()]
            _, _, rate_fn, confidences = self.channel_rates[ci]
            out.append((ci, ch.false_alarm, rate_fn, list(ch.false_alarms), ch.wrong, beliefs, confidences))
        return out

    # ------------------------------------------------------------ forms
    def _index_forms(self) -> None:
        """The most specific form depends only on the constrained fields: cached by their values."""
        forms = self.program.forms
        self.constrained = forms.constrained
        pick: Callable[[Any], Any] = _no_fields
        if self.constrained:
            from operator import itemgetter

            pick = itemgetter(*self.constrained)
        # one constrained field: itemgetter gives the value itself, so the key makes it a 1-tuple
        self.key: Callable[[Any], tuple] = (lambda fields: (pick(fields),)) if len(self.constrained) == 1 else pick
        self.form_terms = [[[(f, frozenset(v)) for f, v in term] for term in terms] for terms in forms.terms]
        self.radix = list(zip(forms.offsets, forms.weights))
        self.form_cache: dict[tuple[int, ...], tuple] = {}  # key -> (form, offset, weights, goal holds)

    def holds(self, form: int, fields) -> bool:
        return any(all(fields[f] in allowed for f, allowed in term) for term in self.form_terms[form])


def _no_fields(fields) -> tuple:
    """The form cache's key when no field is constrained: one key for every state."""
    return ()


class _ByIndex:
    """`against` over a range: a value -> its node state, through the value's index in the range."""

    __slots__ = ("domain", "states")

    def __init__(self, domain: RangeDomain, states: tuple[int, ...]):
        self.domain, self.states = domain, states

    def __getitem__(self, value) -> int:
        return self.states[self.domain.index(value)]


def rate_error(what: str, channel: str, v) -> GameRuntimeError:
    """A channel's rate outside [0, 1] at run time (or not a number)."""
    if v.__class__ not in (int, float):
        return GameRuntimeError(f"the {what} of channel '{channel}' is {v!r}, not a number")
    return GameRuntimeError(f"the {what} {magnitude(v)} of channel '{channel}' must lie in [0, 1]")
