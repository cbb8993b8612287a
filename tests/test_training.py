"""The agent and training: masks, where values live, the semi-Markov update, learning on the
arm game, determinism, and the `rdsl train` / `rdsl simulate` commands."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rdsl.runtime import train as T
from rdsl.runtime.agent import QAgent, Settings
from rdsl.runtime.draws import Draws
from rdsl.runtime.env import DialogueEnv

from runtime_helpers import ARM, GAMES, ROOT, form, game, sys_act


def rdsl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rdsl.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


# --------------------------------------------------------------------------- masks and values


@pytest.fixture(scope="module")
def arm_run():
    """One training run on the arm game, every step checked against the mask."""
    g = game("arm")
    checked = {"steps": 0, "bad": []}
    original = DialogueEnv.step

    def guarded(self, act):
        checked["steps"] += 1
        if not self.mask[act]:
            checked["bad"].append((self.form, act))
        return original(self, act)

    mp = pytest.MonkeyPatch()
    mp.setattr(DialogueEnv, "step", guarded)
    try:
        result = T.train(g, Settings.from_game(g, dialogues=1500), seed=0, backend="interp")  # steps DialogueEnv
    finally:
        mp.undo()
    return g, result, checked


def test_the_agent_never_takes_a_masked_act(arm_run):
    g, result, checked = arm_run
    assert checked["steps"] == int(result.turns.sum()) > 10_000
    assert checked["bad"] == []


def test_choose_only_returns_allowed_acts():
    g = game("arm")
    agent = QAgent(g, Settings.from_game(g, epsilon=1.0))
    rng = Draws(np.random.default_rng(0))
    for f in range(len(g.form_names)):
        allowed = set(np.flatnonzero(g.mask[f]).tolist())
        if not allowed:
            continue
        sid = g.space.offsets[f]
        picks = {agent.choose(sid, f, rng) for _ in range(50)}
        assert picks <= allowed
        if len(allowed) > 1:
            assert picks == allowed  # epsilon 1 explores every allowed act
            row = np.full(len(g.system_acts), np.nan)
            row[sorted(allowed)] = np.arange(len(allowed), dtype=float)  # the last allowed act is best
            agent.load_table(g, np.array([sid]), row[None, :])
            assert agent.choose(sid, f, rng, explore=False) == max(allowed)  # greedy: the best value


def test_values_only_for_states_with_a_choice(arm_run):
    g, result, _ = arm_run
    q = result.agent.q
    assert len(q) > 100
    for sid, values in q.items():
        f, _ = g.space.decode(sid)
        n = int(g.mask[f].sum())
        assert n >= 2, g.form_names[f]
        assert np.asarray(values).shape == (n,)
    states, table = result.agent.table(g)
    assert list(states) == sorted(q)
    for sid, row in zip(states, table):
        f, _ = g.space.decode(int(sid))
        assert np.isnan(row[~g.mask[f]]).all() and not np.isnan(row[g.mask[f]]).any()


def test_semi_markov_update_bootstraps_over_forced_states():
    g = game("semi")
    s = Settings.from_game(g, epsilon=0.0)
    assert (s.alpha, s.gamma) == (0.5, 0.9)
    agent = QAgent(g, s)
    env = DialogueEnv(g, trace=False)
    go, quit_, step = sys_act(g, "Go()"), sys_act(g, "Quit()"), sys_act(g, "Step()")
    choice = g.space.encode(form(g, "c"), [])

    def play(acts, episode):
        state = env.reset(0)
        agent.begin(episode)
        rewards = []
        for a in acts:
            f = env.form
            nxt, r, done = env.step(a)
            agent.observe(state, f, a, r, nxt, env.form, done)
            rewards.append(r)
            state = nxt
        assert done
        return rewards

    rewards = play([go, step, step, quit_], 0)
    assert rewards == [-1.0, -3.0, -3.0, 9.0]
    # only the decision state holds values; the forced states f1, f2 none
    assert set(agent.q) == {choice}
    go_i, quit_i = 0, 1  # positions among the allowed acts (Go, Quit)
    g1 = -1 + 0.9 * -3 + 0.81 * -3  # the decision's discounted rewards over its forced steps
    q_go = 0.5 * (g1 + 0.729 * 0.0)  # bootstrapped from the next decision state (values still 0)
    q_quit = 0.5 * 9.0  # terminal: no bootstrap
    np.testing.assert_allclose(np.asarray(agent.q[choice])[[go_i, quit_i]], [q_go, q_quit], rtol=0, atol=1e-12)

    play([go, step, step, quit_], 1)
    q_go = q_go + 0.5 * (g1 + 0.729 * max(q_go, q_quit) - q_go)
    q_quit = q_quit + 0.5 * (9.0 - q_quit)
    np.testing.assert_allclose(np.asarray(agent.q[choice])[[go_i, quit_i]], [q_go, q_quit], rtol=0, atol=1e-12)
    assert agent.choose(choice, form(g, "c"), Draws(np.random.default_rng(0)), explore=False) == quit_


def test_training_the_semi_game_learns_to_quit():
    g = game("semi")
    result = T.train(g, Settings.from_game(g), seed=3)
    assert set(result.agent.q) == {g.space.encode(form(g, "c"), [])}
    values = result.agent.q[g.space.encode(form(g, "c"), [])]
    assert values[1] > values[0]  # Quit beats Go
    assert (T.evaluate(g, result.agent, 10, seed=0) == 9.0).all()  # greedy: quit at once


def test_schedules_decay_epsilon_and_alpha():
    g = game("arm")
    s = Settings.from_game(g, alpha_decay=0.5, alpha_min=0.01)
    assert (s.epsilon, s.epsilon_decay, s.epsilon_min) == (0.3, 0.9995, 0.01)
    assert (s.dialogues, s.max_turns, s.gamma) == (10_000, 80, 0.99)
    agent = QAgent(g, s)
    agent.begin(0)
    assert (agent.epsilon, agent.alpha) == (0.3, 0.1)
    agent.begin(1000)
    assert agent.epsilon == pytest.approx(0.3 * 0.9995**1000) and agent.alpha == 0.01
    agent.begin(100_000)
    assert agent.epsilon == 0.01


# --------------------------------------------------------------------------- learning and determinism


def test_learning_raises_the_reward_on_the_arm_game(arm_run):
    g, result, _ = arm_run
    first, last = result.window_means(300)
    # seed 0 gives about 15 -> 56; the margin is wide
    assert last > first + 20, (first, last)
    assert last > 40


def test_the_learned_policy_beats_a_random_one(arm_run):
    g, result, _ = arm_run
    greedy = T.evaluate(g, result.agent, 200, seed=100)
    random = T.evaluate(g, None, 200, seed=100)
    assert greedy.mean() > random.mean() + 10, (greedy.mean(), random.mean())  # seed 0: about 52 against 28


def test_training_is_deterministic():
    g = game("arm")
    s = Settings.from_game(g, dialogues=150)
    a, b = T.train(g, s, seed=4), T.train(g, s, seed=4)
    np.testing.assert_array_equal(a.rewards, b.rewards)
    np.testing.assert_array_equal(a.turns, b.turns)
    assert a.agent.q.keys() == b.agent.q.keys()
    assert all(np.array_equal(np.asarray(a.agent.q[k]), np.asarray(b.agent.q[k])) for k in a.agent.q)
    c = T.train(g, s, seed=5)
    assert not np.array_equal(a.rewards, c.rewards)


# --------------------------------------------------------------------------- rdsl train / simulate


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    base = tmp_path_factory.mktemp("train")
    runs = []
    for name in ("a", "b"):
        out = base / name
        p = rdsl("train", ARM, "--dialogues", 400, "--window", 100, "--seed", 0, "--out", out, "--json")
        runs.append((out, p))
    return runs


def test_train_json_and_files(trained):
    out, p = trained[0]
    assert p.returncode == 0, p.stderr
    assert p.stderr == ""  # no progress bar with --json or off a terminal
    info = json.loads(p.stdout)
    for key in ("dialogues", "window", "first_mean", "last_mean", "turns", "seconds"):
        assert key in info
    assert info["dialogues"] == 400 and info["window"] == 100 and info["seed"] == 0
    assert sorted(x.name for x in out.iterdir()) == ["curve.csv", "policy.npz", "policy_usage.npz", "summary.json"]

    lines = (out / "curve.csv").read_text().splitlines()
    assert lines[0] == "dialogue,reward,turns" and len(lines) == 401
    rewards = np.array([float(x.split(",")[1]) for x in lines[1:]])
    turns = np.array([int(x.split(",")[2]) for x in lines[1:]])
    assert info["first_mean"] == pytest.approx(rewards[:100].mean())
    assert info["last_mean"] == pytest.approx(rewards[-100:].mean())
    assert info["turns"] == int(turns.sum())

    summary = json.loads((out / "summary.json").read_text())
    assert summary["first_mean"] == info["first_mean"] and summary["dialogues"] == 400

    g = game("arm")
    with np.load(out / "policy.npz", allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        states, q = np.array(z["states"]), np.array(z["q"])
    assert meta["source_hash"] == g.source_hash
    assert meta["seed"] == 0 and meta["settings"]["dialogues"] == 400
    assert q.shape == (len(states), len(g.system_acts))
    agent, _ = T.load_policy(out / "policy.npz", g)
    assert set(agent.q) == set(states.tolist())


def test_train_twice_gives_identical_files(trained):
    (a, pa), (b, pb) = trained
    assert pa.returncode == pb.returncode == 0
    for name in ("policy.npz", "curve.csv", "summary.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_train_rejects_an_unknown_channel():
    p = rdsl("train", GAMES / "semi.rdl", "--dialogues", 5, "--channels", "smell", "--json")
    assert p.returncode == 2 and "smell" in p.stderr and "Traceback" not in p.stderr


def test_simulate_with_a_policy_prints_table_2(trained):
    out, _ = trained[0]
    p = rdsl("simulate", ARM, "--policy", out / "policy.npz", "--seed", 3, "-n", 2)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    robot = [x for x in lines if x.startswith("Robot")]
    assert robot and all(x.split()[1] in game("arm").form_names for x in robot)
    assert any(x.split()[1] == "l01" and "Provide(GameInstructions)" in x for x in robot)
    assert any(x.startswith("User") for x in lines)
    assert any(x.strip().startswith("heard:") and "speech:" in x for x in lines)
    assert lines[-1].startswith("-- ")


def test_a_policy_of_another_game_is_a_clear_error(tmp_path):
    out = tmp_path / "semi"
    p = rdsl("train", GAMES / "semi.rdl", "--dialogues", 20, "--out", out, "--json")
    assert p.returncode == 0, p.stderr
    policy = out / "policy.npz"
    p = rdsl("simulate", ARM, "--policy", policy)
    assert p.returncode == 1
    assert str(policy) in p.stderr and "Traceback" not in p.stderr
    with pytest.raises(T.PolicyError, match="another game"):
        T.load_policy(policy, game("arm"))


def test_a_missing_or_damaged_policy_is_a_clear_error(tmp_path):
    missing = tmp_path / "none.npz"
    p = rdsl("simulate", GAMES / "semi.rdl", "--policy", missing)
    assert p.returncode == 1 and str(missing) in p.stderr and "Traceback" not in p.stderr
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(T.PolicyError, match="bad.npz"):
        T.load_policy(bad, game("semi"))


def test_a_run_shorter_than_its_window_says_the_window_it_used(tmp_path, capsys):
    from rdsl.cli import main

    quiz = Path(__file__).resolve().parent.parent / "games" / "quiz.rdl"
    assert main(["train", str(quiz), "--dialogues", "50", "--window", "1000", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "first 50: mean reward" in out and "1,000" not in out
    assert json.loads((tmp_path / "summary.json").read_text())["window"] == 50
