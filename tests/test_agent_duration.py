"""QAgent.observe's duration: a step that lasts several primitive steps (an act that invokes a sub-game) in
the semi-Markov update, with every value computed by hand in the comments; and the small hierarchy of
docs (issue 13's design, section 3.5) played by two QAgents, a child's dialogue standing for the root's
invoking act."""

from __future__ import annotations

import numpy as np

from rdsl.runtime.agent import QAgent, Settings
from rdsl.runtime.draws import Draws
from rdsl.runtime.env import DialogueEnv

from runtime_helpers import form, game, game_from_text, sys_act

# --------------------------------------------------------------------------- durations on the semi game
# tests/games/semi.rdl: form c decides between Go and Quit (positions 0 and 1), f1 and f2 are forced (Step).
# With α = γ = 0.5 every value below is a dyadic rational, so the sums are exact and compared with ==.


def semi_agent():
    g = game("semi")
    agent = QAgent(g, Settings.from_game(g, alpha=0.5, gamma=0.5, epsilon=0.0))
    c, f1, d = form(g, "c"), form(g, "f1"), form(g, "d")
    states = {name: g.space.encode(f, []) for name, f in (("c", c), ("f1", f1), ("d", d))}
    return g, agent, {"c": c, "f1": f1, "d": d}, states


def test_a_long_decision_then_a_forced_step_then_a_decision():
    g, agent, forms, s = semi_agent()
    go, quit_, step = sys_act(g, "Go()"), sys_act(g, "Quit()"), sys_act(g, "Step()")
    agent.q[s["c"]] = [2.0, 8.0]  # Q(c, Go) = 2, Q(c, Quit) = 8 before the episode
    agent.begin(0)
    # the decision Go at c lasts 3 primitive steps and returns the discounted reward 3
    agent.observe(s["c"], forms["c"], go, 3.0, s["f1"], forms["f1"], False, duration=3)
    # a forced Step (1 step, reward -2): discounted by γ^3 = 0.125, as the 4th primitive step
    agent.observe(s["f1"], forms["f1"], step, -2.0, s["c"], forms["c"], False, duration=1)
    assert agent.q[s["c"]] == [2.0, 8.0]  # nothing closed yet
    # the next decision at c closes Go: acc = 3 + 0.125·(−2) = 2.75, k = 3 + 1 = 4,
    # target = 2.75 + γ^4·max(2, 8) = 2.75 + 0.0625·8 = 3.25, Q(c, Go) = 2 + 0.5·(3.25 − 2) = 2.625
    # (durations 1 would give acc = 3 + 0.5·(−2) = 2, target 2 + 0.25·8 = 4 and Q 3)
    agent.observe(s["c"], forms["c"], quit_, 0.0, s["d"], forms["d"], True, duration=1)
    # Quit ends the dialogue: no bootstrap, Q(c, Quit) = 8 + 0.5·(0 − 8) = 4
    assert agent.q[s["c"]] == [2.625, 4.0]


def test_the_same_steps_with_durations_one_bootstrap_one_step_sooner():
    g, agent, forms, s = semi_agent()
    go, quit_, step = sys_act(g, "Go()"), sys_act(g, "Quit()"), sys_act(g, "Step()")
    agent.q[s["c"]] = [2.0, 4.0]
    agent.begin(0)
    agent.observe(s["c"], forms["c"], go, 3.0, s["f1"], forms["f1"], False)
    agent.observe(s["f1"], forms["f1"], step, -2.0, s["c"], forms["c"], False)
    # durations 1: acc = 3 + 0.5·(−2) = 2, k = 2, target = 2 + 0.25·4 = 3, Q(c, Go) = 2 + 0.5·(3 − 2) = 2.5
    agent.observe(s["c"], forms["c"], go, 1.0, s["f1"], forms["f1"], False)
    assert agent.q[s["c"]] == [2.5, 4.0]
    agent.observe(s["f1"], forms["f1"], step, 0.0, s["c"], forms["c"], False, duration=5)
    # Go again: acc = 1 + 0.5·0 = 1, k = 1 + 5 = 6, target = 1 + γ^6·max(2.5, 4) = 1 + 4/64 = 1.0625,
    # Q(c, Go) = 2.5 + 0.5·(1.0625 − 2.5) = 1.78125 (with duration 1: target 1 + 0.25·4 = 2, Q = 2.25)
    agent.observe(s["c"], forms["c"], quit_, 0.0, s["d"], forms["d"], True)
    assert agent.q[s["c"]] == [1.78125, 2.0]  # Quit: 4 + 0.5·(0 − 4) = 2


