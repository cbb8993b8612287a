"""Semantic checks: from the AST of a program to a checked `Model`, or diagnostics.

Declarations are gathered first, so a name may be used before the line that
defines it; every problem found is reported, not only the first.
"""

from __future__ import annotations

from dataclasses import replace
from itertools import product
from typing import Any

from rdsl.diagnostics import Diagnostic, RdslError, suggest
from rdsl.semantics import domains as D
from rdsl.semantics import ir as I
from rdsl.semantics import work
from rdsl.semantics.beliefs import lower_observe_clauses
from rdsl.semantics.expressions import KIND_WORDS, Scope, StmtChecker, show_value
from rdsl.semantics.model import (
    Act, BeliefSpec, ChannelSpec, Field, Form, Model, Predicate,
    RewardSpec, Rule, Table, UserSpec, Variable,
)
from rdsl.semantics.references import check_references
from rdsl.semantics.tables import check_table
from rdsl.semantics.templates import check_template, template_names
from rdsl.syntax import ast as A
from rdsl.syntax.parser import Program

MAX_DNF_TERMS = 4096
MAX_ACT_EXPANSION = 1000
LEARNING_SETTINGS = {
    "dialogues": (1, 10**8), "max_turns": (1, 10**6), "alpha": (0.0, 1.0), "gamma": (0.0, 1.0),
    "epsilon": (0.0, 1.0), "seed": (0, 2**63 - 1),
}
SCHEDULED_SETTINGS = ("alpha", "epsilon")
DISTRIBUTIONS = {"Beta": 2, "Uniform": 2, "Fixed": 1}


