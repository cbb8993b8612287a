"""The act pattern `_`: every act of its side, wherever act patterns are written."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rdsl.compiler.compile import compile_file
from rdsl.runtime.env import DialogueEnv
from rdsl.syntax import ast as A
from rdsl.syntax.parser import parse_text

from runtime_helpers import sys_act, user_act

FIXTURE = Path(__file__).parent / "fixtures" / "any_act.rdl"


def test_underscore_parses_to_the_any_act_pattern():
    mod = parse_text(FIXTURE.read_text(encoding="utf-8"), str(FIXTURE))
    allow = next(i for i in mod.items if isinstance(i, A.AllowDecl))
    assert allow.acts == (A.ActPattern(A.ANY_ACT, ()),)
    rules = [i for i in mod.items if isinstance(i, A.RuleDecl)]
    assert [p.name for r in rules for p in r.trigger.patterns] == ["_", "_", "Stop"]


def test_underscore_matches_every_act_of_its_side():
    g, _, _ = compile_file(FIXTURE)
    m = g.model
    assert np.array_equal(np.flatnonzero(g.mask[g.form_names.index("p1")]), np.arange(len(m.system_acts)))
    assert set(m.channels[0].carries) == set(range(len(m.user_acts)))
    on_system = [r for r in m.rules if r.trigger == "system" and len(r.acts) == len(m.system_acts)]
    on_user = [r for r in m.rules if r.trigger == "user"]
    assert len(on_system) == 1 and on_user[0].acts == tuple(range(len(m.user_acts)))
    assert [(side, acts) for side, acts, _ in m.reward.acts][0] == ("system", tuple(range(len(m.system_acts))))


def test_rules_responses_and_rewards_with_underscore_at_run_time():
    g, _, _ = compile_file(FIXTURE)
    env = DialogueEnv(g, noise=False)
    env.reset(0)
    _, r1, _ = env.step(sys_act(g, "Go()"))  # answered by `respond _`: Yes() twice
    assert env.history[-1].perceived == [user_act(g, "Yes()")] * 2
    assert r1 == -1 + 2 * 2
    _, r2, done = env.step(sys_act(g, "Stop()"))  # its own response comes first: No()
    assert env.history[-1].perceived == [user_act(g, "No()")]
    assert r2 == -1 + 2 and done
    assert env.ctx.vars == {"system_turns": 2, "heard_acts": 3}


def test_a_response_after_one_that_answers_everything_is_reported():
    text = FIXTURE.read_text(encoding="utf-8").replace(
        "    respond Stop() { say No() }\n", "").replace(
        "    }\n}\n\nchannel", "    }\n    respond Stop() { say No() }\n}\n\nchannel")
    g, warnings, _ = compile_file(FIXTURE, text=text)
    assert any("this response never runs" in w.message for w in warnings)
    assert not any("never runs" in w.message for w in compile_file(FIXTURE)[1])


def test_otherwise_after_a_catch_all_response_is_reported():
    text = FIXTURE.read_text(encoding="utf-8").replace(
        "    respond Stop() { say No() }\n", "    respond Stop() { say No() }\n    otherwise { say No() }\n")
    _, warnings, _ = compile_file(FIXTURE, text=text)
    assert [w.message for w in warnings if w.code == "shadowed"] == [
        "'otherwise' never runs: a 'respond' without 'when' answers every system act"]
    guarded = text.replace("    respond _ {", "    respond _ when heard_acts < 5 {")
    assert not [w for w in compile_file(FIXTURE, text=guarded)[1] if w.code == "shadowed"]
