"""The lowering stage: one immutable program per game, saved with it, run by both backends."""

from __future__ import annotations

import dataclasses
import gc
import json

import pytest

from rdsl.compiler.game import CompiledGame, GameFileError
from rdsl.compiler.program import Program, lower
from rdsl.runtime import evaluate, interpreter
from rdsl.runtime.env import DialogueEnv
from rdsl.semantics import ir as I

from runtime_helpers import ARM, ROOT, game, game_from_text

SHIPPED = sorted((ROOT / "games").glob("*.rdl"))
OLD_OPS = {"const", "sym", "var", "local", "field", "belief", "bin", "if", "call", "assign_fields", "say"}


def program_nodes(p: Program) -> list[I.Node]:
    """Every IR node in a program: its rules, user model, reward and belief starts."""
    roots = [h.when for r in (p.rules.on_system, p.rules.on_user, p.rules.on_turn, p.rules.on_start,
                              p.user.responses) for h in r] + [h.body for h in p.rules.on_system + p.user.responses]
    roots += [h.body for h in p.rules.on_user + p.rules.on_turn + p.rules.on_start]
    roots += [p.user.otherwise, p.user.on_start, p.reward.turn, p.reward.goal]
    roots += [(b.condition, b.value) for b in p.reward.becomes] + [a.value for a in p.reward.acts]
    roots += [b.start for b in p.beliefs]
    return [n for root in roots if root is not None for n in I.walk(root)]


def no_positional_tuples(x, path="program"):
    """No ('op', ...) tuple anywhere: IR is read by field name."""
    if isinstance(x, tuple):
        assert not (x and isinstance(x[0], str) and x[0] in OLD_OPS and len(x) > 1
                    and any(isinstance(y, tuple) for y in x[1:])), f"{path}: {x!r:.80}"
        for k, y in enumerate(x):
            no_positional_tuples(y, f"{path}[{k}]")
    elif dataclasses.is_dataclass(x) and not isinstance(x, type):
        for f in dataclasses.fields(x):
            no_positional_tuples(getattr(x, f.name), f"{path}.{f.name}")


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_expression_is_a_typed_node_with_its_place(path):
    from rdsl.compiler.compile import compile_file

    g, _, program = compile_file(path)
    nodes = program_nodes(g.program)
    assert len(nodes) > 50
    assert all(isinstance(n, I.NODE_TYPES) for n in nodes)
    no_positional_tuples(g.program)
    for n in nodes:  # each span is in the game's own text and starts where the node's text does
        assert n.span.file in program.sources.texts, n
        line = program.sources.texts[n.span.file].splitlines()[n.span.line - 1]
        assert 1 <= n.span.column <= len(line) + 1, n


def test_the_program_holds_the_tables_the_runtime_reads():
    g = game("arm")
    p, m = g.program, g.model
    assert p.rules.on_system and all(h.acts for h in p.rules.on_system)
    assert [h.body for h in p.rules.on_system] == [r.body for r in m.rules if r.trigger == "system"]
    assert p.max_turns == int(dict(m.learning)["max_turns"][0])
    assert p.setting("gamma") == dict(m.learning)["gamma"][0]
    acts = p.user_acts
    for ch in p.channels:
        for u in ch.carries:  # misheard as a sibling of the same name where there is one
            siblings = [v for v in ch.carries if v != u and acts[v].name == acts[u].name]
            assert list(ch.confusions[u]) == (siblings or [v for v in ch.carries if v != u])
        assert all(ch.confusions[u] == () for u in range(len(acts)) if u not in ch.carries)
    assert p.forms.order == tuple(g.space.order) and p.forms.goal == m.goal


def test_the_program_is_saved_with_the_game_and_read_back_with_its_spans(tmp_path):
    g = game("arm")
    g.save(tmp_path)
    doc = json.loads((tmp_path / "game.json").read_text())
    assert doc["program"]["@"] == "Program"
    back = CompiledGame.load(tmp_path)
    assert back.program == g.program
    spans = [n.span for n in program_nodes(g.program)]
    assert [n.span for n in program_nodes(back.program)] == spans
    assert all(s.line > 0 for s in spans)


def test_a_program_that_does_not_match_its_model_is_refused(tmp_path):
    g = game("arm")
    g.save(tmp_path)
    path = tmp_path / "game.json"
    doc = json.loads(path.read_text())
    doc["program"]["max_turns"] += 1
    path.write_text(json.dumps(doc))
    with pytest.raises(GameFileError, match=r"game\.json: the program does not match the model"):
        CompiledGame.load(tmp_path)


def test_lowering_is_pure_and_equal_for_equal_models():
    g = game("arm")
    assert lower(g.model, g.space) == g.program
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.program.max_turns = 3  # type: ignore[misc]


def test_environments_share_one_interpreter_and_compile_nothing(monkeypatch):
    """A DialogueEnv holds one dialogue: the closures and tables are built once per game."""
    g = game_from_text("shared", ARM.read_text())
    first = DialogueEnv(g, trace=False)
    built = []
    monkeypatch.setattr(evaluate.Compiler, "expr", lambda self, node: built.append(node))
    monkeypatch.setattr(evaluate.Compiler, "block", lambda self, block: built.append(block))
    envs = [DialogueEnv(g, channels, trace=False) for channels in ("joint", "speech", "gesture")]
    assert built == []
    assert all(e.run is first.run for e in envs)
    assert first.trackers["heard"] is not envs[0].trackers["heard"]  # the beliefs are each dialogue's own
    assert first.trackers["heard"].net is envs[0].trackers["heard"].net  # their networks are the game's


def test_an_interpreter_goes_with_its_game():
    g = game_from_text("transient", ARM.read_text())
    DialogueEnv(g, trace=False)
    key = id(g)
    assert key in interpreter._BUILT
    del g
    gc.collect()
    assert key not in interpreter._BUILT


def test_environments_of_one_game_give_the_same_dialogues_as_before_sharing():
    """Sharing the interpreter changes nothing: a second env replays the first's dialogue exactly."""
    g = game("arm")
    runs = []
    for _ in range(2):
        env = DialogueEnv(g, trace=True)
        s = env.reset(11)
        total = 0.0
        for _ in range(30):
            act = int(env.allowed()[0])
            s, r, done = env.step(act)
            total += r
            if done:
                break
        runs.append((s, total, [(t.said, t.perceived) for t in env.history]))
    assert runs[0] == runs[1]
