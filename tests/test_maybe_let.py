"""`maybe P { … } else { … }` and `let NAME = EXPR` (issue 14, item 4): their meaning on both backends,
their scope, and their round trip through the formatter."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rdsl.compiler.compile import compile_file
from rdsl.diagnostics import RdslError
from rdsl.runtime.agent import Settings
from rdsl.runtime.draws import Draws
from rdsl.runtime.env import DialogueEnv
from rdsl.runtime.train import train
from rdsl.syntax.format import format_text
from rdsl.syntax.parser import parse_text

GAME = Path(__file__).parent / "games" / "maybe_let.rdl"


def test_maybe_takes_its_first_block_with_its_probability():
    game = compile_file(GAME)[0]
    env = DialogueEnv(game, max_turns=10**5, trace=True)  # one long dialogue of 20,000 turns
    env.reset(Draws(np.random.default_rng(4)))
    ask, mood = game.system_acts.index("Ask()"), [f.label for f in game.model.fields].index("Mood")
    excited = game.model.fields[mood].domain.index("excited")
    hits = n = 0
    for _ in range(20_000):
        if env.done:
            env.reset(Draws(np.random.default_rng(n)))
        env.step(ask)
        n += 1
        hits += env.ctx.fields[mood] == excited
    assert abs(hits / n - 0.3) < 0.02  # maybe 0.3 { Mood := excited } else { Mood := calm }


def test_let_reads_where_it_stands_and_is_seen_by_what_follows():
    game = compile_file(GAME)[0]
    env = DialogueEnv(game, max_turns=100, trace=True)
    env.reset(Draws(np.random.default_rng(0)))
    env.step(game.system_acts.index("Ask()"))  # let left = patience - 1; patience := left
    assert env.ctx.vars["patience"] == 4
    env.step(game.system_acts.index("Cheer()"))  # let boost = …; let total = patience + boost
    assert env.ctx.vars["patience"] in (5, 6)


def test_both_backends_give_the_same_bytes():
    game = compile_file(GAME)[0]
    a = train(game, Settings.from_game(game), seed=3, backend="interp")
    b = train(game, Settings.from_game(game), seed=3, backend="compiled")
    assert a.rewards.tolist() == b.rewards.tolist() and a.agent.q == b.agent.q


def test_the_formatter_keeps_them():
    text = GAME.read_text()
    assert format_text(text, str(GAME)) == text  # the fixture is canonical
    one_line = text.replace("maybe 0.3 {\n        Mood := excited\n    } else {\n        Mood := calm\n    }",
                            "maybe 0.3 { Mood := excited } else { Mood := calm }")
    assert one_line != text and format_text(one_line, "x.rdl") == text
    assert parse_text(format_text(one_line, "x.rdl"), "x.rdl") == parse_text(text, "x.rdl")


@pytest.mark.parametrize("body, message", [
    ("let x = 1  let x = 2  Phase := done", "'x' is already a local name here"),
    ("let Mood = 1  Phase := done", "'let Mood' would hide the predicate 'Mood'"),
    ("maybe -0.5 { Phase := done }", "the probability -0.5 must lie in [0, 1]"),
])
def test_mistakes_are_diagnostics(body, message):
    text = GAME.read_text().replace("on system Stop() { Phase := done }", f"on system Stop() {{ {body} }}")
    with pytest.raises(RdslError) as e:
        compile_file(GAME, text=text)
    assert any(message in d.message for d in e.value.diagnostics)


def test_maybe_and_let_are_not_reserved_where_a_name_stands():
    # the contextual lexer reads them as keywords only where a statement may start
    text = GAME.read_text().replace("{calm, excited}", "{calm, excited, maybe, let}")
    assert "maybe, let}" in text
    game = compile_file(GAME, text=text)[0]
    assert game.model.fields[[f.label for f in game.model.fields].index("Mood")].domain.values[-2:] == ("maybe", "let")
