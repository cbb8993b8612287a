"""What a root game sees of a sub-game it invokes: a frozen interface, built from the child compiled alone.

The compiler builds it (`rdsl.compiler.hierarchy.interface_of`) and hands it to the root's check
(`check_program(program, subgames=...)`): the semantics stage never imports the compiler
(tests/test_layers.py). docs/design/hierarchy.md, section 2.3.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rdsl.semantics.domains import Domain, EnumDomain, RangeDomain
from rdsl.semantics.work import Work
from rdsl.source import NOWHERE, Span

ENDED = EnumDomain("ended", ("none", "goal", "limit"))  # the built-in `G.ended`
BUILTIN_OUTCOMES = ("turns", "ended")


@dataclass(frozen=True)
class Param:
    """A parameter of the sub-game: set by the invoker, read-only inside it."""

    name: str
    domain: Domain
    default: Any
    side: str  # "game" (the robot's side) | "user" (the simulator's: what only the simulated user knows)


@dataclass(frozen=True)
class SubgameInterface:
    name: str  # the `subgame` declaration's name in the root
    path: str  # the child's file, as diagnostics name it
    game: str  # the child's game name
    source_hash: str
    params: tuple[Param, ...]
    outcomes: tuple[tuple[str, Domain], ...]  # declared, in order
    max_turns: int
    goal: str | None  # the child's goal form
    goal_span: Span = field(default=NOWHERE, compare=False)
    goal_problem: str | None = None  # rdsl.semantics.reach.goal_problem: why the goal can never hold
    work: Work = field(default_factory=lambda: Work(0, 0, 0))
    turn_work: int = 0  # the most one of its turns may run, with the dialogues of the games it invokes itself

    def dialogue_work(self, limit: int) -> int:
        """The most statements one invocation of `limit` turns may run (its start and its turns)."""
        return self.work.start + limit * max(self.work.turn, self.turn_work)

    def param(self, name: str) -> Param | None:
        return next((p for p in self.params if p.name == name), None)

    def outcome_domains(self) -> tuple[tuple[str, Domain], ...]:
        """Every outcome the root may read, in the order of the root's variables: the declared ones, then
        `turns` (0 .. max_turns) and `ended` ({none, goal, limit})."""
        turns = RangeDomain(f"{self.name}.turns", 0, self.max_turns, 1)
        return (*self.outcomes, ("turns", turns), ("ended", ENDED))
