"""Compiling a hierarchy (docs/design/hierarchy.md, sections 2.2, 2.3 and 4.1): the loader, the root's check
against its sub-games' interfaces, and compile_tree (children compiled exactly as alone, hashes that cover them)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from rdsl.compiler.compile import compile_file
from rdsl.compiler.hierarchy import agents
from rdsl.diagnostics import RdslError
from rdsl.semantics import ir as I
from rdsl.syntax.hierarchy import MAX_DEPTH, load_tree

ROOT = Path(__file__).resolve().parent.parent
GAMES = ROOT / "tests" / "games"
PLAIN = ROOT / "tests" / "bad" / "subgames" / "plain.rdl"

# a root over plain.rdl with what L5a lowers: a typed act invoking (its binds), `within`, an outcome read in a
# rule, `observe … after` and a baseline
RICH = """game rich
subgame p = "plain.rdl"
domain Size = {small, big}
domain Moods = Went[..1]
domain Went = {well, quit}
predicate Phase = {open, played, closed}
predicate Last = {none, well, quit}
r_open := Phase(open)
r_played := Phase(played)
r_closed := Phase(closed)
goal r_closed
system Play(s: Size) invokes p within 4
system Close()
allow r_open: Play(_: Size)
allow r_played: Close()
on system Play(s: Size) { Phase := played  Last := if p.ended == goal then well else quit }
on system Close() { Phase := closed }
belief went: Moods {
    node W: {none, well, quit} = [0.2, 0.4, 0.4]
    observe W after p: if p.ended == goal then well else quit
    estimate W
}
reward { turn -1  on system Close() 2 }
baseline first {
    Play(big) when Last == none
    Close()
}
learning { max_turns 5 }
"""


def _rich(tmp_path: Path, text: str = RICH) -> Path:
    shutil.copy(PLAIN, tmp_path / "plain.rdl")
    root = tmp_path / "rich.rdl"
    root.write_text(text, encoding="utf-8")
    return root


def test_a_game_without_subgames_compiles_as_before():
    """compile_file goes through load_tree; a file without `subgame` keeps its hashes (they are the same
    function of its text as before: no children, nothing appended)."""
    from rdsl.compiler.compile import compile_program, source_hash
    from rdsl.syntax.parser import load_program

    path = ROOT / "games" / "quiz.rdl"
    game, _, program = compile_file(path)
    assert game.children == () and game.model.subgames == () and game.program.invocations == ()
    alone, _ = compile_program(load_program(path))
    assert (game.source_hash, game.structure_hash) == (alone.source_hash, alone.structure_hash)
    assert game.source_hash == source_hash(program)


def test_the_rich_root_lowers_invocations_outcomes_afters_and_baselines(tmp_path):
    game, diags, _ = compile_file(_rich(tmp_path))
    assert [d.message for d in diags if d.is_error] == []
    m = game.model
    (child,) = game.children
    assert child.name == "plain" and [s.name for s in m.subgames] == ["p"]
    assert m.subgames[0].source_hash == child.source_hash and m.subgames[0].max_turns == 6
    # the outcome variables come after the game's own, the built-ins turns then ended
    outcomes = [(v.name, v.role, v.owner) for v in m.variables if v.role == "outcome"]
    assert outcomes == [("p.turns", "outcome", "game"), ("p.ended", "outcome", "game")]
    ended = next(v for v in m.variables if v.name == "p.ended")
    assert ended.domain.values == ("none", "goal", "limit") and ended.init == "none"
    turns = next(v for v in m.variables if v.name == "p.turns")
    assert (turns.domain.low, turns.domain.high) == (0, 6)
    # both expansions of Play(s: Size) invoke p, each with its binding; Close() invokes nothing
    labels = [a.label for a in m.system_acts]
    assert labels == ["Play(small)", "Play(big)", "Close()"]
    inv = game.program.invocations
    assert [None if v is None else (v.subgame, v.binds, v.limit, v.args) for v in inv] == [
        (0, (("s", "small"),), 4, ()), (0, (("s", "big"),), 4, ()), None]
    # `p.ended` in a rule is the root's variable
    rule = next(r for r in m.rules if 0 in r.acts)
    assert any(isinstance(n, I.Var) and n.name == "p.ended" for n in I.walk(rule.body))
    (belief,) = game.program.beliefs
    (after,) = belief.afters
    assert (after.node, after.subgame, after.values, after.states) == ("W", 0, ("well", "quit"), (1, 2))
    (baseline,) = game.program.baselines
    assert baseline.name == "first" and [acts for acts, _ in baseline.lines] == [(1,), (2,)]
    assert baseline.lines[1][1] is None and isinstance(baseline.lines[0][1], I.Binary)
    assert [path for path, _ in agents(game)] == ["", "p"]


def test_the_child_is_compiled_exactly_as_alone(tmp_path):
    game, _, _ = compile_file(_rich(tmp_path))
    alone, _, _ = compile_file(tmp_path / "plain.rdl")
    assert game.children[0] == alone
    assert (game.children[0].source_hash, game.children[0].structure_hash) == (alone.source_hash, alone.structure_hash)


def test_editing_a_child_changes_the_roots_hashes(tmp_path):
    root = _rich(tmp_path)
    before, _, _ = compile_file(root)
    child = tmp_path / "plain.rdl"
    child.write_text(child.read_text().replace("on system Finish() 5", "on system Finish() 6"))
    after, _, _ = compile_file(root)
    assert after.children[0].source_hash != before.children[0].source_hash
    assert after.source_hash != before.source_hash
    # a change of the child's structure (not only its numbers) moves the root's structure hash too
    child.write_text(child.read_text().replace("system Finish()\n", "system Finish()\nsystem Wait()\n"))
    moved, _, _ = compile_file(root)
    assert moved.structure_hash != after.structure_hash


def test_the_root_reads_only_the_outcomes_there_are(tmp_path):
    with pytest.raises(RdslError) as e:
        compile_file(_rich(tmp_path, RICH.replace("p.ended == goal then well", "p.endd == goal then well", 1)))
    (d,) = [d for d in e.value.diagnostics if d.is_error]
    assert d.code == "unknown-outcome" and "did you mean 'ended'?" in d.hint


def test_a_childs_error_is_in_its_own_file_with_its_line(tmp_path):
    root = _rich(tmp_path)
    child = tmp_path / "plain.rdl"
    child.write_text(child.read_text().replace("Step := done", "Step := dnoe"))
    with pytest.raises(RdslError) as e:
        compile_file(root)
    (d,) = [d for d in e.value.diagnostics if d.is_error]
    assert Path(d.span.file).resolve() == child.resolve() and d.span.line == 13
    assert e.value.sources.line(d.span.file, d.span.line).startswith("on system Finish()")


def test_the_loader_refuses_a_child_outside_the_tree_and_a_missing_one(tmp_path):
    inner = tmp_path / "inner"
    inner.mkdir()
    shutil.copy(PLAIN, tmp_path / "plain.rdl")
    (inner / "root.rdl").write_text(RICH.replace('"plain.rdl"', '"../plain.rdl"'))
    with pytest.raises(RdslError) as e:
        load_tree(inner / "root.rdl")
    (d,) = e.value.diagnostics
    assert d.code == "import-refused" and "cannot load the sub-game '../plain.rdl'" in d.message
    load_tree(inner / "root.rdl", import_path=(tmp_path,))  # allowed by --import-path
    (inner / "root.rdl").write_text(RICH.replace('"plain.rdl"', '"absent.rdl"'))
    with pytest.raises(RdslError) as e:
        load_tree(inner / "root.rdl")
    assert e.value.diagnostics[0].code == "import-missing"


def test_the_loader_bounds_the_depth(tmp_path):
    """A chain of sub-games one deeper than MAX_DEPTH is refused at the declaration that goes too deep."""
    head = PLAIN.read_text()
    for k in range(MAX_DEPTH + 2, 0, -1):  # g1 (the root) .. g6: g6 is MAX_DEPTH + 1 levels below g1
        body = head if k == MAX_DEPTH + 2 else head.replace("game plain", f"game g{k}\nsubgame c = \"g{k + 1}.rdl\"")
        (tmp_path / f"g{k}.rdl").write_text(body.replace("game plain", f"game g{k}"))
    with pytest.raises(RdslError) as e:
        load_tree(tmp_path / "g1.rdl")
    assert e.value.diagnostics[0].code == "limit" and f"{MAX_DEPTH} levels" in e.value.diagnostics[0].message
    tree = load_tree(tmp_path / "g2.rdl")
    assert len(tree.nodes()) == MAX_DEPTH + 1


def test_flat_counts_and_the_report_by_hand(tmp_path):
    """rich: 3 root states (3 forms of one state each), r_open allows the two expansions of Play, each invoking p
    (3 states, one per form); so flat = 3 + 1 * 2 * 3 = 9 relational. Propositional: 2 games x (Phase 3 x Last 3)
    x (Step 3) = 54, no robot-side parameter."""
    from rdsl.compiler.hierarchy import flat_counts
    from rdsl.compiler.summary import summary, summary_text

    game, _, program = compile_file(_rich(tmp_path))
    assert (game.relational_states, game.propositional_states) == (3, 9)
    assert (game.children[0].relational_states, game.children[0].propositional_states) == (3, 3)
    assert flat_counts(game) == (9, 54)
    info = summary(game, program, budget=8)
    assert [(a["name"], a["path"], a["relational_states"]) for a in info["agents"]] == [("rich", "", 3), ("p", "p", 3)]
    h = info["hierarchy"]
    assert (h["sum"], h["flat_relational"], h["flat_propositional"], h["flat_fits"]) == (6, 9, 54, False)
    assert h["why"] == ("over the budget of 8: the 3 states of 'p' repeat for each of 2 (state, act) contexts "
                        "that invoke it")
    assert info["invocations"] == [{"act": "Play(small)", "subgame": "p", "parameters": [], "within": 4},
                                   {"act": "Play(big)", "subgame": "p", "parameters": [], "within": 4}]
    text = summary_text(summary(game, program))
    assert "2 agents" in text and "the flat equivalent 9 relational, 54 propositional" in text
    assert "Play(small), Play(big) -> p (within 4)" in text
    assert "agents" not in summary(compile_file(PLAIN)[0])  # a single game's report is as it was


def test_save_and_load_a_hierarchy(tmp_path):
    from rdsl.compiler.game import CompiledGame, GameFileError

    game, _, _ = compile_file(_rich(tmp_path))
    out = game.save(tmp_path / "out")
    assert (out / "subgames" / "p" / "game.json").is_file()
    loaded = CompiledGame.load(out)
    assert loaded == game and loaded.children[0] == game.children[0]
    assert loaded.program.invocations == game.program.invocations
    # a child that is not the one the root was compiled with is refused
    other = tmp_path / "other.rdl"
    other.write_text(PLAIN.read_text().replace("Finish() 5", "Finish() 7"))
    compile_file(other)[0].save(out / "subgames" / "p")
    with pytest.raises(GameFileError, match="not the sub-game 'p'"):
        CompiledGame.load(out)


def test_an_after_value_may_name_the_states_of_a_node_written_in_place(tmp_path):
    """`node R: {none, well, poorly, quit}` declares no domain; its states are values of the `after` expression."""
    text = RICH.replace("node W: {none, well, quit} = [0.2, 0.4, 0.4]",
                        "node W: {none, well, quit} = [0.2, 0.4, 0.4]\n"
                        "    node R: {none, fine, poorly} given W = { none: 0.9 0.05 0.05  well: 0.1 0.6 0.3  "
                        "quit: 0.1 0.3 0.6 }\n    observe R after p: if p.turns < 3 then fine else poorly")
    game, _, _ = compile_file(_rich(tmp_path, text))
    after = next(a for a in game.program.beliefs[0].afters if a.node == "R")
    assert (after.values, after.states) == (("fine", "poorly"), (1, 2))
    with pytest.raises(RdslError) as e:
        compile_file(_rich(tmp_path, text.replace("else poorly", "else porly")))
    (d,) = [d for d in e.value.diagnostics if d.is_error]
    assert d.message == "'porly' is not a value of node 'R'" and d.hint == "did you mean 'poorly'?"


def test_unbind_reaches_a_child_by_its_name(tmp_path):
    """`--unbind p:Count` unbinds the child's field (its states and hash change, as they would alone); a name
    that is no sub-game is refused with the code `unbind`."""
    root = _rich(tmp_path)
    child = tmp_path / "plain.rdl"
    child.write_text(child.read_text().replace("predicate Step = {start, mid, done}",
                                               "predicate Step = {start, mid, done}\npredicate Count = 0 .. 3")
                     .replace("p_start := Step(start)", "p_start := Step(start) ∧ Count(value)"))
    bound, _, _ = compile_file(root)
    unbound, _, _ = compile_file(root, unbind=("p:Count",))
    alone, _, _ = compile_file(child, unbind=("Count",))
    assert (bound.children[0].relational_states, unbound.children[0].relational_states) == (6, 3)
    assert unbound.children[0].source_hash == alone.source_hash != bound.children[0].source_hash
    assert unbound.source_hash != bound.source_hash
    with pytest.raises(RdslError) as e:
        compile_file(root, unbind=("q:Count",))
    assert e.value.diagnostics[0].code == "unbind" and "no sub-game 'q'" in e.value.diagnostics[0].message


# ------------------------------------------------------------------ the HSMQ test's games (design §3.5)


def test_h_root_compiles_with_its_child_as_alone():
    from rdsl.compiler.hierarchy import flat_counts
    from rdsl.compiler.program import Invocation

    game, diags, _ = compile_file(GAMES / "h_root.rdl")
    assert diags == []
    (child,) = game.children
    assert child == compile_file(GAMES / "h_child.rdl")[0] and child.name == "h_child"
    assert [(s.name, s.game, s.max_turns) for s in game.model.subgames] == [("h_child", "h_child", 5)]
    # Play() invokes h_child with bonus = 2 (a number, the robot's side of the child) within its max_turns
    assert game.system_acts == ("Play()", "Skip()", "Close()", "Stay()")
    play = game.program.invocations[0]
    assert game.program.invocations[1:] == (None, None, None) and isinstance(play, Invocation)
    assert (play.subgame, play.binds, play.limit) == (0, (), 5)
    ((name, value),) = play.args
    assert name == "bonus" and isinstance(value, I.Const) and value.value == 2
    bonus = next(v for v in child.model.variables if v.name == "bonus")
    assert (bonus.role, bonus.owner, bonus.init) == ("param", "game", 0)
    # the root's outcome variables: the declared one, then turns and ended
    outcomes = [(v.name, v.domain.size) for v in game.model.variables if v.role == "outcome"]
    assert outcomes == [("h_child.paid", 6), ("h_child.turns", 6), ("h_child.ended", 3)]
    # flat: 3 root states + r_open's one state x Play's one invocation x 3 child states = 6; propositional
    # 2 games x Phase 3 x Step 3 x bonus's 6 values = 108
    assert flat_counts(game) == (6, 108)


def test_editing_h_child_changes_h_roots_hash(tmp_path):
    for name in ("h_root.rdl", "h_child.rdl"):
        shutil.copy(GAMES / name, tmp_path / name)
    before = compile_file(tmp_path / "h_root.rdl")[0]
    assert before.source_hash == compile_file(GAMES / "h_root.rdl")[0].source_hash  # no path in the hash
    child = tmp_path / "h_child.rdl"
    child.write_text(child.read_text().replace("6 + bonus", "7 + bonus"))
    after = compile_file(tmp_path / "h_root.rdl")[0]
    assert after.source_hash != before.source_hash and after.children[0].source_hash != before.children[0].source_hash


def test_the_language_server_checks_a_root_with_its_sub_games(tmp_path):
    from rdsl.faces.lsp.analysis import analyse

    root = _rich(tmp_path)
    a = analyse(str(root), root.read_text())
    assert a.errors == [] and a.game is not None and len(a.game.children) == 1
    a = analyse(str(root), RICH.replace("p.ended == goal then well", "p.endd == goal then well", 1))
    assert [d.code for d in a.errors] == ["unknown-outcome"]


def test_rdsl_compile_reports_and_saves_h_root(tmp_path, capsys):
    import json

    from rdsl.cli import main
    from rdsl.compiler.game import CompiledGame

    assert main(["compile", str(GAMES / "h_root.rdl"), "--json", "-o", str(tmp_path / "out")]) == 0
    info = json.loads(capsys.readouterr().out)
    assert [(a["name"], a["relational_states"], a["propositional_states"]) for a in info["agents"]] == [
        ("h_root", 3, 3), ("h_child", 3, 3)]
    assert {k: info["hierarchy"][k] for k in ("sum", "flat_relational", "flat_propositional", "flat_fits")} == {
        "sum": 6, "flat_relational": 6, "flat_propositional": 108, "flat_fits": True}
    assert info["invocations"] == [{"act": "Play()", "subgame": "h_child", "parameters": ["bonus"], "within": 5}]
    loaded = CompiledGame.load(tmp_path / "out")
    assert loaded.source_hash == info["source_hash"] and loaded.children[0].name == "h_child"
    assert main(["compile", str(GAMES / "h_root.rdl")]) == 0
    text = capsys.readouterr().out
    assert "hierarchy           2 agents" in text and "Play() -> h_child (bonus; within 5)" in text


def test_the_loader_bounds_the_games_of_a_tree(tmp_path):
    """The same file declared N times is N games; a tree of more than MAX_SUBGAMES is refused at the first
    declaration over it."""
    from rdsl.syntax.hierarchy import MAX_SUBGAMES

    shutil.copy(PLAIN, tmp_path / "plain.rdl")
    decls = "".join(f'subgame p{k} = "plain.rdl"\n' for k in range(MAX_SUBGAMES))  # root + 16 > 16
    (tmp_path / "wide.rdl").write_text(f"game wide\n{decls}" + PLAIN.read_text().split("\n", 2)[2])
    with pytest.raises(RdslError) as e:
        load_tree(tmp_path / "wide.rdl")
    (d,) = e.value.diagnostics
    assert d.code == "limit" and d.span.line == MAX_SUBGAMES + 1 and f"at most {MAX_SUBGAMES} games" in d.message
    body = PLAIN.read_text().split("\n", 2)[2]
    (tmp_path / "wide.rdl").write_text("game wide\n" + decls.rsplit("subgame", 1)[0] + body)
    assert len(load_tree(tmp_path / "wide.rdl").nodes()) == MAX_SUBGAMES


def test_a_tree_three_games_deep(tmp_path):
    """g1 -> g2 -> g3, each plain.rdl whose Go() invokes the next: agents in pre-order by path, hashes that
    cover the grandchild, and flat counts by hand: flat(g3) = 3, flat(g2) = 3 + 1 x 3 = 6, flat(g1) = 3 + 6 = 9;
    propositional 3 games x 3 x 3 x 3 = 81."""
    from rdsl.compiler.hierarchy import agents, flat_counts

    body = PLAIN.read_text()
    (tmp_path / "g3.rdl").write_text(body.replace("game plain", "game g3"))
    for k in (2, 1):
        text = body.replace("game plain", f"game g{k}\nsubgame c = \"g{k + 1}.rdl\"").replace(
            "system Go()\n", "system Go() invokes c within 3\n")
        (tmp_path / f"g{k}.rdl").write_text(text)
    game, diags, _ = compile_file(tmp_path / "g1.rdl")
    assert [d.message for d in diags] == []
    assert [(path, g.name) for path, g in agents(game)] == [("", "g1"), ("c", "g2"), ("c.c", "g3")]
    assert flat_counts(game) == (9, 81)
    before = game.source_hash
    (tmp_path / "g3.rdl").write_text(body.replace("game plain", "game g3").replace("Finish() 5", "Finish() 4"))
    assert compile_file(tmp_path / "g1.rdl")[0].source_hash != before
