"""DialogueEnv: reset/step dynamics on small hand-written games (tests/games) and the arm game."""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np
import pytest

from rdsl.runtime.env import DialogueEnv, parse_channels
from rdsl.runtime.evaluate import GameRuntimeError

from runtime_helpers import (
    GAMES,
    field,
    form,
    game,
    game_from_text,
    likelihood,
    star_posterior,
    sys_act,
    user_act,
    value_index,
)


def confirm_state(g, colour: str, asked: int) -> int:
    return g.space.encode(form(g, "confirm"),
                          [value_index(g, "Answer.colour", colour), value_index(g, "Answer.asked", asked)])


# --------------------------------------------------------------------------- det: every transition predictable


def test_reset_gives_the_initial_state():
    g = game("det")
    env = DialogueEnv(g)
    state = env.reset(0)
    assert state == env.state == g.space.encode(form(g, "ask"), [])
    assert g.form_names[env.form] == "ask"
    assert env.describe_fields() == "Phase(asking) ∧ Answer(none, 0)"
    assert env.variables() == {"asks": 0, "last": "none", "silences": 0}
    assert env.turns == 0 and not env.done and not env.truncated and env.history == []
    assert [g.system_acts[a] for a in env.allowed()] == ["Ask()"]
    assert env.mask.tolist() == [True, False, False]
    assert env.max_turns == 5  # from the learning block


def test_deterministic_dialogue_every_transition_field_and_reward():
    g = game("det")
    env = DialogueEnv(g)
    env.reset(0)
    say_green, yes, quiet = user_act(g, "Say(green)"), user_act(g, "Yes()"), user_act(g, "Quiet()")

    # Ask: system rule (Phase, asks), user answers Say(green), user rule (last), turn rule (Answer)
    state, reward, done = env.step(sys_act(g, "Ask()"))
    assert (state, reward, done) == (confirm_state(g, "green", 1), -1.0, False)
    assert env.describe_fields() == "Phase(confirming) ∧ Answer(green, 1)"
    assert env.variables() == {"asks": 1, "last": "green", "silences": 0}
    assert [g.system_acts[a] for a in env.allowed()] == ["Retry()", "Confirm()"]
    rec = env.history[-1]
    assert rec.said == [say_green] and rec.perceived == [say_green]
    assert [(r.channel, r.said, r.heard, r.confidence, r.position) for r in rec.recognitions] == [
        (0, say_green, say_green, 0.9, 0)]
    assert rec.reward == -1.0 and rec.act == sys_act(g, "Ask()") and rec.form == form(g, "ask")

    # Retry: turn reward -1 and act reward -2; the user says nothing, so silence is perceived
    state, reward, done = env.step(sys_act(g, "Retry()"))
    assert (state, reward, done) == (g.space.encode(form(g, "ask"), []), -3.0, False)
    assert env.describe_fields() == "Phase(asking) ∧ Answer(green, 1)"  # the turn rule did not fire
    assert env.variables()["silences"] == 1  # the silence act's rule fired
    assert env.history[-1].said == [] and env.history[-1].recognitions == []

    state, reward, done = env.step(sys_act(g, "Ask()"))
    assert (state, reward, done) == (confirm_state(g, "green", 2), -1.0, False)

    # Confirm reaches the goal: turn reward -1 plus goal reward 10 + asks
    state, reward, done = env.step(sys_act(g, "Confirm()"))
    assert (reward, done) == (-1.0 + 10 + 2, True)
    assert g.form_names[env.form] == "end" and not env.truncated
    assert env.history[-1].said == [yes] and env.history[-1].perceived == [yes]
    assert env.turns == 4 and len(env.history) == 4
    assert quiet not in env.history[-1].perceived
    with pytest.raises(RuntimeError):
        env.step(sys_act(g, "Ask()"))


def test_silence_is_recorded_as_perceived():
    g = game("det")
    env = DialogueEnv(g)
    env.reset(0)
    env.step(sys_act(g, "Ask()"))
    env.step(sys_act(g, "Retry()"))
    assert env.variables()["silences"] == 1
    assert env.history[-1].perceived == [user_act(g, "Quiet()")]


def test_range_field_saturates_instead_of_crashing():
    g = game("det")
    env = DialogueEnv(g, max_turns=20)
    env.reset(0)
    for _ in range(5):
        env.step(sys_act(g, "Ask()"))
        env.step(sys_act(g, "Retry()"))
    env.step(sys_act(g, "Ask()"))
    assert env.variables()["asks"] == 6
    assert env.state == confirm_state(g, "green", 3)  # Answer.asked is 0 .. 3