def test_a_long_forced_step_delays_the_rewards_after_it_and_the_bootstrap():
    g, agent, forms, s = semi_agent()
    go, step = sys_act(g, "Go()"), sys_act(g, "Step()")
    agent.q[s["c"]] = [0.0, 16.0]
    agent.begin(0)
    agent.observe(s["c"], forms["c"], go, 1.0, s["f1"], forms["f1"], False)  # γ^0·1, k = 1
    agent.observe(s["f1"], forms["f1"], step, 4.0, s["f1"], forms["f1"], False, duration=2)  # γ^1·4, k = 3
    agent.observe(s["f1"], forms["f1"], step, 8.0, s["c"], forms["c"], False)  # γ^3·8, k = 4
    # acc = 1 + 2 + 1 = 4, target = 4 + γ^4·16 = 5, Q(c, Go) = 0 + 0.5·5 = 2.5
    agent.observe(s["c"], forms["c"], go, 0.0, s["f1"], forms["f1"], True)
    assert agent.q[s["c"]][0] == 2.5 + 0.5 * (0.0 - 2.5)  # the second Go ends the episode: 2.5 → 1.25
    assert agent.q[s["c"]] == [1.25, 16.0]


def test_duration_one_is_the_default_step_for_step():
    """The same random episodes with duration=1 given and omitted leave the same values, bit for bit."""
    g = game("semi")
    go, quit_, step = sys_act(g, "Go()"), sys_act(g, "Quit()"), sys_act(g, "Step()")
    s = Settings.from_game(g)
    agents = [QAgent(g, s), QAgent(g, s)]
    rng = np.random.default_rng(7)
    episodes = [[go, step, step] * int(rng.integers(0, 3)) + [quit_] for _ in range(40)]
    rewards = rng.normal(size=200).tolist()
    env = DialogueEnv(g, trace=False)
    for which, agent in enumerate(agents):
        it = iter(rewards)
        for ep, acts in enumerate(episodes):
            state = env.reset(0)
            agent.begin(ep)
            for a in acts:
                f = env.form
                nxt, _, done = env.step(a)
                extra = {"duration": 1} if which else {}
                agent.observe(state, f, a, next(it), nxt, env.form, done, **extra)
                state = nxt
    assert agents[0].q and agents[0].q == agents[1].q


# --------------------------------------------------------------------------- the small hierarchy (design §3.5)
# The child and the root of tests/games/h_child.rdl and h_root.rdl as the design writes them, without the
# sub-game constructs (which do not exist yet): the child's parameter bonus is 2 written in, and the root's Play
# is an ordinary act whose invocation this test makes by hand, playing one child dialogue with its own
# QAgent and giving the root's agent its discounted reward and its duration.

CHILD = """
game h_child
predicate Step = {start, mid, done}
c_start := Step(start)
c_mid := Step(mid)
c_done := Step(done)
goal c_done
system Long()
system Short()
system Finish()
allow c_start: Long(), Short()
allow c_mid: Finish()
on system Long() { Step := mid }
on system Short() { Step := done }
on system Finish() { Step := done }
reward {
    turn -1
    on system Short() 2
    on system Finish() 6 + 2
}
learning { alpha 0.5 gamma 0.5 epsilon 0 max_turns 5 }
"""

ROOT = """
game h_root
predicate Phase = {open, played, closed}
r_open := Phase(open)
r_played := Phase(played)
r_closed := Phase(closed)
goal r_closed
system Play()
system Skip()
system Close()
system Stay()
allow r_open: Play(), Skip()
allow r_played: Close(), Stay()
on system Play() | Skip() { Phase := played }
on system Close() | Stay() { Phase := closed }
reward {
    turn -1
    on system Close() 3
    on system Stay() 1
}
learning { alpha 0.5 gamma 0.9 epsilon 0 max_turns 5 }
"""


