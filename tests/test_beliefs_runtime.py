"""BeliefTracker at run time: pgmpy's exact inference as the reference, the star shortcut,
slot alignment (`start`), accumulation, `reset`, and the estimate and score in the state."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from rdsl.runtime.beliefs import BeliefTracker
from rdsl.runtime.env import DialogueEnv

from runtime_helpers import field, form, game, likelihood, star_posterior, sys_act, user_act

TOL = 1e-9


# --------------------------------------------------------------------------- an independent pgmpy reference


@pytest.fixture(scope="module")
def pgmpy_api():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from pgmpy.factors.discrete import TabularCPD
        from pgmpy.inference import BeliefPropagation, VariableElimination
        from pgmpy.models import DiscreteBayesianNetwork
    return TabularCPD, VariableElimination, BeliefPropagation, DiscreteBayesianNetwork


def build_pgmpy(spec, api, chained: bool, copies: dict[str, int] | None = None):
    """The belief's network built straight from the BeliefSpec (not through rdsl's own
    NetworkSpec/chain code): one slot, or `spec.slots` slots linked by the chain CPTs.

    `copies` {node name: n} adds n - 1 more copies of an observed leaf (`Speech#1`, …, or
    `Voice[0]#1`): repeated recognitions of one slot are independent observations."""
    copies = copies or {}
    TabularCPD, _, _, Net = api
    states = {n.name: list(n.states) for n in spec.nodes}
    link = {child: (parent, cpt) for child, parent, cpt in spec.chains}
    slots = spec.slots if chained else 1

    def name(x, i):
        return f"{x}[{i}]" if chained else x

    model = Net()
    cpds = []
    for i in range(slots):
        for n in spec.nodes:
            parents = [name(p, i) for p in n.parents]
            cpt = np.array(n.cpt, dtype=float)
            if chained and i >= 1 and n.name in link:
                prev, table = link[n.name]
                parents = [name(prev, i - 1)] + parents
                cpt = np.array(table, dtype=float)
            base = name(n.name, i)
            for node in [base] + [f"{base}#{j}" for j in range(1, copies.get(base, 1))]:
                model.add_node(node)
                for p in parents:
                    model.add_edge(p, node)
                sn = {node: states[n.name]}
                for p in parents:
                    sn[p] = states[p.split("[")[0]]
                cpds.append(TabularCPD(node, len(n.states), cpt, evidence=parents or None,
                                       evidence_card=[len(sn[p]) for p in parents] or None, state_names=sn))
    model.add_cpds(*cpds)
    assert model.check_model()
    return model, states


def pgmpy_posterior(api, model, states, query, likelihoods):
    """(VE, BP) posteriors of `query` with virtual evidence {node: likelihood vector}."""
    TabularCPD, VE, BP, _ = api
    out = []
    for algo in (VE, BP):
        vev = [TabularCPD(nm, len(lik), np.asarray(lik, float).reshape(-1, 1),
                          state_names={nm: states[nm.split("[")[0].split("#")[0]]}) for nm, lik in likelihoods.items()]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            inf = algo(model.copy())  # pgmpy adds virtual-evidence nodes to the model in place
            kwargs = {"show_progress": False} if algo is VE else {}
            res = inf.query([query], virtual_evidence=vev or None, **kwargs)
        assert list(res.state_names[query]) == states[query.split("[")[0]]
        out.append(np.asarray(res.values, dtype=float))
    return out


def observe_node(spec) -> dict[tuple[int, str], list[int]]:
    """(channel, node) -> the act of each node value observed there, from the spec's `observe` lines."""
    out = {}
    for o in spec.observes:
        acts = [None] * len(next(n for n in spec.nodes if n.name == o.node).states)
        for a, v in zip(o.acts, o.values):
            acts[v] = a
        out[(o.channel, o.node)] = acts
    return out


def random_evidence(rng, spec, slots, modes):
    """Observations (slot, channel, act, conf) and the likelihoods they amount to, {(node, slot): lik}."""
    routes = observe_node(spec)
    by_mode = {"speech": [0], "gesture": [1], "both": [0, 1]}
    obs, liks = [], {}
    for slot in slots:
        for ch in by_mode[modes[slot]]:
            (node,) = [n for c, n in routes if c == ch]
            acts = routes[(ch, node)]
            values = [v for v, a in enumerate(acts) if a is not None]
            v = int(rng.choice(values))
            conf = float(rng.uniform(0.02, 0.98))
            obs.append((slot, ch, acts[v], conf))
            k = len(acts)
            liks[(node, slot)] = liks.get((node, slot), np.ones(k)) * likelihood(k, v, conf)
    return obs, liks


