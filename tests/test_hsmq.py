"""HSMQ over a two-game hierarchy, by hand (docs/design/hierarchy.md §3.5): tests/games/h_root.rdl invokes
tests/games/h_child.rdl (bonus = 2). Every value below is computed here from the QAgent rules with durations,
as the design computes it; the runtime must give each to 1e-12."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import Settings
from rdsl.runtime.draws import Draws
from rdsl.runtime.env import DialogueEnv
from rdsl.runtime.hierarchy import Decision, End, HierarchyEnv, Start, Step, tree
from rdsl.runtime.hsmq import train_hierarchy
from rdsl.runtime.train import curve_csv, load_policies, train, write_outputs

from runtime_helpers import GAMES, form, sys_act

TOL = 1e-12


@pytest.fixture(scope="module")
def root():
    return compile_file(GAMES / "h_root.rdl")[0]


def _variant(old: str, new: str):
    """h_root with one line changed (its child is the same file)."""
    text = (GAMES / "h_root.rdl").read_text()
    assert old in text
    return compile_file(GAMES / "h_root.rdl", text=text.replace(old, new))[0]


def _ids(root):
    child = root.children[0]
    s0, s1 = (root.space.encode(form(root, f), []) for f in ("r_open", "r_played"))
    return s0, s1, child.space.encode(form(child, "c_start"), [])


def _run(game, sessions: int, mode: str = "hsmq", **kw):
    return train_hierarchy(game, Settings.from_game(game, dialogues=sessions), seed=0, mode=mode, **kw)


def test_the_tree_in_pre_order(root):
    nodes = tree(root)
    assert [(n.path, n.label, n.parent, n.depth) for n in nodes] == [("", "h_root", -1, 0),
                                                                      ("h_child", "h_child", 0, 1)]
    assert nodes[0].invokes == (1, -1, -1, -1)  # Play() invokes h_child; Skip, Close, Stay nothing
    assert nodes[1].invokes == (-1, -1, -1)


def test_hsmq_session_one_by_hand(root):
    alpha_c, gamma_c = 0.5, 0.5  # h_child's learning block
    alpha_r, gamma_r = 0.5, 0.9  # h_root's
    # the child: Long (a tie: the first allowed) earns the turn's -1; Finish earns -1 + 6 + bonus 2 = 7
    r_long, r_finish = -1.0, -1.0 + 6 + 2
    acc_c = r_long + gamma_c * r_finish  # 2.5; the goal: nothing to bootstrap from
    q_c_long = 0.0 + alpha_c * (acc_c - 0.0)  # 1.25
    # the root: Play's own reward is the turn's -1; the child's steps follow at positions 1 and 2
    disc = gamma_r**1 * r_long + gamma_r**2 * r_finish  # 4.77
    big_r, tau = -1.0 + disc, 1 + 2  # R = 3.77 over τ = 3
    q_r_play = 0.0 + alpha_r * (big_r + gamma_r**tau * 0.0 - 0.0)  # s1 unseen: 1.885
    r_close = -1.0 + 3
    q_r_close = 0.0 + alpha_r * (r_close - 0.0)  # 1.0
    assert abs(q_c_long - 1.25) < TOL and abs(q_r_play - 1.885) < TOL and q_r_close == 1.0

    result = _run(root, 1)
    s0, s1, c_start = _ids(root)
    assert abs(result.agents["h_child"].q[c_start][0] - q_c_long) < TOL  # [Long, Short]
    assert abs(result.agents["h_root"].q[s0][0] - q_r_play) < TOL  # [Play, Skip]
    assert abs(result.agents["h_root"].q[s1][0] - q_r_close) < TOL  # [Close, Stay]
    assert result.agents["h_root"].q[s0][1] == 0.0 and result.agents["h_child"].q[c_start][1] == 0.0
    # the curve: -1 + 6 + 2 = 7 over 4 primitive turns (the root's 2, the child's 2)
    assert result.rewards.tolist() == [-1.0 + (r_long + r_finish) + r_close] == [7.0]
    assert result.turns.tolist() == [4]
    assert result.by_agent["h_root"].tolist() == [2] and result.by_agent["h_child"].tolist() == [2]
    assert result.episodes == {"h_root": 1, "h_child": 1}


def test_hsmq_session_two_by_hand(root):
    alpha_c, alpha_r, gamma_r = 0.5, 0.5, 0.9
    q_c = 1.25 + alpha_c * (2.5 - 1.25)  # Long again (1.25 > 0): 1.875
    # Play again (1.885 > 0), the same R = 3.77 over τ = 3; s1 now holds [Close 1.0, Stay 0], so Close
    q_play_1 = 0.5 * (-1.0 + (0.9 * -1.0 + 0.81 * 7.0))
    target = (-1.0 + (0.9 * -1.0 + 0.81 * 7.0)) + gamma_r**3 * 1.0  # 4.499
    q_play = q_play_1 + alpha_r * (target - q_play_1)  # 3.192
    q_close = 1.0 + alpha_r * (2.0 - 1.0)  # 1.5
    assert abs(q_c - 1.875) < TOL and abs(q_play - 3.192) < TOL and abs(target - 4.499) < TOL

    result = _run(root, 2)
    s0, s1, c_start = _ids(root)
    assert abs(result.agents["h_child"].q[c_start][0] - q_c) < TOL
    assert abs(result.agents["h_root"].q[s0][0] - q_play) < TOL
    assert abs(result.agents["h_root"].q[s1][0] - q_close) < TOL
    assert result.rewards.tolist() == [7.0, 7.0] and result.turns.tolist() == [4, 4]


def test_flat_by_hand(root):
    """One table, the root's settings (α 0.5, γ 0.9); the child's states under the context (s0, Play)."""
    alpha, gamma = 0.5, 0.9
    # session 1: (s0, Play) earns -1 and bootstraps from the unseen c_start′
    q_play = alpha * (-1.0 + gamma * 0.0)  # -0.5
    # (c_start′, Long): -1, then Finish's 7 one step later; it bootstraps from s1 (unseen) two steps on
    q_long = alpha * ((-1.0 + gamma * 7.0) + gamma**2 * 0.0)  # 2.65
    q_close = alpha * 2.0  # 1.0
    # session 2: s0 prefers Skip (-0.5 < 0), which earns -1 and bootstraps from s1 (max 1.0); then Close
    q_skip = alpha * (-1.0 + gamma * 1.0)  # -0.05
    q_close_2 = q_close + alpha * (2.0 - q_close)  # 1.5
    assert abs(q_long - 2.65) < TOL and abs(q_skip + 0.05) < TOL

    s0, s1, c_start = _ids(root)
    s_root, s_child = root.relational_states, root.children[0].relational_states
    c_id = s_root + (s0 * 1 + 0) * s_child + c_start  # base_G + (s·m_G + j)·S_G + c, with m_G = 1 and j = 0
    one = _run(root, 1, "flat").flat.q
    assert abs(one[s0][0] - q_play) < TOL and abs(one[c_id][0] - q_long) < TOL and abs(one[s1][0] - q_close) < TOL
    result = _run(root, 2, "flat")
    two = result.flat.q
    assert abs(two[s0][0] - q_play) < TOL and abs(two[s0][1] - q_skip) < TOL
    assert abs(two[s1][0] - q_close_2) < TOL and abs(two[c_id][0] - q_long) < TOL
    assert result.rewards.tolist() == [7.0, -1.0 + 2.0] and result.turns.tolist() == [4, 2]
    assert result.by_agent["h_child"].tolist() == [2, 0]


def test_a_limit_ends_the_child_and_bootstraps_nothing():
    game = _variant("invokes h_child(bonus = 2)", "invokes h_child(bonus = 2) within 1")
    q_c = 0.5 * -1.0  # Long, then the limit: the child closes its decision with nothing to bootstrap from
    big_r = -1.0 + 0.9 * -1.0  # R over τ = 2
    q_play = 0.5 * (big_r + 0.9**2 * 0.0)
    result = _run(game, 1)
    s0, _, c_start = _ids(game)
    assert abs(result.agents["h_child"].q[c_start][0] - q_c) < TOL
    assert abs(result.agents["h_root"].q[s0][0] - q_play) < TOL
    assert result.rewards.tolist() == [-1.0 + -1.0 + 2.0] and result.turns.tolist() == [3]


def test_the_root_reads_the_outcomes_after_the_invocation(root):
    """The driver by hand: Play, then Close; after the Play turn the root's context holds the child's results."""
    henv = HierarchyEnv(root, trace=True)
    henv.reset(Draws(np.random.default_rng(0)))
    events, gen = [], henv.session()
    ev = next(gen)
    answers = {(0, "r_open"): "Play()", (1, "c_start"): "Long()", (1, "c_mid"): "Finish()", (0, "r_played"): "Close()"}
    try:
        while True:
            events.append(ev)
            act = None
            if isinstance(ev, Decision):
                g = henv.nodes[ev.node].game
                act = sys_act(g, answers[(ev.node, g.form_names[ev.form])])
            if isinstance(ev, Step) and ev.node == 0 and ev.invocation is not None:
                assert {k: v for k, v in henv.root.variables().items() if k.startswith("h_child.")} == \
                    {"h_child.turns": 2, "h_child.ended": "goal", "h_child.paid": 2}
            ev = gen.send(act)
    except StopIteration as stop:
        session = stop.value
    kinds = [(type(e).__name__, e.node) for e in events]
    assert kinds == [("Start", 0), ("Decision", 0), ("Start", 1), ("Decision", 1), ("Step", 1), ("Decision", 1),
                     ("Step", 1), ("End", 1), ("Step", 0), ("Decision", 0), ("Step", 0), ("End", 0)]
    start_child, play = events[2], events[8]
    assert isinstance(start_child, Start) and start_child.params == {"bonus": 2}
    assert isinstance(play, Step) and (play.own, play.duration) == (-1.0, 3)
    assert abs(play.reward - (-1.0 + 0.9 * -1.0 + 0.81 * 7.0)) < TOL
    assert play.invocation.outcomes == {"paid": 2} and play.invocation.total == 6.0
    assert isinstance(events[7], End) and events[7].invocation.ended == "goal"
    assert (session.total, session.steps, session.turns, session.ended) == (7.0, 4, 2, "goal")


def test_parameters_arguments_and_outcomes_of_one_game(root):
    child = root.children[0]
    env = DialogueEnv(root)
    env.reset(0)
    assert env.arguments(sys_act(root, "Play()")) == {"bonus": 2}
    c = DialogueEnv(child)
    c.reset(0, {"bonus": 2})
    c.step(sys_act(child, "Long()"))
    assert c.step(sys_act(child, "Finish()")) == (c.state, -1.0 + 6 + 2, True)
    assert c.outcomes() == {"paid": 2}
    c.reset(0)  # alone: the default
    assert c.variables()["bonus"] == 0 and c.outcomes() == {"paid": 0}
    c.reset(0, {"bonus": 9})  # a number outside the range snaps into it, as an assignment does
    assert c.variables()["bonus"] == 5
    with pytest.raises(ValueError, match="has no parameter 'bonnus'"):
        c.reset(0, {"bonnus": 1})


def test_step_refuses_the_invoking_act(root):
    env = DialogueEnv(root)
    env.reset(0)
    with pytest.raises(ValueError, match="Play\\(\\) invokes the sub-game 'h_child'"):
        env.step(sys_act(root, "Play()"))


def test_a_fixed_root_follows_its_baseline_while_the_child_learns(tmp_path):
    game = _variant("learning {", "baseline b {\n    Stay() when h_child.ended == goal\n    Play()\n    Close()\n}\n"
                                  "learning {")
    result = _run(game, 1, "fixed")
    # Play (Stay is not allowed at s0), then Stay: h_child.ended is goal; -1 + 6 + (-1 + 1)
    assert result.rewards.tolist() == [-1.0 + 6.0 + 0.0]
    assert result.mode == "fixed:b" and "h_root" not in result.agents
    write_outputs(tmp_path, game, result, window=1)
    agents, meta = load_policies(tmp_path / "policy.npz", game)
    assert list(agents) == ["h_child"] and meta["mode"] == "fixed:b" and not meta["agents"][0]["learned"]
    _, _, c_start = _ids(game)
    assert abs(result.agents["h_child"].q[c_start][0] - 1.25) < TOL


def test_train_writes_a_version_2_policy_and_the_agents_columns(root, tmp_path):
    result = train(root, Settings.from_game(root, dialogues=2), seed=0, backend="interp")
    write_outputs(tmp_path, root, result, window=1)
    rows = list(csv.reader(io.StringIO((tmp_path / "curve.csv").read_text())))
    assert rows == [["dialogue", "reward", "turns", "h_root_turns", "h_child_turns"],
                    ["1", "7.0", "4", "2", "2"], ["2", "7.0", "4", "2", "2"]]
    assert (tmp_path / "curve.csv").read_bytes() == curve_csv(result)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["mode"] == "hsmq"
    assert summary["agents"] == {"h_root": {"learned_states": 2, "episodes": 2, "mean_reward": 7.0, "mean_turns": 2.0},
                                 "h_child": {"learned_states": 1, "episodes": 2, "mean_reward": 6.0,
                                             "mean_turns": 2.0}}
    agents, meta = load_policies(tmp_path / "policy.npz", root)
    assert meta["version"] == 2 and [a["name"] for a in meta["agents"]] == ["", "h_child"]
    s0, _, c_start = _ids(root)
    assert abs(agents["h_root"].q[s0][0] - 3.192) < TOL and abs(agents["h_child"].q[c_start][0] - 1.875) < TOL
    with np.load(tmp_path / "policy.npz", allow_pickle=False) as z:
        assert sorted(z.files) == ["h_child.q", "h_child.states", "meta", "q", "states"]


def test_rdsl_train_prints_each_agent_and_refuses_a_mode_for_one_game(capsys):
    from rdsl.cli import main

    run = ["train", str(GAMES / "h_root.rdl"), "--dialogues", "2", "--window", "1", "--backend", "interp"]
    assert main(run) == 0
    out = capsys.readouterr().out
    assert "agent h_root: 2 dialogues, mean reward 7.00" in out
    assert "agent h_child: 2 dialogues, mean reward 6.00" in out
    assert main([*run, "--mode", "flat"]) == 0
    assert "last  1: mean reward 1.00" in capsys.readouterr().out  # session 2 takes Skip
    assert main(["train", str(GAMES / "det.rdl"), "--mode", "flat"]) != 0
    assert "--mode flat is for a game that invokes sub-games; 'det' invokes none" in capsys.readouterr().err


def test_simulate_frames_and_indents_a_child(tmp_path, capsys):
    from rdsl.cli import main

    assert main(["train", str(GAMES / "h_root.rdl"), "--dialogues", "2", "--backend", "interp", "--out",
                 str(tmp_path)]) == 0
    capsys.readouterr()
    assert main(["simulate", str(GAMES / "h_root.rdl"), "--policy", str(tmp_path / "policy.npz")]) == 0
    lines = [line.rstrip() for line in capsys.readouterr().out.splitlines()]
    assert lines[:4] == ["== session 1 (seed 0) ==", "Robot    r_open #0       Play()",
                         "    ── h_child (bonus = 2) ──", "    Robot   c_start #0       Long()"]
    assert "    -- 2 robot turns, reward 6.0 (goal)" in lines
    assert "    ── back in h_root: h_child.paid = 2, h_child.turns = 2; R = 3.8 over τ = 3 ──" in lines
    assert lines[-2:] == ["User                     (nothing)", "-- 2 robot turns, reward 7.0 (goal)"]


def test_after_evidence_through_the_driver(tmp_path):
    """A root whose belief hears how its sub-game went (`observe … after`): after each Play, with confidence 1."""
    from test_env_split import CHILD, ROOT

    from runtime_helpers import likelihood, star_posterior

    (tmp_path / "child.rdl").write_text(CHILD)
    (tmp_path / "root.rdl").write_text(ROOT)
    game = compile_file(tmp_path / "root.rdl")[0]
    henv = HierarchyEnv(game, trace=True)
    henv.reset(Draws(np.random.default_rng(0)))
    gen, plays = henv.session(), 0
    ev = next(gen)
    try:
        while True:
            act = None
            if isinstance(ev, Decision):
                act = sys_act(henv.nodes[ev.node].game, "Go()" if ev.node else ("Play()" if plays < 2 else "Close()"))
                plays += ev.node == 0
            ev = gen.send(act)
    except StopIteration:
        pass
    spec = game.program.beliefs[0]
    two_wells = star_posterior(spec, [("Result", likelihood(3, 1, 1.0))] * 2)  # both in slot 0
    np.testing.assert_allclose(henv.root.trackers["engaged"].posteriors()[0], two_wells, rtol=0, atol=1e-12)
    assert [r.afters for r in henv.root.history] == [[(0, 0, "well")], [(0, 0, "well")], []]


@pytest.mark.parametrize("mode", ["hsmq"])
def test_both_backends_write_the_same_files(root, tmp_path, mode):
    """The kernel's hierarchy (design §5.1, K3) gives the interpreter's bytes; with exploration, so that every
    agent draws."""
    from rdsl.runtime.native import hierarchy_kernel_for

    kernel, why = hierarchy_kernel_for(root, mode)
    assert kernel is not None, why
    settings = Settings.from_game(root, dialogues=300, epsilon=0.3)
    outputs = {}
    for backend in ("interp", "compiled"):
        result = train(root, settings, seed=5, backend=backend, mode=mode)
        write_outputs(tmp_path / backend, root, result, window=50)
        outputs[backend] = {name: (tmp_path / backend / name).read_bytes()
                            for name in ("policy.npz", "curve.csv", "summary.json")}
        outputs[backend]["streams"] = [d.state() for d in result.streams]
    assert outputs["interp"] == outputs["compiled"]
    assert b",h_root_turns,h_child_turns" in outputs["interp"]["curve.csv"]


KID = """game kid
predicate Step = {start, done}
c_start := Step(start)
c_done := Step(done)
goal c_done
system Ask()
user Yes()
user No()
allow c_start: Ask()
on system Ask() { Step := done }
user model {
    param engagement: 0 .. 10 = 10
    respond Ask() { if engagement <= 3 { say No() } else { say Yes() } }
}
channel voice { error 0.0  confidence Fixed(1.0) right, Fixed(1.0) wrong  carries Yes(), No() }
outcome agreed: {no, yes} = yes
reward { turn -1  on user Yes() 5 }
learning { max_turns 2 }
"""

TOP = """game top
subgame kid = "kid.rdl"
predicate Phase = {open, closed}
r_open := Phase(open)
r_closed := Phase(closed)
goal r_closed
system Play() invokes kid(engagement = energy)
system Rest()
system Close()
allow r_open: Play(), Rest(), Close()
on system Close() { Phase := closed }
user model {
    var energy: 0 .. 10 = 6
    on start { choose { 0.5: energy := 2  0.5: energy := 8 } }
    on system Play() { energy := energy - 5 }
    on system Rest() { energy := energy + 4 }
}
reward { turn -1 }
learning { max_turns 6 }
"""


def test_the_session_user_reaches_a_child_through_a_simulator_side_parameter(tmp_path):
    """The root's user model is the session's child (design §2.7): its energy, drawn at the session's start and
    spent at each Play (a notice, after the invocation), is the kid game's engagement, which its user reads."""
    (tmp_path / "kid.rdl").write_text(KID)
    (tmp_path / "top.rdl").write_text(TOP)
    game = compile_file(tmp_path / "top.rdl")[0]
    seen = set()
    for seed in range(8):
        henv = HierarchyEnv(game)
        henv.reset(Draws(np.random.default_rng(seed)))
        gen, script, given, child_rewards = henv.session(), iter(["Play()", "Play()", "Close()"]), [], []
        ev = next(gen)
        try:
            while True:
                act = None
                if isinstance(ev, Decision):
                    act = sys_act(henv.nodes[ev.node].game, "Ask()" if ev.node else next(script))
                elif isinstance(ev, Start) and ev.node == 1:
                    given.append(ev.params["engagement"])
                elif isinstance(ev, Step) and ev.node == 1:
                    child_rewards.append(ev.reward)
                ev = gen.send(act)
        except StopIteration:
            pass
        first = given[0]
        assert first in (2, 8)
        seen.add(first)
        assert given == [first, max(0, first - 5)]  # the notice ran after the first invocation; the range clamps
        assert child_rewards == [-1.0 + (5 if e > 3 else 0) for e in given]  # Yes() only when engagement > 3
    assert seen == {2, 8}


