"""Semantic checks: from the AST of a program to a checked `Model`, or diagnostics.

The driver of the passes (docs/architecture.md, section 2). The declaration passes resolve every
declaration into the frozen symbol table (`declarations.declare` → `symbols.Symbols`), so a name may be
used before the line that defines it; each later pass takes the table, the report and the products of
the passes before it that it needs, and returns its own. Every problem found is reported, not only the
first.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType

from rdsl.diagnostics import Diagnostic, RdslError
from rdsl.semantics import work
from rdsl.semantics.baselines import check_baselines
from rdsl.semantics.beliefs import check_beliefs, lower_belief_expressions
from rdsl.semantics.channels import DISTRIBUTIONS, check_channels
from rdsl.semantics.declarations import MAX_ACT_EXPANSION, declare
from rdsl.semantics.expressions import Scope, StmtChecker
from rdsl.semantics.forms import MAX_DNF_TERMS, check_allow, check_forms, check_goal
from rdsl.semantics.interface import SubgameInterface
from rdsl.semantics.learning import LEARNING_SETTINGS, SCHEDULED_SETTINGS, check_learning
from rdsl.semantics.model import Model
from rdsl.semantics.names import check_hidden_values, check_utterances
from rdsl.semantics.outcomes import check_outcomes
from rdsl.semantics.references import check_references
from rdsl.semantics.report import Report
from rdsl.semantics.reward import check_reward
from rdsl.semantics.rules import check_robot_side, check_rules, check_user
from rdsl.semantics.subgames import check_invocations, check_subgames, lower_afters, subgame_specs
from rdsl.source import Span
from rdsl.syntax import ast as A
from rdsl.syntax.parser import Program

__all__ = ["DISTRIBUTIONS", "LEARNING_SETTINGS", "MAX_ACT_EXPANSION", "MAX_DNF_TERMS", "SCHEDULED_SETTINGS",
           "check_program"]


def check_program(program: Program, subgames: Mapping[str, SubgameInterface] = MappingProxyType({})
                  ) -> tuple[Model, list[Diagnostic]]:
    """The checked model and the warnings; raises RdslError with every error found. `subgames` are the
    interfaces of the sub-games the program declares, by name (rdsl.compiler.hierarchy builds them)."""
    report = Report()
    try:
        model = _check(program, report, subgames)
    except RecursionError:
        deep = Diagnostic("error", "the file nests too deeply to check", Span(program.path, 1, 1, 1, 2), code="limit")
        raise RdslError([*report.diagnostics, deep]) from None
    _work_limits(program, report, model, subgames)
    return model, report.diagnostics


def _check(program: Program, report: Report, subgames: Mapping[str, SubgameInterface]) -> Model:
    """Every pass, in order; the model they give, unless one of them found an error."""
    name, title = _game(program, report)
    symbols = declare(program, report, subgames)
    forms = check_forms(symbols, report)
    scope = Scope(symbols)  # the expression checker reports only what it is given to check
    stmts = StmtChecker(symbols, report, scope, {f.name for f in forms})
    goal, goal_span = check_goal(symbols, report, forms)
    allowed = check_allow(symbols, report, forms)
    channels = check_channels(symbols, report, stmts)
    declared = check_beliefs(symbols, report, channels)
    check_hidden_values(symbols, report, scope)
    beliefs = lower_afters(symbols, report, stmts, lower_belief_expressions(report, stmts, declared))
    rules = check_rules(symbols, report, stmts)
    check_robot_side(symbols, report, rules, beliefs)
    user = check_user(symbols, report, stmts)
    reward = check_reward(symbols, report, stmts)
    learning = check_learning(symbols, report)
    check_utterances(symbols, report)
    references = check_references(symbols, report, channels)  # published figures, never learned
    outcomes = check_outcomes(symbols, report, stmts)
    invocations = check_invocations(symbols, report, stmts)
    check_subgames(symbols, report)
    baselines = check_baselines(symbols, report, stmts)
    report.raise_errors()
    return Model(
        name=name, title=title, domains=tuple(symbols.domains.values()), fields=symbols.fields,
        predicates=tuple(symbols.predicates.values()), forms=tuple(forms), goal=goal,
        system_acts=symbols.acts["system"], user_acts=symbols.acts["user"], allowed=allowed,
        consts=tuple(symbols.consts.items()), variables=tuple(symbols.variables.values()), rules=rules,
        user=user, channels=channels, beliefs=beliefs, reward=reward, learning=learning,
        act_spans=symbols.act_spans["system"], goal_span=goal_span, references=references,
        subgames=subgame_specs(symbols), invocations=invocations, baselines=baselines, outcomes=outcomes,
    )


def _game(program: Program, report: Report) -> tuple[str, str]:
    """The game's name and title: its `game` declaration's, or the file's stem."""
    games = [i for i in program.items if isinstance(i, A.GameDecl)]
    for g in games[1:]:
        report.error(g.span, "a second 'game' declaration", f"the game is already named at {games[0].span}",
                     code="duplicate")
    name = games[0].name if games else Path(program.path).stem
    return name, (games[0].title if games else None) or name


def _work_limits(program: Program, report: Report, model: Model,
                 subgames: Mapping[str, SubgameInterface] = MappingProxyType({})) -> None:
    """A turn and a dialogue within the limits of rdsl.semantics.work (signals wait for a dialogue's end); for a
    root of a hierarchy, a session (its turns with the dialogues its acts invoke) within the dialogue's limit."""
    bound = work.bound(model)
    games = [i for i in program.items if isinstance(i, A.GameDecl)]
    place = bound.heaviest if bound.heaviest != A.NOWHERE else (
        games[0].span if games else Span(program.path, 1, 1, 1, 2))
    problem = work.turn_problem(bound)
    if problem is not None:
        report.error(place, problem, "Ctrl-C and SIGTERM wait for the dialogue they arrive in to end: "
                     "loop over shorter sequences", code="limit")
    else:
        settings = [s for i in program.items if isinstance(i, A.LearningDecl) for s in i.settings
                    if s.name == "max_turns"]
        max_turns = int(settings[-1].value) if settings else work.DEFAULT_MAX_TURNS
        invoked = [(subgames[model.subgames[v.subgame].name].dialogue_work(v.limit), v.span)
                   for v in model.invocations if v is not None]
        problem = work.dialogue_problem(bound, max_turns) if not invoked else \
            work.session_problem(bound, max_turns, max(n for n, _ in invoked))
        if problem is not None:
            heaviest = max(invoked, key=lambda x: x[0])[1] if invoked else place
            report.error(settings[-1].span if settings else heaviest, problem,
                         "Ctrl-C and SIGTERM wait for the dialogue they arrive in to end"
                         + ("; lower max_turns or an invocation's 'within'" if invoked else ""), code="limit")
    report.raise_errors()