# --------------------------------------------------------------------------- the arm game's slot network


@pytest.mark.parametrize("mode", ["speech", "gesture", "both"])
def test_arm_slot_posteriors_equal_pgmpy(pgmpy_api, mode):
    g = game("arm")
    spec = g.model.beliefs[0]
    assert [c.name for c in g.model.channels] == ["speech", "gesture"]
    model, states = build_pgmpy(spec, pgmpy_api, chained=False)
    rng = np.random.default_rng({"speech": 1, "gesture": 2, "both": 3}[mode])
    for trial in range(4):
        tracker = BeliefTracker(spec, frozenset({0, 1}))
        slots = sorted(rng.choice(spec.slots, size=int(rng.integers(1, 4)), replace=False).tolist())
        obs, liks = random_evidence(rng, spec, slots, {s: mode for s in slots})
        for o in obs:
            assert tracker.observe(*o)
        posts = tracker.posteriors()
        for i in range(spec.slots):
            if i not in slots:
                assert posts[i] is None
                continue
            ev = {node: lik for (node, slot), lik in liks.items() if slot == i}
            ve, bp = pgmpy_posterior(pgmpy_api, model, states, spec.estimate, ev)
            np.testing.assert_allclose(posts[i], ve, rtol=0, atol=TOL)
            np.testing.assert_allclose(posts[i], bp, rtol=0, atol=TOL)


def test_arm_estimate_and_score_follow_the_posteriors():
    g = game("arm")
    spec = g.model.beliefs[0]
    tracker = BeliefTracker(spec, frozenset({0, 1}))
    assert tracker.estimate() == () and tracker.score() == 0.0
    rng = np.random.default_rng(5)
    obs, _ = random_evidence(rng, spec, [0, 1, 2], {0: "both", 1: "speech", 2: "gesture"})
    for o in obs:
        tracker.observe(*o)
    posts = [p for p in tracker.posteriors() if p is not None]
    assert len(posts) == 3
    states = next(n for n in spec.nodes if n.name == spec.estimate).states
    best = [int(np.argmax(p)) for p in posts]
    expected = tuple(states[b] for b in best if states[b] != "Nothing")
    assert tracker.estimate() == expected
    assert tracker.score() == pytest.approx(
        math.prod(float(p[b]) for p, b in zip(posts, best) if states[b] != "Nothing"), abs=1e-12)


def test_star_shortcut_equals_the_general_network_path():
    g = game("arm")
    spec = g.model.beliefs[0]
    fast = BeliefTracker(spec, frozenset({0, 1}))
    general = BeliefTracker(spec, frozenset({0, 1}))
    assert fast.star is not None
    general.star = None
    rng = np.random.default_rng(8)
    modes = ["speech", "gesture", "both"]
    compared = 0
    for trial in range(30):
        fast.reset()
        general.reset()
        for _ in range(int(rng.integers(1, 4))):  # repeated observations accumulate
            slots = sorted(rng.choice(spec.slots, size=int(rng.integers(1, spec.slots + 1)), replace=False).tolist())
            obs, _ = random_evidence(rng, spec, slots, {s: modes[int(rng.integers(3))] for s in slots})
            assert fast.observe_many(obs) == general.observe_many(obs) == len(obs)
        for a, b in zip(fast.posteriors(), general.posteriors()):
            assert (a is None) == (b is None)
            if a is not None:
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
        top2 = [np.sort(p)[-2:] for p in fast.posteriors() if p is not None]
        if all(b - a > 1e-9 for a, b in top2):  # exact ties (e.g. two unobserved values) may break either way
            assert fast.estimate() == general.estimate()
            compared += 1
        assert fast.score() == pytest.approx(general.score(), abs=1e-12)
    assert compared >= 20


