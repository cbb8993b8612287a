"""A domain written in place wherever docs/language.md says a domain may stand (issue 14, item 6): a
belief's domain and its nodes' domains too, with the same meaning as a named one."""

from __future__ import annotations

from pathlib import Path

import pytest

from rdsl.compiler.compile import compile_file
from rdsl.diagnostics import RdslError
from rdsl.runtime.agent import Settings
from rdsl.runtime.train import train
from rdsl.syntax.format import format_text

GAME = Path(__file__).parent / "games" / "one_eye.rdl"
NAMED = GAME.read_text()
INLINE = NAMED.replace("    node True: Obs = [0.1, 0.5, 0.3, 0.1]",
                      "    node True: {none, red, green, blue} = [0.1, 0.5, 0.3, 0.1]") \
              .replace("belief heard: Colours {", "belief heard: Colour[..2] {")


def test_a_belief_and_its_nodes_take_domains_written_in_place():
    assert INLINE != NAMED and "node True: {none, red, green, blue}" in INLINE
    named, inline = compile_file(GAME)[0], compile_file(GAME, text=INLINE)[0]
    a, b = named.model.beliefs[0], inline.model.beliefs[0]
    assert a.nodes == b.nodes and a.slots == b.slots and a.element.values == b.element.values
    settings = Settings.from_game(named)
    assert train(named, settings, seed=2).rewards.tolist() == train(inline, settings, seed=2).rewards.tolist()


def test_the_formatter_keeps_them_in_place():
    assert format_text(INLINE, "x.rdl") == INLINE


def test_a_node_domain_written_in_place_is_checked_as_a_named_one():
    bad = INLINE.replace("node True: {none, red, green, blue}", "node True: Colour[2]")
    with pytest.raises(RdslError) as e:
        compile_file(GAME, text=bad)
    assert any("a network node takes an enumeration or a range; 'True' is not one" in d.message
               for d in e.value.diagnostics)
