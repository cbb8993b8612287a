"""Compiling a hierarchy: each sub-game exactly as if alone, then the root against their interfaces.

`compile_tree` compiles the children first (post-order, each with `compile_program`, so every diagnostic
of a game compiled alone applies at every level, in its own file), builds each one's frozen interface
(`interface_of`), then checks and compiles the root with them. The root's `children` are the compiled
children in declaration order (= `model.subgames`), and its hashes cover theirs: editing any file of the
tree changes the root's source and structure hashes. docs/design/hierarchy.md, sections 2.3 and 4.1.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping

from rdsl.compiler.game import CompiledGame
from rdsl.diagnostics import Diagnostic, RdslError
from rdsl.semantics.interface import Param, SubgameInterface
from rdsl.semantics.reach import goal_problem
from rdsl.source import Span
from rdsl.syntax.hierarchy import ProgramTree


def compile_tree(tree: ProgramTree, *, budget: int, verify_networks: bool = False,
                 unbind: tuple[str, ...] = ()) -> tuple[CompiledGame, list[Diagnostic]]:
    """The compiled root, its `children` compiled below it, and every warning of the tree (the children's
    first). Raises RdslError with the diagnostics of the first game that has an error."""
    from rdsl.compiler.compile import compile_program

    own, below = split_unbind(tree, unbind)
    diags: list[Diagnostic] = []
    children: list[CompiledGame] = []
    interfaces: dict[str, SubgameInterface] = {}
    for child in tree.children:
        game, warnings = compile_tree(child, budget=budget, verify_networks=verify_networks,
                                      unbind=below.get(child.name, ()))
        diags += warnings
        children.append(game)
        assert child.decl is not None
        interfaces.setdefault(child.name, interface_of(child.name, child.program.path, game))
    try:
        root, warnings = compile_program(tree.program, budget=budget, verify_networks=verify_networks, unbind=own,
                                         subgames=interfaces, children=tuple(children))
    except RdslError as e:
        raise RdslError([*diags, *e.diagnostics]) from None
    return root, [*diags, *warnings]


def split_unbind(tree: ProgramTree, labels: tuple[str, ...]) -> tuple[tuple[str, ...], dict[str, tuple[str, ...]]]:
    """`--unbind` labels: the game's own (`Pred.field`) and, per child, its (`arm:Pred.field` gives the child `arm`
    the label `Pred.field`; `arm.x:Pred.field` gives it `x:Pred.field`, for its own child x)."""
    own: list[str] = []
    below: dict[str, list[str]] = {}
    names = [c.name for c in tree.children]
    for label in labels:
        if ":" not in label:
            own.append(label)
            continue
        path, field = label.split(":", 1)
        head, _, rest = path.partition(".")
        if head not in names:
            from rdsl.diagnostics import suggest

            span = Span(tree.program.path, 0, 0, 0, 0)
            raise RdslError([Diagnostic("error", f"--unbind: the game has no sub-game '{head}'", span,
                                        suggest(head, names) or f"sub-games: {', '.join(names) or 'none'}",
                                        code="unbind")])
        below.setdefault(head, []).append(f"{rest}:{field}" if rest else field)
    return tuple(own), {k: tuple(v) for k, v in below.items()}


def interface_of(name: str, path: str, game: CompiledGame) -> SubgameInterface:
    """What the root sees of a sub-game compiled alone: its parameters, outcomes, max_turns, goal and work."""
    m = game.model
    params = tuple(Param(v.name, v.domain, v.init, v.owner) for v in m.variables if v.role == "param")
    outcomes = tuple((o.name, o.domain) for o in getattr(m, "outcomes", ()))
    return SubgameInterface(
        name=name, path=path, game=m.name, source_hash=game.source_hash, params=params, outcomes=outcomes,
        max_turns=game.program.max_turns, goal=m.forms[m.goal].name if m.goal is not None else None,
        goal_span=m.goal_span, goal_problem=goal_problem(m), work=game.work, turn_work=heaviest_turn(game))


def heaviest_turn(game: CompiledGame) -> int:
    """The most statements one turn of the game may run, the dialogue an invoking act runs included (and, in
    it, the dialogues that game invokes)."""
    invoked = [dialogue_work(game.children[v.subgame], v.limit) for v in game.program.invocations if v is not None]
    return game.work.turn + max(invoked, default=0)


def dialogue_work(game: CompiledGame, limit: int) -> int:
    return game.work.start + limit * heaviest_turn(game)


def tree_hash(digest: str, children: Mapping[str, str] | tuple[tuple[str, str], ...]) -> str:
    """A game's own hash extended by its children's (name, hash), in order; the same digest without children."""
    pairs = tuple(children.items()) if isinstance(children, Mapping) else children
    if not pairs:
        return digest
    h = hashlib.sha256(digest.encode())
    for name, child in pairs:
        h.update(f"\0subgame {name}\0{child}".encode())
    return h.hexdigest()


def agents(game: CompiledGame) -> list[tuple[str, CompiledGame]]:
    """Every game of the hierarchy in pre-order, by its path: ("", root), ("arm", …), ("arm.x", …)."""
    out: list[tuple[str, CompiledGame]] = [("", game)]
    for spec, child in zip(game.model.subgames, game.children):
        out += [(spec.name if not path else f"{spec.name}.{path}", g) for path, g in agents(child)]
    return out


def flat_counts(game: CompiledGame) -> tuple[int, int]:
    """The states of the one flat agent equivalent to the hierarchy, counted without building it (exact ints):
    relational `flat(g) = S_g + Σ_f sizes[f] · Σ_{a ∈ allowed(f), a invokes c} flat(c)` (each child's states
    repeat under every (root state, invoking act) context), and propositional `n_games · Π_g P_g · Π_p |dom p|`
    over every game g of the tree and every robot-side parameter p (which game is active; simulator-side
    parameters are hidden, as variables are)."""
    nodes = [g for _, g in agents(game)]
    propositional = len(nodes)
    for g in nodes:
        propositional *= g.propositional_states
        for v in g.model.variables:
            if v.role == "param" and v.owner == "game":
                propositional *= v.domain.size
    return flat_relational(game), propositional


def flat_relational(game: CompiledGame) -> int:
    return game.relational_states + sum(n * flat_relational(game.children[c]) for c, n in contexts(game).items())


def contexts(game: CompiledGame) -> dict[int, int]:
    """Per child (index), the (state, act) pairs of the game that invoke it: Σ over forms of the form's states
    times its allowed acts that invoke that child."""
    out: dict[int, int] = {}
    invocations = game.program.invocations
    if not invocations:
        return out
    sizes = game.space.sizes
    for i, acts in enumerate(game.model.allowed):
        for a in acts:
            v = invocations[a]
            if v is not None:
                out[v.subgame] = out.get(v.subgame, 0) + int(sizes[i])
    return out
