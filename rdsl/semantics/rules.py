"""The rule passes: the game's rules (`on system …`, `on user …`, `on turn`, `on start`), the user model,
and the check that the robot's side reads nothing only the simulated user knows."""

from __future__ import annotations

from typing import Any

from rdsl.diagnostics import suggest
from rdsl.semantics import ir as I
from rdsl.semantics.acts import Binding, match_acts, matched, pattern_text
from rdsl.semantics.expressions import StmtChecker
from rdsl.semantics.model import BeliefSpec, Rule, UserSpec
from rdsl.semantics.report import Report
from rdsl.semantics.symbols import Symbols
from rdsl.syntax import ast as A


def check_rules(symbols: Symbols, report: Report, stmts: StmtChecker) -> tuple[Rule, ...]:
    out = []
    for r in symbols.of(A.RuleDecl):
        if isinstance(r.trigger, A.TriggerAct):
            acts, binds = matched(symbols, report, r.trigger.side, r.trigger.patterns)
            trigger = r.trigger.side
        else:
            acts, binds = [], []
            trigger = "turn" if isinstance(r.trigger, A.TriggerTurn) else "start"
        local = common_locals(binds)
        when = stmts.expr(r.when, local) if r.when is not None else None
        body = stmts.block(r.body, local, side="rule")
        if isinstance(r.trigger, A.TriggerAct):
            _unused_bindings(symbols, report, r.trigger, local, (when, body))
        out.append(Rule(trigger, tuple(acts), tuple(binds), when, body, span=r.span))
    return tuple(out)


def _unused_bindings(symbols: Symbols, report: Report, trigger: A.TriggerAct, local: set[str], ir: Any) -> None:
    """A pattern name that binds but is never read is most likely a misspelt constant."""
    used = {x.name for x in I.walk(ir) if isinstance(x, I.Local)}
    for pat in trigger.patterns:
        for arg in pat.args:
            if isinstance(arg, A.PatName) and arg.name in local and arg.name not in used:
                constants = sorted({str(v) for a in symbols.acts[trigger.side] if a.name == pat.name for v in a.args})
                report.warning(arg.span, f"'{arg.name}' binds the argument of every {pat.name} act but is never used",
                               suggest(arg.name, constants)
                               or f"write '_' to match any argument, or one of {', '.join(constants[:6])}",
                               code="unused-binding")


def check_user(symbols: Symbols, report: Report, stmts: StmtChecker) -> UserSpec:
    models = symbols.of(A.UserModel)
    for m in models[1:]:
        report.error(m.span, "a second 'user model'", f"the user model is already at {models[0].span}",
                     code="duplicate")
    if not models:
        return UserSpec(1.0, None, (), (), ())
    m = models[0]
    coherence = 1.0 if m.coherence is None else float(m.coherence)
    if not 0.0 <= coherence <= 1.0:
        report.error(m.coherence_span, f"coherence {coherence} is a probability and must lie in [0, 1]",
                     code="probability")
    silence = _silence(symbols, report, m.silence) if m.silence is not None else None
    responses, answered = _responses(symbols, report, stmts, m.responses)
    if m.otherwise and symbols.acts["system"] and len(answered) == len(symbols.acts["system"]):
        report.warning(m.otherwise[0].span, "'otherwise' never runs: a 'respond' without 'when' answers every "
                       "system act", "remove it, or give that 'respond' a 'when'", code="shadowed")
    otherwise = stmts.block(m.otherwise, set(), side="user") if m.otherwise else ()
    on_start = stmts.block(m.on_start, set(), side="user-start") if m.on_start else ()
    notices = _notices(symbols, report, stmts, m.notices)
    return UserSpec(coherence, silence, responses, otherwise, on_start, notices)


def _silence(symbols: Symbols, report: Report, pattern: A.ActPattern) -> int | None:
    """The user act perceived when nothing is recognised."""
    found = match_acts(symbols, report, "user", pattern, binding=False)[0]
    if len(found) > 1:
        labels = [symbols.acts["user"][i].label for i in found]
        report.error(pattern.span, f"'silence' names one user act; '{pattern_text(pattern)}' matches "
                     f"{len(found)} ({', '.join(labels[:3])}{', …' if len(labels) > 3 else ''})", code="silence")
    return found[0] if found else None