def test_truncation_at_max_turns():
    g = game("det")
    env = DialogueEnv(g)  # max_turns 5 from the game
    env.reset(0)
    rewards = []
    for label in ["Ask()", "Retry()", "Ask()", "Retry()"]:
        _, r, done = env.step(sys_act(g, label))
        rewards.append(r)
        assert not done and not env.truncated
    _, r, done = env.step(sys_act(g, "Ask()"))
    assert done and env.truncated and env.turns == 5
    assert rewards + [r] == [-1.0, -3.0, -1.0, -3.0, -1.0]  # no goal reward on truncation
    with pytest.raises(RuntimeError):
        env.step(sys_act(g, "Confirm()"))
    short = DialogueEnv(g, max_turns=2)
    short.reset(0)
    short.step(sys_act(g, "Ask()"))
    assert short.step(sys_act(g, "Retry()"))[2] and short.truncated


def test_reaching_the_goal_on_the_last_turn_is_not_truncation():
    g = game("det")
    env = DialogueEnv(g, max_turns=2)
    env.reset(0)
    env.step(sys_act(g, "Ask()"))
    _, r, done = env.step(sys_act(g, "Confirm()"))
    assert done and not env.truncated and r == 10.0


def test_masked_act_raises_value_error_and_leaves_the_state():
    g = game("det")
    env = DialogueEnv(g)
    env.reset(0)
    for bad in (sys_act(g, "Confirm()"), sys_act(g, "Retry()"), -1, len(g.system_acts)):
        with pytest.raises(ValueError):
            env.step(bad)
    assert env.turns == 0 and env.history == [] and g.form_names[env.form] == "ask"
    env.step(sys_act(g, "Ask()"))
    with pytest.raises(ValueError):
        env.step(sys_act(g, "Ask()"))
    assert env.turns == 1


def test_step_before_reset_raises():
    env = DialogueEnv(game("det"))
    with pytest.raises(RuntimeError):
        env.step(0)


def test_reset_starts_over():
    g = game("det")
    env = DialogueEnv(g)
    env.reset(0)
    env.step(sys_act(g, "Ask()"))
    env.step(sys_act(g, "Retry()"))
    assert env.reset(1) == g.space.encode(form(g, "ask"), [])
    assert env.variables() == {"asks": 0, "last": "none", "silences": 0}
    assert env.describe_fields() == "Phase(asking) ∧ Answer(none, 0)" and env.turns == 0


def test_no_form_holds_is_a_game_runtime_error():
    text = """game noform
predicate Phase = {a, b, c}
fa := Phase(a)
fc := Phase(c)
goal fc
system Go()
allow fa: Go()
on system Go() { Phase := b }
"""
    g = game_from_text("noform", text)
    env = DialogueEnv(g)
    env.reset(0)
    with pytest.raises(GameRuntimeError, match="no logical form holds"):
        env.step(0)


# --------------------------------------------------------------------------- misheard: choose, coherence, routing


def run_turns(env, act: int, n: int, seed: int):
    env.max_turns = n + 1
    env.reset(seed)
    for _ in range(n):
        env.step(act)
    return env.history


def test_user_choose_and_coherence_frequencies():
    g = game("misheard")
    env = DialogueEnv(g)
    n = 20_000
    history = run_turns(env, sys_act(g, "Ask()"), n, seed=11)
    assert all(len(r.said) == 1 for r in history)
    counts = Counter(g.user_acts[r.said[0]] for r in history)
    coherence, k = 0.75, len(g.user_acts)
    noise = (1 - coherence) / k
    expected = {"Say(red)": coherence * 0.2 + noise, "Yes()": coherence * 0.3 + noise, "Hum()": coherence * 0.5 + noise,
                "Say(green)": noise, "Say(blue)": noise, "No()": noise}
    for act, p in expected.items():
        sd = (p * (1 - p) / n) ** 0.5
        assert abs(counts[act] / n - p) < 5 * sd, (act, counts[act] / n, p)


def test_error_one_routes_to_same_named_acts_with_fixed_confidence():
    g = game("misheard")
    env = DialogueEnv(g)
    history = run_turns(env, sys_act(g, "Ask()"), 3000, seed=3)
    ear, eye = 0, 1
    says = {user_act(g, f"Say({c})") for c in ("red", "green", "blue")}
    yes, no, hum = user_act(g, "Yes()"), user_act(g, "No()"), user_act(g, "Hum()")
    heard_for_yes, heard_for_say = Counter(), Counter()
    for rec in history:
        u = rec.said[0]
        recs = {r.channel: r for r in rec.recognitions}
        if u == hum:
            assert recs == {} and rec.perceived == [hum]  # carried by no channel: perceived as said
            continue
        r = recs[ear]
        assert r.heard != u and r.confidence == 0.3  # always wrong, always the wrong confidence
        if u in says:
            assert r.heard in says  # a same-named act
            heard_for_say[(u, r.heard)] += 1
            assert set(recs) == {ear} and rec.perceived == [r.heard]
        elif u == yes:
            assert r.heard in says | {no}  # no other Yes(): any other act the ear carries
            heard_for_yes[r.heard] += 1
            assert recs[eye].heard == yes and recs[eye].confidence == 0.8
            assert rec.perceived == [yes]  # the more confident channel wins
        else:
            assert u == no and r.heard in says | {yes}
            assert rec.perceived == [r.heard]
    assert set(heard_for_yes) == says | {no}
    # Say(red) is heard as Say(green) and Say(blue) about equally often
    red, green, blue = (user_act(g, f"Say({c})") for c in ("red", "green", "blue"))
    a, b = heard_for_say[(red, green)], heard_for_say[(red, blue)]
    assert a > 100 and b > 100 and abs(a - b) / (a + b) < 0.15