def child_dialogue(child, agent, env, rng, episode):
    """One invocation: the child's own episode, learning; its rewards per primitive turn."""
    state = env.reset(0)
    agent.begin(episode)
    rewards, done = [], False
    while not done:
        f = env.form
        act = agent.choose(state, f, rng)
        nxt, r, done = env.step(act)
        agent.observe(state, f, act, r, nxt, env.form, done)
        rewards.append(r)
        state = nxt
    return rewards


def session(root, child, agents, envs, rng, episode):
    """One root episode; an invoking act's reward is R = r_root + Σ_j γ_root^(j+1)·r_child,j, its duration
    1 + n_child. Returns the acts taken and every primitive reward."""
    (r_agent, c_agent), (r_env, c_env) = agents, envs
    gamma = r_agent.settings.gamma
    state = r_env.reset(0)
    r_agent.begin(episode)
    taken, primitive, done = [], [], False
    while not done:
        f = r_env.form
        act = r_agent.choose(state, f, rng)
        nxt, r, done = r_env.step(act)
        reward, duration, rewards = r, 1, [r]
        if root.system_acts[act] == "Play()":
            inner = child_dialogue(child, c_agent, c_env, rng, episode)
            reward += sum(gamma ** (j + 1) * rc for j, rc in enumerate(inner))
            duration += len(inner)
            rewards += inner
        r_agent.observe(state, f, act, reward, nxt, r_env.form, done, duration=duration)
        taken.append(root.system_acts[act])
        primitive += rewards
        state = nxt
    return taken, primitive


def test_the_small_hierarchy_by_hand():
    root, child = game_from_text("h_root", ROOT), game_from_text("h_child", CHILD)
    r_agent, c_agent = QAgent(root, Settings.from_game(root)), QAgent(child, Settings.from_game(child))
    assert (r_agent.settings.alpha, r_agent.settings.gamma, r_agent.settings.epsilon) == (0.5, 0.9, 0.0)
    assert (c_agent.settings.alpha, c_agent.settings.gamma) == (0.5, 0.5)
    envs = (DialogueEnv(root, trace=False), DialogueEnv(child, trace=False))
    rng = Draws(np.random.default_rng(0))
    s0, s1 = root.space.encode(form(root, "r_open"), []), root.space.encode(form(root, "r_played"), [])
    c_start = child.space.encode(form(child, "c_start"), [])
    play, close = 0, 0  # positions among the allowed acts: (Play, Skip) at r_open, (Close, Stay) at r_played
    long_ = 0  # (Long, Short) at c_start

    # Session 1. The root at s0 takes Play (a tie: the first). The child at c_start takes Long (a tie); its turn 1
    # earns −1, its turn 2 (Finish, forced) −1 + 6 + 2 = 7, and its goal ends it (n = 2). The child's update:
    # acc = −1 + 0.5·7 = 2.5, no bootstrap, Q_c(c_start, Long) = 0.5·2.5 = 1.25.
    # The root: r_root = −1 (Play's turn), R = −1 + 0.9·(−1) + 0.81·7 = 3.77, τ = 1 + 2 = 3.
    # At s1 (a decision, unseen) it takes Close; closing (s0, Play): target = 3.77 + 0.9³·0 = 3.77,
    # Q_r(s0, Play) = 0.5·3.77 = 1.885. Close earns −1 + 3 = 2 and ends the session: Q_r(s1, Close) = 1.0.
    taken, primitive = session(root, child, (r_agent, c_agent), envs, rng, 0)
    assert taken == ["Play()", "Close()"]
    assert primitive == [-1.0, -1.0, 7.0, 2.0]  # 4 primitive turns, root 2 and child 2
    assert sum(primitive) == 7.0  # the curve's reward: −1 + (−1 + 7) + 2 = 7
    big_r = -1 + 0.9 * -1 + 0.81 * 7
    assert abs(big_r - 3.77) < 1e-12
    assert abs(c_agent.q[c_start][long_] - 1.25) < 1e-12
    assert abs(r_agent.q[s0][play] - 1.885) < 1e-12
    assert abs(r_agent.q[s1][close] - 1.0) < 1e-12
    assert r_agent.q[s0][1] == 0.0 and r_agent.q[s1][1] == 0.0 and c_agent.q[c_start][1] == 0.0

    # Session 2. Play (1.885 > 0), Long (1.25 > 0): Q_c = 1.25 + 0.5·(2.5 − 1.25) = 1.875.
    # At s1, [Close 1.0, Stay 0] gives Close. Closing (s0, Play) bootstraps at γ^τ = 0.9³ = 0.729:
    # target = 3.77 + 0.729·1.0 = 4.499, Q_r(s0, Play) = 1.885 + 0.5·(4.499 − 1.885) = 3.192
    # (with the duration ignored, τ = 1: target 3.77 + 0.9 = 4.67 and Q 3.2775).
    # Q_r(s1, Close) = 1.0 + 0.5·(2 − 1) = 1.5.
    taken, primitive = session(root, child, (r_agent, c_agent), envs, rng, 1)
    assert taken == ["Play()", "Close()"] and primitive == [-1.0, -1.0, 7.0, 2.0]
    assert abs(c_agent.q[c_start][long_] - 1.875) < 1e-12
    assert abs(r_agent.q[s0][play] - 3.192) < 1e-12
    assert abs(r_agent.q[s1][close] - 1.5) < 1e-12
    assert set(r_agent.q) == {s0, s1} and set(c_agent.q) == {c_start}  # c_mid is forced: no values