def test_repeated_recognitions_are_independent_observations(pgmpy_api):
    """docs/runtime.md: a recognition on a one-parent leaf enters as its message to the parent,
    so two recognitions of one slot are two observations (two Speech leaves in pgmpy)."""
    g = game("arm")
    spec = g.model.beliefs[0]
    model, states = build_pgmpy(spec, pgmpy_api, chained=False, copies={"Speech": 3, "Gesture": 2})
    speech, gesture = observe_node(spec)[(0, "Speech")], observe_node(spec)[(1, "Gesture")]
    tracker = BeliefTracker(spec, frozenset({0, 1}))
    tracker.observe(0, 0, speech[1], 0.7)
    tracker.observe(0, 0, speech[1], 0.6)
    tracker.observe(0, 1, gesture[3], 0.8)
    tracker.observe_many([(0, 0, speech[2], 0.1), (0, 1, gesture[1], 0.55)])
    ev = {"Speech": likelihood(5, 1, 0.7), "Speech#1": likelihood(5, 1, 0.6), "Speech#2": likelihood(5, 2, 0.1),
          "Gesture": likelihood(5, 3, 0.8), "Gesture#1": likelihood(5, 1, 0.55)}
    ve, bp = pgmpy_posterior(pgmpy_api, model, states, "Move", ev)
    np.testing.assert_allclose(tracker.posteriors()[0], ve, rtol=0, atol=TOL)
    np.testing.assert_allclose(tracker.posteriors()[0], bp, rtol=0, atol=TOL)
    general = BeliefTracker(spec, frozenset({0, 1}))
    general.star = None
    general.observe(0, 0, speech[1], 0.7)
    general.observe(0, 0, speech[1], 0.6)
    general.observe(0, 1, gesture[3], 0.8)
    general.observe_many([(0, 0, speech[2], 0.1), (0, 1, gesture[1], 0.55)])
    np.testing.assert_allclose(general.posteriors()[0], ve, rtol=0, atol=TOL)


def test_repeated_recognitions_in_a_chain_are_independent_observations(pgmpy_api):
    g = game("chained")
    spec = g.model.beliefs[0]
    model, states = build_pgmpy(spec, pgmpy_api, chained=True, copies={"Voice[1]": 2})
    voice = observe_node(spec)[(0, "Voice")]
    tracker = BeliefTracker(spec, frozenset({0, 1}))
    tracker.observe(1, 0, voice[1], 0.7)
    tracker.observe(1, 0, voice[1], 0.6)
    ev = {"Voice[1]": likelihood(4, 1, 0.7), "Voice[1]#1": likelihood(4, 1, 0.6)}
    ve, _ = pgmpy_posterior(pgmpy_api, model, states, "True[1]", ev)
    np.testing.assert_allclose(tracker.posteriors()[1], ve, rtol=0, atol=TOL)


# --------------------------------------------------------------------------- a chained belief


def test_chained_posteriors_equal_pgmpy(pgmpy_api):
    g = game("chained")
    spec = g.model.beliefs[0]
    assert spec.chains and spec.slots == 4
    model, states = build_pgmpy(spec, pgmpy_api, chained=True)
    rng = np.random.default_rng(21)
    modes = ["speech", "gesture", "both"]
    for trial in range(6):
        tracker = BeliefTracker(spec, frozenset({0, 1}))
        assert tracker.star is None and tracker.chained
        slots = sorted(rng.choice(spec.slots, size=int(rng.integers(1, spec.slots + 1)), replace=False).tolist())
        obs, liks = random_evidence(rng, spec, slots, {s: modes[int(rng.integers(3))] for s in slots})
        for o in obs:
            assert tracker.observe(*o)
        ev = {f"{node}[{slot}]": lik for (node, slot), lik in liks.items()}
        posts = tracker.posteriors()
        for i in range(spec.slots):
            if i not in slots:
                assert posts[i] is None
                continue
            ve, bp = pgmpy_posterior(pgmpy_api, model, states, f"{spec.estimate}[{i}]", ev)
            np.testing.assert_allclose(posts[i], ve, rtol=0, atol=TOL)
            np.testing.assert_allclose(posts[i], bp, rtol=0, atol=TOL)