class Checker:
    def __init__(self, program: Program):
        self.program = program
        self.diags: list[Diagnostic] = []
        self.domains: dict[str, D.Domain] = {}
        self.fields: list[Field] = []
        self.predicates: dict[str, Predicate] = {}
        self.pred_spans: dict[str, A.Span] = {}
        self.forms: dict[str, Form] = {}
        self.consts: dict[str, Any] = {}
        self.tables: dict[str, Table | None] = {}
        self.variables: dict[str, Variable] = {}
        self.acts: dict[str, list[Act]] = {"system": [], "user": []}
        self.act_spans: dict[str, list[A.Span]] = {"system": [], "user": []}
        self.channels: list[ChannelSpec] = []
        self.belief_names: list[str] = []
        self._belief_starts: dict[str, A.Expr | None] = {}
        self.observe_clauses: list = []  # (belief, observe index, Observe, node states): guards lowered later

    # ------------------------------------------------------------ reporting
    def error(self, span: A.Span, message: str, hint: str | None = None, code: str = "") -> None:
        self.diags.append(Diagnostic("error", message, span, hint, code))

    def warning(self, span: A.Span, message: str, hint: str | None = None, code: str = "") -> None:
        self.diags.append(Diagnostic("warning", message, span, hint, code))

    def _items(self, kind):
        return [i for i in self.program.items if isinstance(i, kind)]

    def _unique(self, kind_name: str, seen: dict[str, A.Span], name: str, span: A.Span) -> bool:
        if name in seen:
            first = seen[name]
            self.error(span, f"duplicate {kind_name} '{name}'", f"first defined at {first}", code="duplicate")
            return False
        seen[name] = span
        return True

    # ------------------------------------------------------------ the passes
    def run(self) -> Model:
        games = self._items(A.GameDecl)
        for g in games[1:]:
            self.error(g.span, "a second 'game' declaration", f"the game is already named at {games[0].span}", code="duplicate")
        name = games[0].name if games else _stem(self.program.path)
        title = (games[0].title if games else None) or name

        self._domains()
        self._predicates()
        self._consts_and_vars()
        self._acts()
        form_list = self._forms()
        goal, goal_span = self._goal(form_list)
        allowed = self._allow(form_list)
        channels = self._channels()
        beliefs = self._beliefs()
        scope = self._scope()
        self._hidden_values(scope)
        stmts = StmtChecker(self, scope)
        beliefs = tuple(
            replace(b, start=stmts.expr(self._belief_starts[b.name], set())) if self._belief_starts.get(b.name) else b
            for b in beliefs
        )
        beliefs = lower_observe_clauses(self, stmts, beliefs)
        rules = self._rules(stmts)
        self._robot_side(rules, beliefs)
        user = self._user(stmts)
        reward = self._reward(stmts)
        learning = self._learning()
        self._templates()
        references = check_references(self)  # rdsl.semantics.references: published figures, never learned
        if any(d.is_error for d in self.diags):
            raise RdslError(self.diags)
        return Model(
            name=name, title=title, domains=tuple(self.domains.values()), fields=tuple(self.fields),
            predicates=tuple(self.predicates.values()), forms=tuple(form_list), goal=goal,
            system_acts=tuple(self.acts["system"]), user_acts=tuple(self.acts["user"]), allowed=allowed,
            consts=tuple(self.consts.items()), variables=tuple(self.variables.values()), rules=rules,
            user=user, channels=channels, beliefs=beliefs, reward=reward, learning=learning,
            act_spans=tuple(self.act_spans["system"]), goal_span=goal_span, references=references,
        )

    # -- domains
    def _domains(self) -> None:
        decls: dict[str, A.DomainDecl] = {}
        seen: dict[str, A.Span] = {}
        for d in self._items(A.DomainDecl):
            if self._unique("domain", seen, d.name, d.span):
                decls[d.name] = d
        resolving: list[str] = []
        failed: set[str] = set()  # already reported: report each mistake once

        def resolve_named(name: str, span: A.Span) -> D.Domain | None:
            if name in self.domains:
                return self.domains[name]
            if name not in decls:
                self.error(span, f"unknown domain '{name}'", suggest(name, list(decls)), code="unknown-domain")
                return None
            if name in failed:
                return None
            if name in resolving:
                cycle = " -> ".join(resolving[resolving.index(name):] + [name])
                self.error(decls[name].span, f"domain '{name}' is defined in terms of itself: {cycle}", code="cycle")
                failed.update(resolving[resolving.index(name):])
                return None
            resolving.append(name)
            dom = self.domain(decls[name].domain, name, resolve_named)
            resolving.pop()
            if dom is not None:
                self.domains[name] = dom
            else:
                failed.add(name)
            return dom

        self._resolve_named = resolve_named
        for name, d in decls.items():
            resolve_named(name, d.span)

    def domain(self, expr: A.DomainExpr, name: str, resolve=None) -> D.Domain | None:
        resolve = resolve or self._resolve_named
        if isinstance(expr, A.DomainRef):
            dom = resolve(expr.name, expr.span)
            return dom
        if isinstance(expr, A.EnumDomain):
            seen: set[str] = set()
            for v in expr.values:
                if v in seen:
                    self.error(expr.span, f"value '{v}' appears twice in the domain", code="duplicate")
                seen.add(v)
            if len(expr.values) > D.MAX_ENUM_VALUES:
                self.error(expr.span, f"an enumeration of {len(expr.values)} values exceeds the limit of {D.MAX_ENUM_VALUES}", code="limit")
                return None
            return D.EnumDomain(name, tuple(dict.fromkeys(expr.values)))
        if isinstance(expr, A.RangeDomain):
            step = expr.step if expr.step is not None else 1
            if step <= 0:
                self.error(expr.span, "a range's step must be positive", code="range")
                return None
            if expr.high < expr.low:
                self.error(expr.span, f"an empty range: {expr.low} is above {expr.high}", code="range")
                return None
            try:
                k = (expr.high - expr.low) / step
                whole = abs(k - round(k)) <= 1e-9
            except (OverflowError, ValueError):  # bounds beyond a float
                self.error(expr.span, f"the range {expr.low} .. {expr.high} is too large", code="limit")
                return None
            if not whole:
                self.error(expr.span, f"the step {step} does not divide {expr.low} .. {expr.high}", code="range")
                return None
            if k + 1 > D.MAX_ENUM_VALUES * 100:
                self.error(expr.span, f"a range of {int(k) + 1} values exceeds the limit of {D.MAX_ENUM_VALUES * 100}", code="limit")
                return None
            return D.RangeDomain(name, expr.low, expr.high, step)
        if isinstance(expr, A.SeqDomain):
            element = self.domain(expr.element, f"{name}.element", resolve)
            if element is None:
                return None
            if isinstance(element, D.SeqDomain):
                self.error(expr.span, "a sequence of sequences is not supported", code="domain")
                return None
            if expr.min_length > expr.max_length:
                self.error(expr.span, f"sequence lengths {expr.min_length}..{expr.max_length} are empty", code="range")
                return None
            if expr.max_length > 64 or element.size ** expr.max_length > D.MAX_DOMAIN_SIZE:
                self.error(expr.span, f"sequences of up to {expr.max_length} over {element.size} values exceed the domain limit of {D.MAX_DOMAIN_SIZE:.0e}", code="limit")
                return None
            return D.SeqDomain(name, element, expr.min_length, expr.max_length)
        raise AssertionError(expr)

    # -- predicates
    def _predicates(self) -> None:
        seen: dict[str, A.Span] = {}
        for p in self._items(A.PredicateDecl):
            if not self._unique("predicate", seen, p.name, p.span):
                continue
            idx, names = [], set()
            for f in p.fields:
                if f.name in names:
                    self.error(f.span, f"duplicate field '{f.name}' of predicate '{p.name}'", code="duplicate")
                    continue
                names.add(f.name)
                label = p.name if p.single else f"{p.name}.{f.name}"
                dom = self.domain(f.domain, label if not isinstance(f.domain, A.DomainRef) else f.domain.name)
                if dom is None:
                    continue
                idx.append(len(self.fields))
                self.fields.append(Field(p.name, f.name, dom))
            self.predicates[p.name] = Predicate(p.name, tuple(idx), p.single)
            self.pred_spans[p.name] = p.span

    # -- constants and variables
    def _consts_and_vars(self) -> None:
        from rdsl.semantics.expressions import eval_const

        seen: dict[str, A.Span] = {}
        failed: set[str] = set()  # constants already reported: what is made of them is not reported again
        for c in self._items(A.ConstDecl):
            if self._unique("name", seen, c.name, c.span):
                try:
                    self.consts[c.name] = eval_const(c.value, self.consts)
                except ValueError as e:
                    failed.add(c.name)
                    used = {n.id for n in _walk_ast(c.value) if isinstance(n, A.Name)}
                    if not used & failed:
                        self.error(c.value.span, str(e), code="const")
        for t in self._items(A.TableDecl):
            if self._unique("name", seen, t.name, t.span):
                # a table with an error is kept as None, so its uses give no second diagnostic
                self.tables[t.name] = check_table(self, t)
        for v, owner in self._variable_decls():
            if not self._unique("name", seen, v.name, v.span):
                continue
            if v.name in self.predicates:
                self.error(v.span, f"'{v.name}' is already a predicate", code="duplicate")
                continue
            dom = self.domain(v.domain, v.name if not isinstance(v.domain, A.DomainRef) else v.domain.name)
            if dom is None:
                continue
            if v.init is None:  # `var x: D` starts at D's first value, as a predicate field does
                self.variables[v.name] = Variable(v.name, dom, dom.value(0), owner)
                continue
            try:
                init = eval_const(v.init, self.consts)
            except ValueError as e:
                self.error(v.init.span, str(e), code="const")
                continue
            if isinstance(init, list):
                init = tuple(init)
            if not dom.contains(init):
                self.error(v.init.span, f"the initial value {show_value(init)} is outside the domain of '{v.name}'", code="out-of-domain")
                continue
            self.variables[v.name] = Variable(v.name, dom, init, owner)

    def _variable_decls(self) -> list[tuple[A.VarDecl, str]]:
        """The game's variables, then those the user model declares (only the simulated user knows them)."""
        models = self._items(A.UserModel)
        return [(v, "game") for v in self._items(A.VarDecl)] + [(v, "user") for v in (models[0].variables if models else ())]

    # -- acts
    def _acts(self) -> None:
        labels: dict[tuple[str, str], A.Span] = {}
        for a in self._items(A.ActDecl):
            choices: list[list[tuple[Any, str | None]]] = []
            ok = True
            for p in a.params:
                if isinstance(p, A.ParamConst):
                    choices.append([(p.value, None)])
                else:
                    dom = self._resolve_named(p.domain.name, p.domain.span)
                    if dom is None:
                        ok = False
                        continue
                    if dom.size > MAX_ACT_EXPANSION:
                        self.error(p.span, f"'{p.domain.name}' has {dom.size} values; an act expands to at most {MAX_ACT_EXPANSION}", code="limit")
                        ok = False
                        continue
                    choices.append([(v, p.name) for v in D.iter_values(dom)])
            if not ok:
                continue
            for combo in product(*choices):
                act = Act(a.side, a.name, tuple(v for v, _ in combo), tuple(n for _, n in combo), a.template)
                key = (a.side, act.label)
                if key in labels:
                    self.error(a.span, f"duplicate {a.side} act '{act.label}'", f"first defined at {labels[key]}", code="duplicate")
                    continue
                labels[key] = a.span
                self.acts[a.side].append(act)
                self.act_spans[a.side].append(a.span)

    def match_acts(self, side: str, pattern: A.ActPattern, binding: bool) -> tuple[list[int], list[tuple[tuple[str, Any], ...]]]:
        """Indices of the acts a pattern matches and, for each, the values its variables bind."""
        acts = self.acts[side]
        if pattern.name == A.ANY_ACT:
            if not acts:
                self.error(pattern.span, f"'_' matches every {side} act, and the game declares none", code="unknown-act")
            return list(range(len(acts))), [() for _ in acts]
        same_name = [i for i, a in enumerate(acts) if a.name == pattern.name]
        if not same_name:
            names = sorted({a.label for a in acts} | {a.name for a in acts})
            self.error(pattern.span, f"unknown {side} act '{pattern.name}'", suggest(pattern.name, names), code="unknown-act")
            return [], []
        constants = {v for i in same_name for v in acts[i].args}
        matched, binds = [], []
        for i in same_name:
            act = acts[i]
            if len(act.args) != len(pattern.args):
                continue
            env: list[tuple[str, Any]] = []
            ok = True
            for arg, value in zip(pattern.args, act.args):
                if isinstance(arg, A.PatName):
                    if arg.name in constants or not binding:
                        ok = ok and arg.name == str(value)
                    else:
                        env.append((arg.name, value))
                elif isinstance(arg, (A.PatAny, A.PatTyped)):
                    if arg.domain is not None:
                        dom = self._resolve_named(arg.domain.name, arg.domain.span)
                        ok = ok and dom is not None and dom.contains(value)
                    if isinstance(arg, A.PatTyped):
                        env.append((arg.name, value))
            if ok:
                matched.append(i)
                binds.append(tuple(env))
        if not matched:
            labels = [acts[i].label for i in same_name]
            self.error(pattern.span, f"no {side} act matches '{_pattern_text(pattern)}'", suggest(_pattern_text(pattern), labels) or f"the {side} acts named {pattern.name} are {', '.join(labels)}", code="unknown-act")
        return matched, binds

    # -- forms
    def _forms(self) -> list[Form]:
        decls: dict[str, A.FormDecl] = {}
        seen: dict[str, A.Span] = {}
        for f in self._items(A.FormDecl):
            if f.name in self.predicates:
                self.error(f.span, f"'{f.name}' is already a predicate", code="duplicate")
                continue
            if self._unique("form", seen, f.name, f.span):
                decls[f.name] = f
        done: dict[str, tuple[list, set[int]] | None] = {}
        stack: list[str] = []

        def lower(formula: A.Formula) -> tuple[list, set[int]] | None:
            if isinstance(formula, A.Literal):
                return self._literal(formula)
            if isinstance(formula, A.FormRef):
                if formula.name not in decls:
                    hint = suggest(formula.name, list(decls) + list(self.predicates))
                    if formula.name in self.predicates:
                        hint = f"a predicate needs its value: {formula.name}(…)"
                    self.error(formula.span, f"unknown form '{formula.name}'", hint, code="unknown-form")
                    return None
                return form(formula.name, formula.span)
            parts = [lower(p) for p in formula.parts]
            if any(p is None for p in parts):
                return None
            bound = set().union(*(b for _, b in parts))
            if isinstance(formula, A.Or):
                terms = [t for ts, _ in parts for t in ts]
            else:
                terms = [{}]
                for ts, _ in parts:
                    terms = [m for a in terms for b in ts if (m := _meet(a, b)) is not None]
                    if len(terms) > MAX_DNF_TERMS:
                        self.error(formula.span, f"the formula expands to more than {MAX_DNF_TERMS} alternatives", code="limit")
                        return None
            return _dedupe(terms), bound

        def form(name: str, span: A.Span):
            if name in done:
                return done[name]
            if name in stack:
                cycle = " -> ".join(stack[stack.index(name):] + [name])
                self.error(span, f"cyclic form reference: {cycle}", code="cycle")
                done[name] = None
                return None
            stack.append(name)
            result = lower(decls[name].formula)
            stack.pop()
            done[name] = result
            return result

        out: list[Form] = []
        for name, decl in decls.items():
            result = form(name, decl.span)
            if result is None:
                continue
            terms, bound = result
            if not terms:
                self.error(decl.span, f"form '{name}' can never hold: its conditions contradict each other", code="unsatisfiable")
                continue
            canon = tuple(tuple(sorted((f, tuple(sorted(v))) for f, v in t.items())) for t in terms)
            out.append(Form(name, canon, tuple(sorted(bound)), decl.span))
        self.forms = {f.name: f for f in out}
        return out

    def _literal(self, lit: A.Literal) -> tuple[list, set[int]] | None:
        pred = self.predicates.get(lit.predicate)
        if pred is None:
            hint = suggest(lit.predicate, list(self.predicates))
            self.error(lit.span, f"unknown predicate '{lit.predicate}'", hint, code="unknown-predicate")
            return None
        if len(lit.args) > len(pred.fields):
            self.error(lit.span, f"'{pred.name}' has {len(pred.fields)} field(s) but {len(lit.args)} arguments are given", code="arity")
            return None
        term: dict[int, set[int]] = {}
        bound: set[int] = set()
        for arg, fi in zip(lit.args, pred.fields):
            fld = self.fields[fi]
            if isinstance(arg, A.ArgFree):
                continue
            if isinstance(arg, A.ArgName) and arg.name == fld.name and not fld.domain.contains(arg.name):
                bound.add(fi)
                continue
            value = arg.name if isinstance(arg, A.ArgName) else arg.value
            if not fld.domain.contains(value):
                where = f"'{pred.name}'" if pred.single else f"field '{fld.name}' of '{pred.name}'"
                cands = list(fld.domain.values) if isinstance(fld.domain, D.EnumDomain) else []
                hint = suggest(str(value), cands) or (f"the values are {', '.join(cands)}" if 0 < len(cands) <= 12 else None)
                if not pred.single:
                    hint = hint or f"write '{fld.name}' to bind the field, '_' to leave it free"
                self.error(arg.span, f"{show_value(value)} is not a value of {where}", hint, code="unknown-value")
                return None
            term[fi] = {fld.domain.index(value)}
        return [term], bound

    def _goal(self, forms: list[Form]) -> tuple[int | None, A.Span]:
        goals = self._items(A.GoalDecl)
        for g in goals[1:]:
            self.error(g.span, "a second 'goal' declaration", f"the goal is already set at {goals[0].span}", code="duplicate")
        if not goals:
            return None, A.NOWHERE
        names = [f.name for f in forms]
        g = goals[0]
        if g.form not in names:
            if g.form not in {d.name for d in self._items(A.FormDecl)}:
                self.error(g.span, f"unknown form '{g.form}'", suggest(g.form, names), code="unknown-form")
            return None, g.span
        return names.index(g.form), g.span

    def _allow(self, forms: list[Form]) -> tuple[tuple[int, ...], ...]:
        index = {f.name: i for i, f in enumerate(forms)}
        allowed: list[set[int]] = [set() for _ in forms]
        declared = {d.name for d in self._items(A.FormDecl)}
        for a in self._items(A.AllowDecl):
            acts: set[int] = set()
            for pat in a.acts:
                acts.update(self.match_acts("system", pat, binding=False)[0])
            for name, span in zip(a.forms, a.form_spans or [a.span] * len(a.forms)):
                if name in index:
                    allowed[index[name]].update(acts)
                elif name not in declared:
                    self.error(span, f"unknown form '{name}'", suggest(name, list(index)), code="unknown-form")
        return tuple(tuple(sorted(s)) for s in allowed)

    # -- channels and beliefs
    def _channels(self) -> tuple[ChannelSpec, ...]:
        seen: dict[str, A.Span] = {}
        out = []
        for c in self._items(A.ChannelDecl):
            if not self._unique("channel", seen, c.name, c.span):
                continue
            error = c.error if c.error is not None else 0.0
            if not 0.0 <= error <= 1.0:
                self.error(c.error_span, f"the error rate {error} is a probability and must lie in [0, 1]", code="probability")
            dists = []
            for d in (c.right, c.wrong):
                if d is None:
                    dists.append(("Fixed", (1.0,)))
                    continue
                if d.name not in DISTRIBUTIONS:
                    self.error(d.span, f"unknown distribution '{d.name}'", suggest(d.name, list(DISTRIBUTIONS)) or f"use one of {', '.join(DISTRIBUTIONS)}", code="unknown-distribution")
                elif len(d.params) != DISTRIBUTIONS[d.name]:
                    self.error(d.span, f"{d.name} takes {DISTRIBUTIONS[d.name]} parameter(s), not {len(d.params)}", code="arity")
                elif d.name == "Beta" and min(d.params) <= 0:
                    self.error(d.span, "Beta's shape parameters must be positive", code="range")
                elif d.name in ("Uniform", "Fixed") and not all(0.0 <= p <= 1.0 for p in d.params):
                    self.error(d.span, f"{d.name}'s parameters are confidences and must lie in [0, 1]", code="probability")
                elif d.name == "Uniform" and d.params[0] > d.params[1]:
                    self.error(d.span, f"Uniform({d.params[0]:g}, {d.params[1]:g}) is an empty range: its first bound "
                               "is the lower one", f"write Uniform({d.params[1]:g}, {d.params[0]:g})", code="range")
                dists.append((d.name, d.params))
            carries: set[int] = set()
            for pat in c.carries:
                carries.update(self.match_acts("user", pat, binding=False)[0])
            if error > 0 and len(carries) == 1:
                (only,) = carries
                self.warning(c.error_span, f"channel '{c.name}' carries one act only ({self.acts['user'][only].label}): "
                             f"its error {error:g} can never make it hear another act, so it never errs",
                             "carry the acts it may confuse with it, or write 'error 0'", code="channel-error-unused")
            out.append(ChannelSpec(c.name, float(error), dists[0], dists[1], tuple(sorted(carries))))
        self.channels = out
        return tuple(out)

    def _beliefs(self) -> tuple[BeliefSpec, ...]:
        from rdsl.semantics.beliefs import check_belief

        seen: dict[str, A.Span] = {}
        out = []
        for b in self._items(A.BeliefDecl):
            if not self._unique("belief", seen, b.name, b.span):
                continue
            if b.name in self.variables or b.name in self.predicates or b.name in self.consts:
                self.error(b.span, f"'{b.name}' is already defined", code="duplicate")
                continue
            self.belief_names.append(b.name)
            self._belief_starts[b.name] = b.start
            spec = check_belief(self, b)
            if spec is not None:
                out.append(spec)
        return tuple(out)

    # -- dynamics
    def _scope(self) -> Scope:
        return Scope(self)

    def _hidden_values(self, scope) -> None:
        """A constant, variable or belief named like an enumeration value hides the value in expressions."""
        decls = [(d.name, d.span, "constant") for d in self._items(A.ConstDecl)]
        decls += [(d.name, d.span, "table") for d in self._items(A.TableDecl)]
        decls += [(d.name, d.span, "variable") for d, _ in self._variable_decls()]
        decls += [(d.name, d.span, "belief") for d in self._items(A.BeliefDecl)]
        for name, span, kind in decls:
            if name in scope.symbols:
                owners = sorted(d.name for d in self.domains.values()
                                if isinstance(d, D.EnumDomain) and name in d.values)
                owners += sorted(f.label for f in self.fields if isinstance(f.domain, D.EnumDomain)
                                 and name in f.domain.values and f.domain.name not in owners)
                where = f" of {', '.join(owners[:3])}" if owners else ""
                self.warning(span, f"the {kind} '{name}' has the name of a value{where}: in expressions '{name}' means the {kind}",
                             "rename one of them", code="hidden-value")

    def _rules(self, stmts: StmtChecker) -> tuple[Rule, ...]:
        out = []
        for r in self._items(A.RuleDecl):
            if isinstance(r.trigger, A.TriggerAct):
                acts, binds = self._matched(r.trigger.side, r.trigger.patterns)
                trigger = r.trigger.side
            else:
                acts, binds = [], []
                trigger = "turn" if isinstance(r.trigger, A.TriggerTurn) else "start"
            local = _common_locals(binds)
            when = stmts.expr(r.when, local) if r.when is not None else None
            body = stmts.block(r.body, local, side="rule")
            if isinstance(r.trigger, A.TriggerAct):
                self._unused_bindings(r.trigger, local, (when, body))
            out.append(Rule(trigger, tuple(acts), tuple(binds), when, body, span=r.span))
        return tuple(out)

    def _unused_bindings(self, trigger: A.TriggerAct, local: set[str], ir) -> None:
        """A pattern name that binds but is never read is most likely a misspelt constant."""
        used = _locals_used(ir)
        for pat in trigger.patterns:
            for arg in pat.args:
                if isinstance(arg, A.PatName) and arg.name in local and arg.name not in used:
                    constants = sorted({str(v) for a in self.acts[trigger.side] if a.name == pat.name for v in a.args})
                    self.warning(arg.span, f"'{arg.name}' binds the argument of every {pat.name} act but is never used",
                                 suggest(arg.name, constants) or f"write '_' to match any argument, or one of {', '.join(constants[:6])}",
                                 code="unused-binding")

    def _user(self, stmts: StmtChecker) -> UserSpec:
        models = self._items(A.UserModel)
        for m in models[1:]:
            self.error(m.span, "a second 'user model'", f"the user model is already at {models[0].span}", code="duplicate")
        if not models:
            return UserSpec(1.0, None, (), (), ())
        m = models[0]
        coherence = 1.0 if m.coherence is None else float(m.coherence)
        if not 0.0 <= coherence <= 1.0:
            self.error(m.coherence_span, f"coherence {coherence} is a probability and must lie in [0, 1]", code="probability")
        silence = None
        if m.silence is not None:
            matched = self.match_acts("user", m.silence, binding=False)[0]
            silence = matched[0] if matched else None
            if len(matched) > 1:
                labels = [self.acts["user"][i].label for i in matched]
                self.error(m.silence.span, f"'silence' names one user act; '{_pattern_text(m.silence)}' matches "
                           f"{len(matched)} ({', '.join(labels[:3])}{', …' if len(labels) > 3 else ''})", code="silence")
        responses = []
        answered: dict[int, A.Span] = {}  # system act -> the first response without `when` that answers it
        for r in m.responses:
            acts, binds = self._matched("system", r.patterns)
            if acts and all(a in answered for a in acts):
                first = answered[acts[0]]
                self.warning(r.span, "this response never runs: an earlier 'respond' without 'when' answers every act it matches",
                             f"the first response to the same acts is at {first}; put the more specific one first", code="shadowed")
            if r.when is None:
                for a in acts:
                    answered.setdefault(a, r.span)
            local = _common_locals(binds)
            when = stmts.expr(r.when, local) if r.when is not None else None
            responses.append(Rule("system", tuple(acts), tuple(binds), when, stmts.block(r.body, local, side="user"),
                                  span=r.span))
        if m.otherwise and self.acts["system"] and len(answered) == len(self.acts["system"]):
            self.warning(m.otherwise[0].span, "'otherwise' never runs: a 'respond' without 'when' answers every system act",
                         "remove it, or give that 'respond' a 'when'", code="shadowed")
        otherwise = stmts.block(m.otherwise, set(), side="user") if m.otherwise else ()
        on_start = stmts.block(m.on_start, set(), side="user-start") if m.on_start else ()
        notices = []
        for r in m.notices:
            acts, binds = self._matched("system", r.patterns)
            local = _common_locals(binds)
            when = stmts.expr(r.when, local) if r.when is not None else None
            notices.append(Rule("system", tuple(acts), tuple(binds), when, stmts.block(r.body, local, side="user-notice"),
                                span=r.span))
        return UserSpec(coherence, silence, tuple(responses), otherwise, on_start, tuple(notices))

    def _matched(self, side: str, patterns) -> tuple[list[int], list]:
        """The acts a rule's patterns match, in order, and what each binds."""
        acts, binds = [], []
        for pat in patterns:
            a, b = self.match_acts(side, pat, binding=True)
            acts += a
            binds += b
        return acts, binds

    def _robot_side(self, rules: tuple[Rule, ...], beliefs) -> None:
        """The robot's rules and beliefs never read or change what only the simulated user knows: in a
        live dialogue it does not exist (the reward may read it: it is a training signal)."""
        private = {name for name, v in self.variables.items() if v.owner == "user"}
        if not private:
            return
        roots = [(f"an 'on {r.trigger}' rule", (r.when, r.body)) for r in rules]
        roots += [(f"the start of belief '{b.name}'", b.start) for b in beliefs if b.start is not None]
        for where, root in roots:
            for node in I.walk(root):
                if isinstance(node, I.Var) and node.name in private:
                    self.error(node.span, f"{where} reads '{node.name}', which only the simulated user knows",
                               "the robot's side reads what it can know; a user-model rule or the reward may read it",
                               code="user-only")
                elif isinstance(node, I.AssignVar) and node.name in private:
                    self.error(node.span, f"{where} changes '{node.name}', which only the simulated user knows",
                               "move the update into the user model: 'on system ACT { ... }' inside 'user model'",
                               code="user-only")

    def _reward(self, stmts: StmtChecker) -> RewardSpec:
        decls = self._items(A.RewardDecl)
        for r in decls[1:]:
            self.error(r.span, "a second 'reward' block", f"the reward is already at {decls[0].span}", code="duplicate")
        if not decls:
            return RewardSpec(None, None, ())
        r = decls[0]
        def amount(e: A.Expr) -> I.Node:
            """A reward's value: a number in every branch of its `if`s and every operand of its arithmetic."""
            ir = stmts.expr(e, set())
            leaves = [ir]
            while leaves:
                x = leaves.pop()
                if isinstance(x, I.Cond):
                    leaves += [x.then, x.orelse]
                elif isinstance(x, I.Neg):
                    leaves.append(x.operand)
                elif isinstance(x, I.Binary) and x.operator in ("+", "-", "*", "/", "%"):
                    leaves += [x.left, x.right]
                elif isinstance(x, I.Call) and x.fn in ("abs", "min", "max"):
                    leaves += list(x.args)
                elif stmts.kind(x) not in (None, "num"):
                    self.error(e.span, f"a reward is a number, not {KIND_WORDS[stmts.kind(x)]}", code="type")
                    break
            return ir

        acts = []
        for ra in r.acts:
            idx = []
            for pat in ra.patterns:
                idx += self.match_acts(ra.side, pat, binding=False)[0]
            acts.append((ra.side, tuple(idx), amount(ra.value)))
        becomes = []
        for b in r.becomes:
            cond = stmts.expr(b.condition, set())
            kind = stmts.kind(cond)
            if kind not in (None, "bool"):
                self.error(b.condition.span, f"a 'becomes' condition is true or false, not {KIND_WORDS[kind]}",
                           "compare it: x == value", code="type")
            becomes.append((cond, amount(b.value)))
        return RewardSpec(
            amount(r.turn) if r.turn is not None else None,
            amount(r.goal) if r.goal is not None else None,
            tuple(acts),
            tuple(becomes),
        )

    def _learning(self):
        out: dict[str, tuple] = {}
        for decl in self._items(A.LearningDecl):
            for s in decl.settings:
                if s.name not in LEARNING_SETTINGS:
                    self.error(s.span, f"unknown learning setting '{s.name}'", suggest(s.name, list(LEARNING_SETTINGS)) or f"the settings are {', '.join(LEARNING_SETTINGS)}", code="unknown-setting")
                    continue
                lo, hi = LEARNING_SETTINGS[s.name]
                for v in (s.value, s.decay, s.minimum):
                    if v is not None and not lo <= v <= hi:
                        kind = "a probability" if hi == 1.0 else "a count"
                        self.error(s.span, f"'{s.name}' is {kind} and must lie in [{lo}, {hi}], not {v}", code="probability" if hi == 1.0 else "range")
                        break
                if (s.decay is not None or s.minimum is not None) and s.name not in SCHEDULED_SETTINGS:
                    self.error(s.span, f"'{s.name}' takes no 'decay' or 'min'; only {' and '.join(SCHEDULED_SETTINGS)} follow a schedule", code="setting")
                if s.name in ("dialogues", "max_turns", "seed") and s.value != int(s.value):
                    self.error(s.span, f"'{s.name}' is a whole number, not {s.value}", code="range")
                if s.name in out:
                    self.error(s.span, f"duplicate learning setting '{s.name}'", code="duplicate")
                out[s.name] = (s.value, s.decay, s.minimum)
        return tuple(out.items())

    def _templates(self) -> None:
        names = set(self.consts) | set(self.variables) | set(self.predicates) | set(self.belief_names)
        private = {name for name, v in self.variables.items() if v.owner == "user"}
        for a in self._items(A.ActDecl):
            if a.template is None:
                continue
            params = {p.name for p in a.params if isinstance(p, A.ParamTyped)}
            for message, hint in check_template(a.template, names | params):
                self.error(a.span, message, hint, code="template")
            if a.side == "system":
                for name in sorted((template_names(a.template) & private) - params):
                    self.error(a.span, f"the robot's utterance names '{name}', which only the simulated user knows",
                               code="user-only")