@pytest.mark.parametrize("mode", ["hsmq", "fixed"])
def test_a_stopped_run_resumes_to_the_same_bytes(tmp_path, mode):
    """A checkpoint of version 2 holds every agent's table, episodes, trace and turns, and both streams."""
    from rdsl.runtime.train import load_checkpoint, save_checkpoint

    game = _variant("learning {", "baseline b {\n    Play()\n    Close()\n}\nlearning {")
    settings = Settings.from_game(game, dialogues=60, epsilon=0.4)
    whole = train(game, settings, seed=2, backend="interp", mode=mode)
    asked = iter(range(1000))
    part = train(game, settings, seed=2, backend="interp", mode=mode, should_stop=lambda: next(asked) >= 23)
    assert len(part.rewards) == 23 and not part.complete
    save_checkpoint(tmp_path / "checkpoint.npz", game, part, window=10)
    checkpoint = load_checkpoint(tmp_path / "checkpoint.npz", game)
    assert checkpoint.done == 23 and checkpoint.hierarchy.mode == ("fixed:b" if mode == "fixed" else "hsmq")
    resumed = train(game, checkpoint.settings, seed=checkpoint.seed, backend="interp", resume=checkpoint)
    for result, out in ((whole, tmp_path / "whole"), (resumed, tmp_path / "resumed")):
        write_outputs(out, game, result, window=10)
    for name in ("policy.npz", "curve.csv", "summary.json", "policy_usage.npz"):
        assert (tmp_path / "whole" / name).read_bytes() == (tmp_path / "resumed" / name).read_bytes(), name
    assert [d.state() for d in whole.streams] == [d.state() for d in resumed.streams]
    assert {k: v.ends.tolist() for k, v in whole.traces.items()} == {k: v.ends.tolist() for k, v in
                                                                       resumed.traces.items()}


