"""A hierarchy of games at run time (docs/design/hierarchy.md §2.6, §3.2): one DialogueEnv per game of the tree,
and one driver for every face, a generator that runs a session and asks whoever drives it for each act.

`HierarchyEnv(game).session()` is a generator of events, in the order they happen:
- `Start(node, …)` when a game's dialogue starts (the root's once a session, a child's at each invocation);
- `Decision(node, state, form)` before each turn of a game: send it the system act to take;
- `Step(node, …)` after each turn: what a learner observes (for an act that invokes a sub-game, after the
  sub-game's whole dialogue: `reward` is r + Σ_j γ^(j+1)·r_j and `duration` 1 + its primitive steps);
- `End(node, invocation)` when a game's dialogue ends.
Send None to every event but a Decision. The generator returns the root's `Invocation` (the session's total).

A turn of the root that invokes sub-game G, in the reference order both backends follow (§2.6): the root's
`begin` (its turn reward and the act's own rewards); the act's arguments in the root's context; G's dialogue
(reset with the arguments as parameters, G's turns until its goal or the act's `within` limit); G's outcomes,
then `G.turns`, `G.ended` and `G.<outcome>` written into the root's variables by `finish`, which runs the rest
of the root's turn (its rules, its user model, perception with the `observe … after G` evidence, the end).
Every game draws from the one environment stream the session is reset with.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator, Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from rdsl.compiler.game import CompiledGame
from rdsl.runtime.draws import Draws
from rdsl.runtime.env import DialogueEnv, TurnRecord


@dataclass(frozen=True)
class Node:
    """A game of the tree, in pre-order (the root first, then each sub-game's subtree in declaration order)."""

    path: str  # "" for the root, else the sub-game names from the root down, dotted: "arm", "arm.x"
    name: str  # the sub-game's name in its invoker ("" for the root): its outcomes there are `name.x`
    game: CompiledGame
    parent: int  # -1 for the root
    depth: int  # 0 for the root
    invokes: tuple[int, ...]  # per system act: the node it invokes, or -1

    @property
    def label(self) -> str:
        """The agent's name in files and reports: the root's game name, else its path."""
        return self.path or self.game.name


def tree(game: CompiledGame) -> list[Node]:
    """Every game of the hierarchy rooted at `game`, in pre-order."""
    nodes: list[Node] = []

    def visit(g: CompiledGame, path: str, name: str, parent: int, depth: int) -> None:
        index = len(nodes)
        nodes.append(Node(path, name, g, parent, depth, ()))
        children = []
        for spec, child in zip(g.model.subgames, g.children):
            children.append(len(nodes))
            visit(child, f"{path}.{spec.name}" if path else spec.name, spec.name, index, depth + 1)
        invocations = g.program.invocations or (None,) * len(g.model.system_acts)
        invokes = tuple(-1 if inv is None else children[inv.subgame] for inv in invocations)
        nodes[index] = Node(path, name, g, parent, depth, invokes)

    visit(game, "", "", -1, 0)
    return nodes


@dataclass
class Invocation:
    """What one dialogue of a game brings to its invoker's turn (and, for the root, to the session)."""

    total: float  # every primitive reward of the dialogue, its sub-games' included, summed in time order
    discs: tuple[float, ...]  # per ancestor (the invoker first): Σ_k γ^(k+1)·r_k over its primitive steps k
    steps: int  # primitive steps, its sub-games' included
    turns: int  # its own turns (G.turns)
    ended: str  # "goal" or "limit" (G.ended)
    outcomes: dict[str, Any] = field(default_factory=dict)  # its declared outcomes, in order

    @property
    def disc(self) -> float:
        return self.discs[0]


# The events are named tuples, made with tuple.__new__ in the driver: a turn makes two, and a dataclass's
# __init__ would cost the interpreter a few percent of a turn.
class Start(NamedTuple):
    node: int
    state: int
    form: int
    params: Mapping[str, Any] | None


class Decision(NamedTuple):
    node: int
    state: int
    form: int


class Step(NamedTuple):
    node: int
    state: int
    form: int
    act: int
    reward: float  # what the node's learner takes: the turn's own reward, plus a sub-game's discounted rewards
    next_state: int
    next_form: int
    done: bool  # this game's dialogue ended
    duration: int  # primitive steps: 1, or 1 + the invoked dialogue's steps
    own: float  # the turn's own reward (the root's r_root of an invoking turn)
    invocation: Invocation | None  # the invoked dialogue, for an invoking act
    record: TurnRecord | None  # the turn's record when the environment traces


class End(NamedTuple):
    node: int
    invocation: Invocation


_new = tuple.__new__
Event = Start | Decision | Step | End


class HierarchyEnv:
    """A session over a hierarchy: one DialogueEnv per node, made once; the root's with the run's channels and
    turn limit, the sub-games' joint with their own limit, set at each invocation from the act's `within`."""

    def __init__(self, game: CompiledGame, channels: str | frozenset[int] | None = "joint", trace: bool = False,
                 noise: bool = True, max_turns: int | None = None, gammas: list[float] | None = None):
        self.game = game
        self.nodes = tree(game)
        self.envs = [DialogueEnv(n.game, channels if i == 0 else None, max_turns=max_turns if i == 0 else None,
                                 trace=trace, noise=noise) for i, n in enumerate(self.nodes)]
        # each game's discount, for the rewards of its sub-games' steps (its learner's γ)
        self.gammas = gammas if gammas is not None else [_gamma(n.game) for n in self.nodes]
        self.rng: Draws | None = None
        # a person (rdsl play): user(node, env, act) gives the user's acts of that game's turn, at the moment the
        # turn's user part runs (after an invoked dialogue), or None for the simulated user's
        self.user: Callable[[int, DialogueEnv, int], list[int] | None] | None = None

    @property
    def root(self) -> DialogueEnv:
        return self.envs[0]

    def reset(self, rng: Draws) -> None:
        """The stream the next sessions draw from. Bound the first time: every game's samplers in pre-order
        (the Beta streams are listed in that order, in checkpoints and in the kernel's union)."""
        if rng is not self.rng:
            for env in self.envs:
                env.bind(rng)
            self.rng = rng

    def session(self) -> Generator[Event, Any, Invocation]:
        """One session: the root's dialogue."""
        return self.dialogue(0, None, ())

    def dialogue(self, node: int, params: Mapping[str, Any] | None,
                 gammas: tuple[float, ...]) -> Generator[Event, Any, Invocation]:
        """One dialogue of `node` with these parameters; `gammas` are its ancestors' discounts (its invoker's
        first), over which its Invocation's `discs` are taken."""
        env, invokes = self.envs[node], self.nodes[node].invokes
        state = env.reset(self.rng, params)
        yield _new(Start, (node, state, env.form, params))
        total, k, discs = 0.0, 0, [0.0] * len(gammas)
        done = False
        while not done:
            form = env.form
            act = yield _new(Decision, (node, state, form))
            child = invokes[act]
            inv = None
            user = self.user
            if child < 0:
                nxt, r, done = env.step(act, user(node, env, act) if user is not None else None)
                reward, duration = r, 1
            else:
                inv = yield from self._invoke(env, act, child, (self.gammas[node], *gammas))
                said = user(node, env, act) if user is not None else None
                nxt, r, done = env.finish(act, self._outcomes(child, inv), said)
                reward, duration = r + inv.discs[0], 1 + inv.steps
            total += r
            for i, g in enumerate(gammas):
                discs[i] += math.pow(g, k + 1) * r
            k += 1
            if inv is not None:
                total += inv.total
                for i, g in enumerate(gammas):  # the sub-game's steps at positions k, k + 1, …
                    discs[i] += math.pow(g, k) * inv.discs[i + 1]
                k += inv.steps
            record = env.history[-1] if env.trace else None
            yield _new(Step, (node, state, form, act, reward, nxt, env.form, done, duration, r, inv, record))
            state = nxt
        result = Invocation(total, tuple(discs), k, env.turns, "limit" if env.truncated else "goal", env.outcomes())
        yield _new(End, (node, result))
        return result

    def _invoke(self, env: DialogueEnv, act: int, child: int,
                gammas: tuple[float, ...]) -> Generator[Event, Any, Invocation]:
        """The first part of the invoking turn, its arguments, and the invoked dialogue under the act's limit."""
        env.begin(act)
        params = env.arguments(act)
        where = env.invocation(act)
        assert where is not None
        self.envs[child].max_turns = where[1]
        return (yield from self.dialogue(child, params, gammas))

    def _outcomes(self, child: int, inv: Invocation) -> dict[str, Any]:
        """The invoker's outcome variables of an ended invocation: G.turns, G.ended, then G's outcomes."""
        name = self.nodes[child].name
        out: dict[str, Any] = {f"{name}.turns": inv.turns, f"{name}.ended": inv.ended}
        for key, value in inv.outcomes.items():
            out[f"{name}.{key}"] = value
        return out


def _gamma(game: CompiledGame) -> float:
    from rdsl.runtime.agent import Settings

    return Settings.from_game(game).gamma