def test_perceived_acts_fire_user_rules():
    g = game("misheard")
    env = DialogueEnv(g, max_turns=500)
    env.reset(5)
    heard = field(g, "Heard")
    dom = g.model.fields[heard].domain
    for _ in range(400):
        before = env.ctx.fields[heard]
        env.step(sys_act(g, "Ask()"))
        rec = env.history[-1]
        p = g.user_acts[rec.perceived[0]]
        value = dom.value(env.ctx.fields[heard])
        if p == "Hum()":
            assert env.ctx.fields[heard] == before
        elif p.startswith("Say("):
            assert value == p[4:-1]
        else:
            assert value == p[:-2].lower()
        expected_form = "ask" if value == "nothing" else "got"
        assert g.form_names[env.form] == expected_form


# --------------------------------------------------------------------------- channel statistics


def test_channel_error_rates_and_confidence_distributions():
    g = game("chained")  # voice: error 0.2, hand: error 0.3; Beta(5, 2) right, Beta(2, 5) wrong
    env = DialogueEnv(g, max_turns=200)
    ask, stop = sys_act(g, "Ask()"), sys_act(g, "Stop()")
    env.reset(2024)
    recs = []
    while len(recs) < 2 * 3 * 7000:
        env.reset(None)  # continue the same stream
        for _ in range(150):
            env.step(ask)
        recs += [r for t in env.history for r in t.recognitions]
        env.step(stop)
    voice, hand = g.model.channels[0].name, g.model.channels[1].name
    assert (voice, hand) == ("voice", "hand")
    for ci, error in ((0, 0.2), (1, 0.3)):
        mine = [r for r in recs if r.channel == ci]
        assert len(mine) >= 20_000
        wrong = np.array([r.heard != r.said for r in mine])
        assert abs(wrong.mean() - error) < 0.02
        conf = np.array([r.confidence for r in mine])
        assert abs(conf[~wrong].mean() - 5 / 7) < 0.01  # Beta(5, 2)
        assert abs(conf[wrong].mean() - 2 / 7) < 0.01  # Beta(2, 5)
        assert abs(conf[~wrong].var() - 10 / (49 * 8)) < 0.005
        assert 0 < conf.min() and conf.max() < 1
        # mistakes go to the other colours, uniformly
        red = user_act(g, "Say(red)")
        mistaken = Counter(g.user_acts[r.heard] for r in mine if r.said == red and r.heard != red)
        assert set(mistaken) == {"Say(green)", "Say(blue)"}
        assert abs(mistaken["Say(green)"] / sum(mistaken.values()) - 0.5) < 0.05


def test_every_said_act_reaches_every_carrying_channel_in_order():
    g = game("chained")
    env = DialogueEnv(g)
    env.reset(1)
    env.step(sys_act(g, "Ask()"))
    rec = env.history[-1]
    assert [g.user_acts[u] for u in rec.said] == ["Say(red)", "Say(blue)", "Say(green)"]
    assert [(r.position, r.channel, r.said) for r in rec.recognitions] == [
        (p, c, rec.said[p]) for p in range(3) for c in (0, 1)]
    # the perceived act of each position is the recognition with the highest confidence
    for p in range(3):
        best = max((r for r in rec.recognitions if r.position == p), key=lambda r: r.confidence)
        assert rec.perceived[p] == best.heard


# --------------------------------------------------------------------------- seeds


def random_dialogue(env, seed: int, policy_seed: int):
    """A random policy that does not give up (it avoids the act that ends the game early)."""
    rng = np.random.default_rng(policy_seed)
    give_up = env.game.system_acts.index("Acknowledgement(NoPlay)")
    env.reset(seed)
    done = False
    while not done:
        acts = [a for a in env.allowed() if a != give_up]
        _, _, done = env.step(int(acts[rng.integers(len(acts))]))
    return [dataclasses.astuple(r) for r in env.history]