# ---------------------------------------------------------------- helpers
def _meet(a: dict[int, set[int]], b: dict[int, set[int]]) -> dict[int, set[int]] | None:
    out = dict(a)
    for f, vs in b.items():
        if f in out:
            both = out[f] & vs
            if not both:
                return None
            out[f] = both
        else:
            out[f] = vs
    return out


def _dedupe(terms: list[dict]) -> list[dict]:
    seen, out = set(), []
    for t in terms:
        key = tuple(sorted((f, tuple(sorted(v))) for f, v in t.items()))
        if key not in seen:
            seen.add(key)
            out.append(t)
    return out


def _walk_ast(e):
    """Every node of an AST expression (dataclasses whose fields hold nodes or tuples of them)."""
    import dataclasses

    stack = [e]
    while stack:
        x = stack.pop()
        if dataclasses.is_dataclass(x) and not isinstance(x, type):
            yield x
            stack.extend(getattr(x, f.name) for f in dataclasses.fields(x))
        elif isinstance(x, tuple):
            stack.extend(x)


def _locals_used(ir) -> set[str]:
    return {x.name for x in I.walk(ir) if isinstance(x, I.Local)}


def _common_locals(binds: list[tuple[tuple[str, Any], ...]]) -> set[str]:
    """Pattern variables every matched act binds: only those may be used in the body."""
    if not binds:
        return set()
    sets = [{n for n, _ in b} for b in binds]
    return set.intersection(*sets)


