"""The compiled backend's dialogue as a parent game invokes it (docs/design/hierarchy.md §2.6, §5.1 K2).

The kernel's one function, `dialogues(ep0, ep1, ...)`, runs a sub-game's dialogue with its parameters set
after the variables' initial values and before `on start`, and hands back the declared outcomes, its turns,
total and discounted rewards and how it ended. The reference is the interpreter: DialogueEnv.reset(params=...),
QAgent's learning loop as train() runs it, DialogueEnv.outcomes() and §2.6's disc = sum_j g ** (j + 1) * r_j.
"""

from __future__ import annotations

import pytest

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import QAgent, Settings
from rdsl.runtime.env import DialogueEnv
from rdsl.runtime.train import streams, train

pytest.importorskip("numba")

GAME = """\
game invoked "A game with parameters on both sides and outcomes of both kinds"

param goal_at: 1 .. 4 = 2
param style: {plain, warm, brisk} = plain

predicate Points = 0 .. 4
predicate Over   = {no, yes}
predicate Warm   = {no, yes}

playing  := Over(no) ∧ Warm(no)
warmed   := Over(no) ∧ Warm(yes)
finished := Over(yes)

goal finished

system Point()
system Greet()
system Stop()
user Nod()
user Shrug()

allow playing: Point(), Greet(), Stop()
allow warmed: Point(), Stop()

on start { if style == warm { Warm := yes } }
on system Point() {
    Points := Points + 1
    if Points >= goal_at { Over := yes }
}
on system Greet() { Warm := yes }
on system Stop() { if style == brisk { Over := yes } }

user model {
    param patience: 0 .. 10 = 10
    respond Point() {
        maybe 0.7 { if patience > 4 { say Nod() } else { say Shrug() } } else { say Shrug() }
    }
    otherwise { say Shrug() }
}

channel speech {
    carries Nod(), Shrug()
    error 0.2
    confidence Beta(4, 2) right, Beta(2, 4) wrong
}

outcome won: {no, yes} = if Points >= goal_at then yes else no
outcome points: 0 .. 4 = Points
outcome how: {plain, warm, brisk} = style

reward {
    turn -1
    goal 4 + goal_at
    on user Nod() 1
    on system Greet() 0.5
}

learning { alpha 0.3  gamma 0.9  epsilon 0.4  max_turns 6 }
"""

CALLS = [{}, {"goal_at": 4, "style": "warm"}, {"style": "brisk", "patience": 2}, {"goal_at": 1},
         {"goal_at": 3, "style": "warm", "patience": 7}] * 12


@pytest.fixture(scope="module")
def game():
    return compile_file("invoked.rdl", text=GAME)[0]


@pytest.fixture(scope="module")
def kernel(game):
    from rdsl.runtime.native import kernel_for

    k, why = kernel_for(game)
    assert k is not None, why
    return k


def _interpreted(game, settings, seed, channels, calls, gamma_parent):
    """What an invoking parent reads, from the interpreter: per call (outcomes, total, disc, turns, ended)."""
    env = DialogueEnv(game, channels, max_turns=settings.max_turns, trace=False)
    agent = QAgent(game, settings)
    env_rng, agent_rng = streams(seed)
    out = []
    for ep, values in enumerate(calls):
        state = env.reset(env_rng, params=values)
        agent.begin(ep)
        total, disc, j, done = 0.0, 0.0, 0, False
        while not done:
            form = env.form
            act = agent.choose(state, form, agent_rng)
            nxt, r, done = env.step(act)
            agent.observe(state, form, act, r, nxt, env.form, done)
            state = nxt
            total += r
            j += 1
            disc += gamma_parent ** j * r
        out.append((env.outcomes(), total, disc, env.turns, "limit" if env.truncated else "goal"))
    return out, agent, (env_rng, agent_rng)


def test_invoked_dialogues_give_what_the_interpreter_gives(game, kernel):
    settings = Settings.from_game(game)
    got, agent, (env_rng, agent_rng) = kernel.invocations(settings, 5, "joint", CALLS, 0.8)
    want, ref_agent, (ref_env, ref_agent_rng) = _interpreted(game, settings, 5, "joint", CALLS, 0.8)
    assert [(g.outcomes, g.total, g.disc, g.turns, g.ended) for g in got] == want
    assert agent.q == ref_agent.q
    assert (env_rng.state(), agent_rng.state()) == (ref_env.state(), ref_agent_rng.state())


def test_the_parameters_and_outcomes_are_not_vacuous(game, kernel):
    """The calls' parameters change what happens, each outcome takes several values, both ends occur."""
    got, _, _ = kernel.invocations(Settings.from_game(game), 5, "joint", CALLS, 0.8)
    assert {g.outcomes["how"] for g in got} == {"plain", "warm", "brisk"}
    assert {g.outcomes["won"] for g in got} == {"no", "yes"} and len({g.outcomes["points"] for g in got}) >= 3
    assert {g.ended for g in got} == {"goal", "limit"}
    assert all(g.disc != g.total for g in got if g.turns > 1)
    defaults, _, _ = kernel.invocations(Settings.from_game(game), 5, "joint", [{}] * len(CALLS), 0.8)
    assert [g.total for g in defaults] != [g.total for g in got]


def test_standalone_the_parameters_are_their_defaults_on_both_backends(game):
    settings = Settings.from_game(game, dialogues=200)
    a, b = (train(game, settings, seed=2, backend=x) for x in ("interp", "compiled"))
    assert a.rewards.tolist() == b.rewards.tolist() and a.turns.tolist() == b.turns.tolist()
    assert a.agent.q == b.agent.q