def test_chain_couples_the_slots():
    """Evidence in slot 0 moves slot 1's posterior in a chain (it would not in independent slots)."""
    g = game("chained")
    spec = g.model.beliefs[0]
    routes = observe_node(spec)
    a = BeliefTracker(spec, frozenset({0, 1}))
    b = BeliefTracker(spec, frozenset({0, 1}))
    a.observe(1, 0, routes[(0, "Voice")][2], 0.7)
    b.observe(1, 0, routes[(0, "Voice")][2], 0.7)
    b.observe(0, 0, routes[(0, "Voice")][1], 0.9)
    assert np.abs(a.posteriors()[1] - b.posteriors()[1]).max() > 1e-3


# --------------------------------------------------------------------------- slot alignment in a dialogue (slots game)


slot_posterior = star_posterior


VOICE = {"none": 0, "red": 1, "green": 2}


def lik_pair(colour: str, times: int = 1) -> list[tuple[str, np.ndarray]]:
    v = VOICE[colour]
    return [("Voice", likelihood(3, v, 0.9)), ("Hand", likelihood(3, v, 0.6))] * times


def seen(env):
    g = env.game
    seq = g.model.fields[field(g, "Seen.seq")].domain.value(env.ctx.fields[field(g, "Seen.seq")])
    score = g.model.fields[field(g, "Seen.score")].domain.value(env.ctx.fields[field(g, "Seen.score")])
    return seq, score


def test_slots_start_accumulate_reset_estimate_and_score():
    g = game("slots")
    spec = g.model.beliefs[0]
    env = DialogueEnv(g)
    env.reset(0)
    tracker = env.trackers["heard"]

    def check(expected_slots: list[list[tuple[str, np.ndarray]]], estimate: tuple):
        posts = tracker.posteriors()
        for i in range(3):
            if i < len(expected_slots):
                np.testing.assert_allclose(posts[i], slot_posterior(spec, expected_slots[i]), rtol=0, atol=1e-12)
            else:
                assert posts[i] is None
        score = math.prod(float(slot_posterior(spec, e).max()) for e in expected_slots)
        assert tracker.estimate() == estimate
        assert tracker.score() == pytest.approx(score, abs=1e-12)
        # the turn rule copied estimate and score into Seen; the state id encodes them
        seq, snapped = seen(env)
        assert seq == estimate and snapped == pytest.approx(min(1.0, max(0.1, round(score, 1))))
        sf, ff = field(g, "Seen.seq"), field(g, "Seen.score")
        assert env.state == g.space.encode(form(g, "more"), [env.ctx.fields[sf], env.ctx.fields[ff]])

    env.step(sys_act(g, "Ask()"))  # start 0: red -> slot 0, green -> slot 1
    check([lik_pair("red"), lik_pair("green")], ("red", "green"))
    env.step(sys_act(g, "More()"))  # start 2: green -> slot 2
    check([lik_pair("red"), lik_pair("green"), lik_pair("green")], ("red", "green", "green"))
    score_once = tracker.score()
    env.step(sys_act(g, "More()"))  # slot 2 again: a second, independent observation
    check([lik_pair("red"), lik_pair("green"), lik_pair("green", 2)], ("red", "green", "green"))
    assert tracker.score() > score_once
    env.step(sys_act(g, "Restart()"))  # reset, start 0: green, green, red
    check([lik_pair("green"), lik_pair("green"), lik_pair("red")], ("green", "green", "red"))
    _, _, done = env.step(sys_act(g, "Finish()"))
    assert done


def test_reset_clears_the_tracker():
    g = game("slots")
    spec = g.model.beliefs[0]
    routes = observe_node(spec)
    t = BeliefTracker(spec, frozenset({0, 1}))
    t.observe(0, 0, routes[(0, "Voice")][1], 0.9)
    assert t.estimate() == ("red",)
    t.reset()
    assert t.estimate() == () and t.score() == 0.0
    assert all(p is None for p in t.posteriors())
    t.observe(0, 0, routes[(0, "Voice")][2], 0.9)  # evidence from before the reset is gone
    fresh = BeliefTracker(spec, frozenset({0, 1}))
    fresh.observe(0, 0, routes[(0, "Voice")][2], 0.9)
    np.testing.assert_array_equal(t.posteriors()[0], fresh.posteriors()[0])


