"""Lowering: a checked Model to a CompiledGame, with the checks that need the state space."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from types import MappingProxyType

import numpy as np

from rdsl.compiler.game import CompiledGame, build_space
from rdsl.compiler.hierarchy import compile_tree, tree_hash
from rdsl.compiler.parameters import parameters, structure_hash, without_references
from rdsl.compiler.program import lower
from rdsl.compiler.statespace import MAX_AMBIGUOUS, StateSpaceError, StateSpaceTooLarge
from rdsl.diagnostics import Diagnostic, RdslError
from rdsl.semantics.check import check_program
from rdsl.semantics.interface import SubgameInterface
from rdsl.semantics.model import Model
from rdsl.syntax.ast import NOWHERE, Span
from rdsl.syntax.hierarchy import load_tree
from rdsl.syntax.parser import Program, load_program

DEFAULT_STATE_BUDGET = 10_000_000


def compile_file(path: str | Path, *, budget: int = DEFAULT_STATE_BUDGET, verify_networks: bool = False,
                 text: str | None = None, unbind: tuple[str, ...] = (),
                 import_path: tuple[str | Path, ...] = (),
                 replaced: dict[str, str] | None = None) -> tuple[CompiledGame, list[Diagnostic], Program]:
    """Parse, check and lower a game file. Raises RdslError with every error found. Imports come from
    the game's folder tree and the folders of `import_path` only; `replaced` gives some files' texts."""
    tree = load_tree(path, text, import_path, replaced)  # a file without `subgame`: load_program's alone
    program = tree.program
    try:
        if tree.children:
            game, diags = compile_tree(tree, budget=budget, verify_networks=verify_networks, unbind=unbind)
        else:
            game, diags = compile_program(program, budget=budget, verify_networks=verify_networks, unbind=unbind)
    except RdslError as e:
        e.sources = tree.sources() if tree.children else program.sources  # type: ignore[attr-defined]  # to quote
        raise
    if tree.children:  # the root's items with every file's text, so that a child's warning quotes its line too
        program = Program(program.path, program.items, tree.sources())
    return game, diags, program


def compile_program(program: Program, *, budget: int = DEFAULT_STATE_BUDGET, verify_networks: bool = False,
                    unbind: tuple[str, ...] = (), subgames: Mapping[str, SubgameInterface] = MappingProxyType({}),
                    children: tuple[CompiledGame, ...] = ()) -> tuple[CompiledGame, list[Diagnostic]]:
    """One game checked and lowered; a root of a hierarchy with its sub-games' `subgames` interfaces and their
    compiled `children` (rdsl.compiler.hierarchy.compile_tree), whose hashes its own cover."""
    model, diags = check_program(program, subgames)
    file_span = Span(program.path, 0, 0, 0, 0)
    if unbind:
        model = unbind_fields(model, unbind, file_span)
    try:
        space = build_space(model, budget)
    except StateSpaceTooLarge as e:
        raise RdslError([*diags, Diagnostic(
            "error", f"the relational state space has {e.count:,} states, over the budget of {e.budget:,}",
            model.forms[0].span if model.forms else file_span,
            "unbind an argument with '_', or raise the budget with --max-states", code="state-budget")]) from None
    except StateSpaceError as e:
        raise RdslError([*diags, Diagnostic("error", str(e), file_span, code="state-space")]) from None

    out = list(diags)
    forms = model.forms
    for i in space.shadowed:
        if i == model.goal:  # the goal ends the dialogue when it holds; it need not be current
            continue
        out.append(Diagnostic("warning",
                              f"form '{forms[i].name}' is never the most specific form: it is never the current state",
                              forms[i].span, "a more specific form holds wherever it does", code="shadowed"))
    for i, j in space.ambiguous:
        out.append(Diagnostic("error", f"forms '{forms[i].name}' and '{forms[j].name}' cover the same number of states "
                                       "and can hold together: the current state would be ambiguous",
                              forms[j].span,
                              f"make one more specific than the other (both cover {space.coverage[i]:,} states)",
                              code="ambiguous"))
    if len(space.ambiguous) >= MAX_AMBIGUOUS:
        out.append(Diagnostic("error",
                              f"more than {MAX_AMBIGUOUS} pairs of forms tie; the first {MAX_AMBIGUOUS} are above",
                              forms[space.ambiguous[-1][1]].span, "forms written alike tie with each other: keep one",
                              code="ambiguous"))
    mask = np.zeros((len(forms), len(model.system_acts)), dtype=bool)
    for i, acts in enumerate(model.allowed):
        mask[i, list(acts)] = True
    for i, f in enumerate(forms):
        if i == model.goal or mask[i].any():
            continue
        example = space.current_example(i, model.goal)
        if example is not None:
            where = ", ".join(f"{model.fields[k].label} = {model.fields[k].domain.value(v)}"
                              for k, v in example.items())
            out.append(Diagnostic("error",
                                  f"form '{f.name}' can be the current state, is not the goal, and allows no act",
                                  f.span, f"add 'allow {f.name}: ACT, …'; it is current where "
                                          f"{where or 'any values hold'}", code="no-act"))
    spans = model.act_spans or (NOWHERE,) * len(model.system_acts)
    for a, act in enumerate(model.system_acts):
        if not mask[:, a].any():
            out.append(Diagnostic("warning", f"system act '{act.label}' is allowed in no form: it can never be taken",
                                  spans[a], code="act-unused"))
    if verify_networks:
        out += _verify_networks(model, file_span)
    if any(d.is_error for d in out):
        raise RdslError(out)
    mask.setflags(write=False)
    texts = program.sources.texts
    structure = structure_hash(parameters(program.items, texts), texts, program.items)
    names = [g.name for g in model.subgames]  # a game without sub-games: its own hashes, as they always were
    own = tree_hash(source_hash(program, unbind), tuple(zip(names, (c.source_hash for c in children))))
    shape = tree_hash(_with_unbind(structure, unbind), tuple(zip(names, (c.structure_hash for c in children))))
    game = CompiledGame(model, own, mask, tuple(d.to_json() for d in out if not d.is_error), shape, children)
    object.__setattr__(game, "_space", space)
    object.__setattr__(game, "_program", lower(model, space))
    return game, out


def source_hash(program: Program, unbind: tuple[str, ...] = ()) -> str:
    """The content hash that policies carry: every source text in import order, and the fields unbound.

    File names are left out, so the hash does not depend on how the path was typed, and so are the
    `reference` declarations (published figures to compare with, which change nothing that is learned).
    """
    h = hashlib.sha256()
    for text in without_references(program.items, program.sources.texts).values():
        h.update(text.encode("utf-8"))
        h.update(b"\0")
    for label in sorted(unbind):
        h.update(f"unbind {label}\0".encode())
    return h.hexdigest()


def _with_unbind(digest: str, unbind: tuple[str, ...]) -> str:
    if not unbind:
        return digest
    return hashlib.sha256((digest + "".join(f"\0unbind {x}" for x in sorted(unbind))).encode()).hexdigest()


def unbind_fields(model: Model, labels: tuple[str, ...], span: Span) -> Model:
    """The same game with these fields written `_` in every form: abstracted away from the learner."""
    index = {f.label: i for i, f in enumerate(model.fields)}
    missing = [x for x in labels if x not in index]
    if missing:
        from rdsl.diagnostics import suggest

        raise RdslError([Diagnostic("error", f"--unbind: the game has no field '{missing[0]}'", span,
                                    suggest(missing[0], list(index)) or f"fields: {', '.join(index)}", code="unbind")])
    drop = {index[x] for x in labels}
    forms = tuple(replace(f, bound=tuple(b for b in f.bound if b not in drop)) for f in model.forms)
    return replace(model, forms=forms)


def _verify_networks(model: Model, span: Span) -> list[Diagnostic]:
    """pgmpy's own check_model on every network template (imports pgmpy: slow)."""
    from rdsl.compiler.networks import NetworkError, belief_template, validate_with_pgmpy

    out = []
    for b in model.beliefs:
        try:
            validate_with_pgmpy(belief_template(b))
        except NetworkError as e:
            out.append(Diagnostic("error", f"belief '{b.name}': pgmpy rejects the network: {e}", span, code="network"))
    return out


def compile_with(path: str | Path, values: list[tuple[str, str]],
                 **options) -> tuple[CompiledGame, list[Diagnostic], Program]:
    """The game with some of its numbers set (`--set NAME=VALUE`, rdsl.compiler.parameters): its text
    with those literals replaced, compiled as any game is. Raises ParameterError for a name the game
    does not have or a value of the wrong kind, RdslError for a game the values make wrong."""
    if not values:
        return compile_file(path, **options)
    from rdsl.compiler.parameters import ParameterError, find, parse_value

    program = load_program(path, None, options.get("import_path", ()))
    params = parameters(program.items, program.sources.texts)
    changes: dict[Span, str] = {}
    for name, text in values:
        p = find(params, name)
        if not p.literal:
            raise ParameterError(f"{name} is written as an expression ({p.text}) at {p.span}: only a number "
                                 "written as a number can be set")
        try:
            parse_value(p.kind, text)
        except ValueError as e:
            raise ParameterError(f"{name}={text}: {e}") from None
        if p.span in changes:
            raise ParameterError(f"{name} is set twice")
        changes[p.span] = text.strip()
    from rdsl.compiler.parameters import rewrite

    return compile_file(path, replaced=rewrite(program.sources.texts, changes), **options)