def test_same_seed_gives_identical_histories():
    g = game("arm")
    a = [random_dialogue(DialogueEnv(g), seed, 7) for seed in (0, 1)]
    env = DialogueEnv(g)
    b = [random_dialogue(env, seed, 7) for seed in (0, 1)]
    assert a == b
    assert a[0] != a[1]
    assert len(a[0]) > 10
    assert sum(len(t[4]) for t in a[0]) > 10  # the channels recognised things


def test_reset_accepts_a_generator():
    g = game("arm")
    x = DialogueEnv(g)
    y = DialogueEnv(g)
    x.reset(np.random.default_rng(42))
    y.reset(42)
    assert x.rng.random() == y.rng.random()


# --------------------------------------------------------------------------- channel subsets


def test_parse_channels():
    g = game("slots")
    assert parse_channels(g, None) == parse_channels(g, "joint") == parse_channels(g, "all") == frozenset({0, 1})
    assert parse_channels(g, "voice") == frozenset({0})
    assert parse_channels(g, "hand") == frozenset({1})
    assert parse_channels(g, "voice, hand") == frozenset({0, 1})
    with pytest.raises(ValueError, match="voice, hand"):
        parse_channels(g, "speech")


def noisy_slots():
    text = (GAMES / "slots.rdl").read_text()
    text = text.replace("error 0.0\n    confidence Fixed(0.9) right, Fixed(0.5) wrong",
                        "error 0.2\n    confidence Beta(5, 2) right, Beta(2, 5) wrong")
    text = text.replace("error 0.0\n    confidence Fixed(0.6) right, Fixed(0.5) wrong",
                        "error 0.3\n    confidence Beta(5, 2) right, Beta(2, 5) wrong")
    assert text.count("Beta(5, 2)") == 2
    return game_from_text("slots", text)


def test_channel_subsets_change_beliefs_not_perception():
    g = noisy_slots()
    spec = g.model.beliefs[0]
    plan = ["Ask()", "More()", "Restart()", "More()", "More()"]
    runs = {}
    for spec_name in ("joint", "voice", "hand"):
        env = DialogueEnv(g, spec_name)
        env.reset(99)
        for label in plan:
            env.step(sys_act(g, label))
        runs[spec_name] = ([(r.said, r.recognitions, r.perceived) for r in env.history],
                           env.trackers["heard"].posteriors())
    # the same perception whatever the beliefs use
    assert runs["joint"][0] == runs["voice"][0] == runs["hand"][0]
    history = runs["joint"][0]
    colour = {user_act(g, f"Say({c})"): i for i, c in enumerate(("none", "red", "green")) if c != "none"}
    node = {0: "Voice", 1: "Hand"}
    for spec_name, enabled in (("joint", {0, 1}), ("voice", {0}), ("hand", {1})):
        slots = [[], [], []]
        # after Restart (turn 2, start 0) the acts fill slots 0..2; each More (start 2) adds to slot 2
        for turn, start in ((2, 0), (3, 2), (4, 2)):
            for r in history[turn][1]:
                if r.channel in enabled:
                    slots[start + r.position].append((node[r.channel], likelihood(3, colour[r.heard], r.confidence)))
        posts = runs[spec_name][1]
        for i in range(3):
            np.testing.assert_allclose(posts[i], star_posterior(spec, slots[i]), rtol=0, atol=1e-12)
    assert not np.allclose(runs["voice"][1][2], runs["hand"][1][2])


def test_channel_subset_on_the_arm_game_feeds_only_its_channel():
    g = game("arm")
    for spec, node in (("speech", "Speech"), ("gesture", "Gesture")):
        env = DialogueEnv(g, spec)
        rng = np.random.default_rng(0)
        env.reset(3)
        done = False
        while not done and env.turns < 40:
            acts = env.allowed()
            _, _, done = env.step(int(acts[rng.integers(len(acts))]))
        t = env.trackers["heard"]
        assert set(t.routes) == {[c.name for c in g.model.channels].index(spec)}
        assert {n for route in t.routes.values() for n, _, _ in route.values()} == {node}


SWAP = """
game swap
domain K = {A, B}
predicate Pair(x: K, y: K)
predicate Phase = {start, done}
p1 := Phase(start)
p2 := Phase(done)
goal p2
system Swap() "Swap."
system Stop() "Stop."
allow p1: Swap(), Stop()
on start { Pair := (A, B) }
on system Swap() { Pair := (Pair.y, Pair.x) }
on system Stop() { Phase := done }
"""


def test_a_tuple_assignment_reads_every_part_before_writing():
    from runtime_helpers import game_from_text

    g = game_from_text("swap", SWAP)
    env = DialogueEnv(g, noise=False)
    env.reset(0)
    x, y = field(g, "Pair.x"), field(g, "Pair.y")
    env.step(sys_act(g, "Swap()"))
    assert [g.model.fields[i].domain.values[env.ctx.fields[i]] for i in (x, y)] == ["B", "A"]
