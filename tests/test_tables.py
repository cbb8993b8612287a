"""Constant tables, `const t: Key -> Domain = {k: v, …}`, read as `t[k]`."""

from __future__ import annotations

from pathlib import Path

import pytest

from rdsl.compiler.compile import compile_file
from rdsl.diagnostics import RdslError
from rdsl.runtime.env import DialogueEnv
from rdsl.syntax import ast as A
from rdsl.syntax.parser import parse_text

from runtime_helpers import field, sys_act, user_act

FIXTURE = Path(__file__).parent / "fixtures" / "tables.rdl"


def value(g, env, name):
    i = field(g, name)
    return g.model.fields[i].domain.value(env.ctx.fields[i])


def test_a_table_parses_to_its_entries_in_order():
    mod = parse_text(FIXTURE.read_text(encoding="utf-8"), str(FIXTURE))
    tables = {t.name: t for t in mod.items if isinstance(t, A.TableDecl)}
    assert list(tables) == ["key", "options", "after", "hints"]
    assert [(e.key, e.value.id) for e in tables["key"].entries] == [("Capital", "A"), ("Planets", "B"), ("Spider", "C")]
    assert tables["options"].key.name == "Quiz" and isinstance(tables["options"].domain, A.RangeDomain)


def test_entries_are_read_by_field_by_variable_and_by_constant_key():
    g, _, _ = compile_file(FIXTURE)
    env = DialogueEnv(g, noise=False)
    env.reset(0)
    seen = []
    for _ in range(3):
        question = value(g, env, "Question")
        env.step(sys_act(g, "Ask()"))  # count := options[Question]; the user answers key[Question]
        seen.append((question, env.ctx.vars["count"], value(g, env, "Right")))
        env.step(sys_act(g, "Next()"))  # Question := after[Question]
    assert seen == [("Capital", 3, "yes"), ("Planets", 4, "yes"), ("Spider", 3, "yes")]
    assert value(g, env, "Question") == "Capital" and env.done


def test_a_wrong_answer_in_a_hint_list_still_counts():
    """`o in hints[Question]`: Planets has hints [B, C], so the answer C is right there."""
    g, _, _ = compile_file(FIXTURE)
    env = DialogueEnv(g, noise=False)
    env.reset(0)
    env.step(sys_act(g, "Ask()"))
    env.step(sys_act(g, "Next()"))
    env.step(sys_act(g, "Ask()"), user_acts=[user_act(g, "Answer(C)")])
    assert value(g, env, "Question") == "Planets" and value(g, env, "Right") == "yes"
    env.step(sys_act(g, "Next()"))
    env.step(sys_act(g, "Ask()"), user_acts=[user_act(g, "Answer(A)")])
    assert value(g, env, "Question") == "Spider" and value(g, env, "Right") == "no"


def test_a_variable_key_and_a_constant_key():
    text = FIXTURE.read_text(encoding="utf-8").replace(
        "var rounds: 0 .. 3 = 0", "var rounds: 0 .. 3 = 0\nvar q: Quiz = Spider").replace(
        "    count := options[Question]", "    count := options[q] + options[Capital] - 3")
    g, _, _ = compile_file(FIXTURE, text=text)
    env = DialogueEnv(g, noise=False)
    env.reset(0)
    env.step(sys_act(g, "Ask()"))
    assert env.ctx.vars["count"] == 3  # options[Spider] + options[Capital] - 3


def test_a_key_field_over_another_enumeration_reads_by_value():
    """A field whose domain lists some of the keys, in another order, cannot index the table by
    its value index: the general lookup reads by value."""
    text = FIXTURE.read_text(encoding="utf-8").replace(
        "predicate Question = Quiz",
        "domain Some = {Spider, Capital}\npredicate Question = Quiz\npredicate Pick = Some").replace(
        "    count := options[Question]", "    count := options[Pick]\n    Pick := Capital")
    g, _, _ = compile_file(FIXTURE, text=text)
    env = DialogueEnv(g, noise=False)
    env.reset(0)  # Pick starts at Spider: options[Spider] is 3
    env.step(sys_act(g, "Ask()"))
    assert env.ctx.vars["count"] == 3 and value(g, env, "Pick") == "Capital"
    env.step(sys_act(g, "Next()"))
    env.step(sys_act(g, "Ask()"))
    assert env.ctx.vars["count"] == 3  # options[Capital]
    other = text.replace("domain Some = {Spider, Capital}", "domain Some = {Spider, Capital, Moon}")
    with pytest.raises(RdslError, match="'Pick' can be 'Moon', which 'options' has no entry for"):
        compile_file(FIXTURE, text=other)


def test_an_entry_named_like_a_variable_is_the_value_when_the_domain_has_it():
    """Entries are constants, as `const` values are: `B` is Option's B, though a variable is named B."""
    text = FIXTURE.read_text(encoding="utf-8").replace("var rounds: 0 .. 3 = 0",
                                                       "var rounds: 0 .. 3 = 0\nvar B: Option = A")
    g, warnings, _ = compile_file(FIXTURE, text=text)
    key = next(i for i in parse_text(text).items if isinstance(i, A.TableDecl) and i.name == "key")
    assert [e.value.id for e in key.entries] == ["A", "B", "C"]
    assert any(w.code == "hidden-value" for w in warnings)