def test_the_small_hierarchy_flat_is_one_step_semi_markov():
    """The design's flat numbers: one agent over the session, the child's states under the context (s0, Play),
    every step of duration 1 (root settings α 0.5, γ 0.9)."""
    flat = game_from_text("h_flat", """
game h_flat
predicate Phase = {open, c_start, c_mid, played, closed}
s0 := Phase(open)
c_start := Phase(c_start)
c_mid := Phase(c_mid)
s1 := Phase(played)
closed := Phase(closed)
goal closed
system Play()
system Skip()
system Long()
system Short()
system Finish()
system Close()
system Stay()
allow s0: Play(), Skip()
allow c_start: Long(), Short()
allow c_mid: Finish()
allow s1: Close(), Stay()
on system Play() { Phase := c_start }
on system Long() { Phase := c_mid }
on system Skip() | Short() | Finish() { Phase := played }
on system Close() | Stay() { Phase := closed }
reward {
    on system Play() | Skip() | Close() | Stay() -1
    on system Long() | Short() | Finish() -1
    on system Short() 2
    on system Finish() 6 + 2
    on system Close() 3
    on system Stay() 1
}
learning { alpha 0.5 gamma 0.9 epsilon 0 max_turns 10 }
""")
    agent = QAgent(flat, Settings.from_game(flat))
    env, rng = DialogueEnv(flat, trace=False), Draws(np.random.default_rng(0))
    sid = {name: flat.space.encode(form(flat, name), []) for name in ("s0", "c_start", "s1")}

    def episode(ep):
        state, done, acts = env.reset(0), False, []
        agent.begin(ep)
        while not done:
            f = env.form
            act = agent.choose(state, f, rng)
            nxt, r, done = env.step(act)
            agent.observe(state, f, act, r, nxt, env.form, done)
            acts.append(flat.system_acts[act])
            state = nxt
        return acts

    # Session 1: (s0, Play) earns −1 and bootstraps from the unseen c_start: Q = 0.5·(−1) = −0.5.
    # (c_start, Long): acc = −1 + 0.9·7 = 5.3, bootstrapping from the unseen s1: Q = 2.65. (s1, Close): 0.5·2 = 1.
    assert episode(0) == ["Play()", "Long()", "Finish()", "Close()"]
    assert abs(agent.q[sid["s0"]][0] - -0.5) < 1e-12
    assert abs(agent.q[sid["c_start"]][0] - 2.65) < 1e-12
    assert abs(agent.q[sid["s1"]][0] - 1.0) < 1e-12
    # Session 2: s0 prefers Skip (−0.5 < 0), which earns −1 and bootstraps from s1 (max 1.0): target −1 + 0.9 = −0.1,
    # Q(s0, Skip) = −0.05. Close: 1 + 0.5·(2 − 1) = 1.5.
    assert episode(1) == ["Skip()", "Close()"]
    assert abs(agent.q[sid["s0"]][1] - -0.05) < 1e-12
    assert abs(agent.q[sid["s1"]][0] - 1.5) < 1e-12