def test_a_person_answers_each_games_user_turn_through_the_hook(tmp_path):
    """HierarchyEnv.user: the user's acts of each turn come from it (rdsl play), the invoking turn's after the
    invoked dialogue."""
    (tmp_path / "kid.rdl").write_text(KID)
    (tmp_path / "top.rdl").write_text(TOP)
    game = compile_file(tmp_path / "top.rdl")[0]
    henv = HierarchyEnv(game, trace=True)
    henv.reset(Draws(np.random.default_rng(0)))
    asked = []

    def person(node, env, act):
        asked.append((node, env.game.system_acts[act], env.turns))
        return [env.game.user_acts.index("No()")] if node == 1 else []

    henv.user = person
    gen, script = henv.session(), iter(["Play()", "Close()"])
    ev = next(gen)
    rewards = []
    try:
        while True:
            act = None
            if isinstance(ev, Decision):
                act = sys_act(henv.nodes[ev.node].game, "Ask()" if ev.node else next(script))
            elif isinstance(ev, Step) and ev.node == 1:
                rewards.append(ev.reward)
            ev = gen.send(act)
    except StopIteration:
        pass
    assert asked == [(1, "Ask()", 0), (0, "Play()", 0), (0, "Close()", 1)]  # the child's turn before the root's
    assert rewards == [-1.0]  # No(): whatever the simulated kid would have said
    assert henv.envs[1].history[-1].said == [game.children[0].user_acts.index("No()")]