def test_observations_outside_the_belief_are_ignored():
    g = game("slots")
    spec = g.model.beliefs[0]
    routes = observe_node(spec)
    t = BeliefTracker(spec, frozenset({0}))  # only voice enabled
    say_red = routes[(0, "Voice")][1]
    assert not t.observe(3, 0, say_red, 0.9)  # no slot 3
    assert not t.observe(-1, 0, say_red, 0.9)
    assert not t.observe(0, 1, say_red, 0.9)  # hand is not enabled
    assert not t.observe(0, 0, user_act(g, "Quiet()"), 0.9)  # not observed by this belief
    assert all(p is None for p in t.posteriors()) and t.estimate() == ()
    assert t.observes(0, say_red) and not t.observes(1, say_red)


def numpy_star_reference(tracker, observations):
    """The star path as numpy computes it (the arrays `enter` and the old `posteriors` used):
    messages multiplied per slot in order, the prior times them, each row over its numpy sum."""
    spec = tracker.spec
    k = len(next(n for n in spec.nodes if n.name == spec.estimate).states)
    ev = np.ones((spec.slots, k))
    seen = np.zeros(spec.slots, dtype=bool)
    for slot, channel, act, conf in observations:
        node, value, _ = tracker.routes[channel][act]
        target, cpt = tracker.lift[node]
        conf = np.array([conf])
        other = (1.0 - conf) / (len(cpt) - 1)
        ev[[slot]] *= other[:, None] + (conf - other)[:, None] * cpt[[value]]
        seen[slot] = True
    rows = np.flatnonzero(seen)
    p = tracker.star * ev[rows]
    p /= p.sum(axis=1, keepdims=True)
    return {int(r): p[j] for j, r in enumerate(rows)}


@pytest.mark.parametrize("name", ["arm", "wide"])  # 5 states, summed in order; 10, summed pairwise by numpy
def test_star_path_gives_numpys_floats_exactly(name):
    g = game(name)
    spec = g.model.beliefs[0]
    tracker = BeliefTracker(spec, frozenset(range(len(g.model.channels))))
    assert tracker.star is not None
    rng = np.random.default_rng(11)
    routed = [(ch, act) for ch, r in tracker.routes.items() for act in r]
    for trial in range(40):
        tracker.reset()
        obs = [(int(rng.integers(spec.slots)), *routed[int(rng.integers(len(routed)))], float(rng.beta(2, 2)))
               for _ in range(int(rng.integers(1, 12)))]
        for slot, channel, act, conf in obs:
            tracker.observe(slot, channel, act, conf)
        expected = numpy_star_reference(tracker, obs)
        posts = tracker.posteriors()
        assert {i for i, p in enumerate(posts) if p is not None} == set(expected)
        for i, p in expected.items():
            np.testing.assert_array_equal(posts[i], p)  # equal floats, not merely close


def test_contradictory_evidence_is_a_game_runtime_error_that_names_the_slot():
    from rdsl.runtime.env import DialogueEnv
    from rdsl.runtime.evaluate import GameRuntimeError

    from runtime_helpers import GAMES, game_from_text

    # the wide game with certain recognition: confusion(1.0) and confidence 1, so two
    # different answers in slot 1 rule out every state
    text = (GAMES / "wide.rdl").read_text(encoding="utf-8").replace("error 0.3", "error 0").replace(
        "Beta(5, 2) right, Beta(2, 5) wrong", "Fixed(1) right, Fixed(1) wrong").replace(
        "confusion(0.8)", "confusion(1.0)")
    g = game_from_text("contradiction", text)
    env = DialogueEnv(g)
    env.reset(0)
    with pytest.raises(GameRuntimeError, match=r"slot 1 of belief 'heard' has probability 0\.0"):
        for _ in range(10):
            env.step(0)


def test_star_summary_matches_numpy_argmax_on_near_ties():
    """The summary divides only the maximum; a smaller value that rounds to the same quotient
    and comes first must still win, as numpy's argmax over p / z picks the first maximum."""
    g = game("arm")
    tracker = BeliefTracker(g.model.beliefs[0], frozenset({0, 1}))
    prior = np.array(tracker._prior)
    rng = np.random.default_rng(3)
    collapsed = 0
    for _ in range(3000):
        base = rng.random() * 10.0 ** -rng.integers(0, 6)
        steps = rng.integers(0, 3, size=len(prior))  # values 0-2 ulps apart: ties that division may merge
        p = np.array([base] * len(prior))
        for j, k in enumerate(steps):
            for _ in range(k):
                p[j] = np.nextafter(p[j], np.inf)
        e = (p / prior).tolist()
        tracker.reset()
        tracker._ev[0] = e
        tracker._tops[0] = None
        tracker._summarise_star()
        q = prior * np.array(e)
        q = q / q.sum()
        best = int(np.argmax(q))
        assert tracker._tops[0] == (best, float(q[best]))
        collapsed += int(np.argmax(prior * np.array(e)) != best)
    assert collapsed > 0  # the case the check is for did occur