def _responses(symbols: Symbols, report: Report, stmts: StmtChecker,
               decls: tuple[A.Respond, ...]) -> tuple[tuple[Rule, ...], dict[int, A.Span]]:
    """The responses, and per system act the first response without `when` that answers it."""
    out = []
    answered: dict[int, A.Span] = {}
    for r in decls:
        acts, binds = matched(symbols, report, "system", r.patterns)
        if acts and all(a in answered for a in acts):
            report.warning(r.span, "this response never runs: an earlier 'respond' without 'when' answers every act "
                           "it matches", f"the first response to the same acts is at {answered[acts[0]]}; put the "
                           "more specific one first", code="shadowed")
        if r.when is None:
            for a in acts:
                answered.setdefault(a, r.span)
        out.append(_response(stmts, r, "user", acts, binds))
    return tuple(out), answered


def _notices(symbols: Symbols, report: Report, stmts: StmtChecker, decls: tuple[A.Respond, ...]) -> tuple[Rule, ...]:
    """`on system …` in the user model: what the user notes of a system act, whatever it answers."""
    out = []
    for r in decls:
        acts, binds = matched(symbols, report, "system", r.patterns)
        out.append(_response(stmts, r, "user-notice", acts, binds))
    return tuple(out)


def _response(stmts: StmtChecker, r: A.Respond, side: str, acts: list[int], binds: list[Binding]) -> Rule:
    local = common_locals(binds)
    when = stmts.expr(r.when, local) if r.when is not None else None
    return Rule("system", tuple(acts), tuple(binds), when, stmts.block(r.body, local, side=side), span=r.span)


def check_robot_side(symbols: Symbols, report: Report, rules: tuple[Rule, ...],
                     beliefs: tuple[BeliefSpec, ...]) -> None:
    """The robot's rules and beliefs never read or change what only the simulated user knows: in a
    live dialogue it does not exist (the reward may read it: it is a training signal)."""
    private = {name for name, v in symbols.variables.items() if v.owner == "user"}
    if not private:
        return
    hint = "the robot's side reads what it can know; a user-model rule or the reward may read it"
    roots: list[tuple[str, Any, str]] = [(f"an 'on {r.trigger}' rule", (r.when, r.body), hint) for r in rules]
    roots += [(f"the start of belief '{b.name}'", b.start, hint) for b in beliefs if b.start is not None]
    roots += _observations(beliefs)
    for where, root, reads in roots:
        for node in I.walk(root):
            if isinstance(node, I.Var) and node.name in private:
                report.error(node.span, f"{where} reads '{node.name}', which only the simulated user knows", reads,
                             code="user-only")
            elif isinstance(node, I.AssignVar) and node.name in private:
                report.error(node.span, f"{where} changes '{node.name}', which only the simulated user knows",
                             "move the update into the user model: 'on system ACT { ... }' inside 'user model'",
                             code="user-only")


def _observations(beliefs: tuple[BeliefSpec, ...]) -> list[tuple[str, Any, str]]:
    """Each observation's `when` and `against`: the robot's, as its belief is (a channel's rates are the
    simulator's and may read what only the user knows)."""
    hint = ("a belief is the robot's and reads what it can know; a channel's rates ('error', 'miss', 'false alarm', "
            "'confidence … when') are the simulator's and may read it")
    roots: list[tuple[str, Any, str]] = []
    for b in beliefs:
        for o in b.observes:
            roots += [(f"an observation's guard in belief '{b.name}'", o.when, hint),
                      (f"an observation's 'against' in belief '{b.name}'", o.against, hint)]
    return roots


def common_locals(binds: list[Binding]) -> set[str]:
    """Pattern variables every matched act binds: only those may be used in the body."""
    if not binds:
        return set()
    sets = [{n for n, _ in b} for b in binds]
    return set.intersection(*sets)