def _pattern_text(p: A.ActPattern) -> str:
    if p.name == A.ANY_ACT:
        return "_"
    def one(a):
        if isinstance(a, A.PatName):
            return a.name
        if isinstance(a, A.PatTyped):
            return f"{a.name}: {a.domain.name}"
        return "_" if a.domain is None else f"_: {a.domain.name}"

    return f"{p.name}({', '.join(one(a) for a in p.args)})"


def _stem(path: str) -> str:
    from pathlib import Path

    return Path(path).stem


def check_program(program: Program) -> tuple[Model, list[Diagnostic]]:
    """The checked model and the warnings; raises RdslError with every error found."""
    checker = Checker(program)
    try:
        model = checker.run()
    except RecursionError:
        raise RdslError(checker.diags + [Diagnostic("error", "the file nests too deeply to check",
                                                    A.Span(program.path, 1, 1, 1, 2), code="limit")]) from None
    _work_limits(checker, model)
    return model, checker.diags


def _work_limits(checker: Checker, model: Model) -> None:
    """A turn and a dialogue within the limits of rdsl.semantics.work (signals wait for a dialogue's end)."""
    bound = work.bound(model)
    games = checker._items(A.GameDecl)
    place = bound.heaviest if bound.heaviest != A.NOWHERE else (
        games[0].span if games else A.Span(checker.program.path, 1, 1, 1, 2))
    problem = work.turn_problem(bound)
    if problem is not None:
        checker.error(place, problem, "Ctrl-C and SIGTERM wait for the dialogue they arrive in to end: "
                      "loop over shorter sequences", code="limit")
    else:
        settings = [s for d in checker._items(A.LearningDecl) for s in d.settings if s.name == "max_turns"]
        max_turns = int(settings[-1].value) if settings else work.DEFAULT_MAX_TURNS
        problem = work.dialogue_problem(bound, max_turns)
        if problem is not None:
            checker.error(settings[-1].span if settings else place, problem,
                          "Ctrl-C and SIGTERM wait for the dialogue they arrive in to end", code="limit")
    if any(d.is_error for d in checker.diags):
        raise RdslError(checker.diags)