def test_contradictory_evidence_on_a_chained_belief_is_a_game_runtime_error():
    """The network path (no star shortcut): pgmpy-style inference that rules out every state
    reports the belief, instead of the network's own ValueError."""
    from rdsl.runtime.env import DialogueEnv
    from rdsl.runtime.evaluate import GameRuntimeError

    from runtime_helpers import GAMES, game_from_text

    text = (GAMES / "chained.rdl").read_text(encoding="utf-8").replace(
        "        say Say(red)\n        say Say(blue)\n        say Say(green)\n",
        "        say Say(draw(Colour))\n").replace(
        "    error 0.2\n    confidence Beta(5, 2) right, Beta(2, 5) wrong",
        "    error 0\n    confidence Fixed(1) right, Fixed(1) wrong").replace(
        "confusion(0.8)", "confusion(1.0)")
    g = game_from_text("chained", text)
    env = DialogueEnv(g, channels="voice")
    assert env.trackers["heard"].star is None
    env.reset(0)
    with pytest.raises(GameRuntimeError, match="belief 'heard': evidence on"):
        for _ in range(20):
            env.step(0)
            env.trackers["heard"].estimate()


@pytest.mark.parametrize("path", ["star", "general"])
def test_a_slot_takes_100000_recognitions_and_keeps_the_exact_posterior(path):
    """Evidence that piles up is rescaled by powers of two, never renormalised away: after 100,000
    recognitions of one slot the posterior equals the exact one, computed in log space."""
    g = game("arm")
    spec = g.model.beliefs[0]
    tracker = BeliefTracker(spec, frozenset({0, 1}))
    if path == "general":
        tracker.star = None
    nodes = {n.name: n for n in spec.nodes}
    observed = [(o.channel, o.node, o.acts, o.values) for o in spec.observes]
    rng = np.random.default_rng(5)
    log_post = np.log(np.array([row[0] for row in nodes[spec.estimate].cpt], dtype=float))
    n, batch = 100_000, 1000
    for start in range(0, n, batch):
        obs = []
        for _ in range(batch):
            channel, node, acts, values = observed[int(rng.integers(len(observed)))]
            j = int(rng.integers(len(acts)))
            conf = float(rng.uniform(0.3, 0.95))
            obs.append((0, channel, acts[j], conf))
            lik = likelihood(len(nodes[node].states), values[j], conf)
            cpt = np.array(nodes[node].cpt)
            log_post += np.log(lik @ cpt)  # Σ_v L(v) p(v | root), per root state
        assert tracker.observe_many(obs) == batch
        if start % 20_000 == 0:
            tracker.posteriors()  # read on the way, as a game reads its belief every turn
    exact = np.exp(log_post - log_post.max())
    exact /= exact.sum()
    np.testing.assert_allclose(tracker.posteriors()[0], exact, rtol=1e-6, atol=1e-12)
    assert 0.0 < tracker.score() <= 1.0


def test_thousands_of_turns_of_evidence_run_alike_on_both_backends(tmp_path):
    """tests/games/long_evidence.rdl: one slot takes two recognitions a turn for 3,000 turns; without
    rescaling, the product underflows and the run stops at turn 301 claiming a contradiction."""
    from rdsl.runtime.agent import Settings
    from rdsl.runtime.train import train

    g = game("long_evidence")
    settings = Settings.from_game(g)
    a = train(g, settings, seed=2, backend="interp")
    b = train(g, settings, seed=2, backend="compiled")
    assert a.turns.tolist() == b.turns.tolist() == [3000] * settings.dialogues
    assert a.rewards.tolist() == b.rewards.tolist()
    assert a.agent.q == b.agent.q
