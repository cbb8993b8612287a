"""rdsl.envs: the Gymnasium face (check_env on every game, seeding, masks, observations, MaskablePPO)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium", reason="gymnasium is not installed (it is a dependency of rdsl)")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import rdsl.envs  # noqa: E402,F401
from rdsl.compiler.compile import compile_file  # noqa: E402
from rdsl.envs import ENV_ID, DialogueGymEnv, belief_layout  # noqa: E402
from rdsl.runtime.env import DialogueEnv  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
GAME_FILES = sorted((ROOT / "games").glob("*.rdl"))
ARM = ROOT / "games" / "arm_imitation.rdl"
SMALL = sorted((Path(__file__).resolve().parent / "games").glob("*.rdl"))
# a root of a hierarchy (it declares a `subgame`): its Gymnasium modes are tested on their own
SMALL = [p for p in SMALL if not any(line.startswith("subgame ") for line in p.read_text().splitlines())]


def test_the_games_are_found():
    assert len(GAME_FILES) >= 3 and ARM in GAME_FILES


@pytest.mark.parametrize("path", GAME_FILES, ids=lambda p: p.stem)
def test_check_env_passes_for_every_game(path):
    env = DialogueGymEnv(path, channels="joint", render_mode="ansi")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    assert [str(w.message) for w in caught if "not having a spec" not in str(w.message)] == []
    made = gymnasium.make(ENV_ID, game=str(path), channels="joint")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(made.unwrapped)  # with a spec: check_env also makes the env again in every render mode
    assert [str(w.message) for w in caught] == []
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*different from the unwrapped")
        check_env(made)  # through gymnasium's wrappers


@pytest.mark.parametrize("path", SMALL, ids=lambda p: p.stem)
def test_check_env_passes_for_the_test_games(path):
    check_env(gymnasium.make(ENV_ID, game=str(path), render_mode="ansi").unwrapped)


def play(env, seed: int, policy_seed: int, episodes: int = 2):
    """A random masked policy: the trajectories (state, act, reward, terminated, truncated) of `episodes` episodes."""
    rng = np.random.default_rng(policy_seed)
    out = []
    obs, info = env.reset(seed=seed)
    for e in range(episodes):
        if e:
            obs, info = env.reset()
        traj = [int(obs["state"])]
        while True:
            act = int(rng.choice(np.flatnonzero(info["action_mask"])))
            obs, reward, terminated, truncated, info = env.step(act)
            traj.append((act, int(obs["state"]), reward, terminated, truncated, obs["belief"].tolist()))
            if terminated or truncated:
                break
        out.append(traj)
    return out


@pytest.mark.parametrize("path", GAME_FILES, ids=lambda p: p.stem)
def test_same_seed_same_trajectory(path):
    a = play(DialogueGymEnv(path), seed=5, policy_seed=1)
    b = play(gymnasium.make(ENV_ID, game=str(path)), seed=5, policy_seed=1)
    assert a == b
    others = [play(DialogueGymEnv(path), seed=s, policy_seed=1) for s in (6, 7, 8)]
    assert any(o != a for o in others)


def test_the_first_episode_is_the_core_envs_for_the_same_seed():
    game = compile_file(ARM)[0]
    env, core = DialogueGymEnv(game), DialogueEnv(game, channels="joint")
    rng = np.random.default_rng(3)
    obs, info = env.reset(seed=11)
    assert int(obs["state"]) == core.reset(11)
    while True:
        act = int(rng.choice(np.flatnonzero(info["action_mask"])))
        obs, reward, terminated, truncated, info = env.step(act)
        state, core_reward, done = core.step(act)
        assert (int(obs["state"]), reward, terminated or truncated, truncated) == (
            state, core_reward, done, core.truncated)
        if done:
            break


@pytest.mark.parametrize("path", GAME_FILES + SMALL, ids=lambda p: p.stem)
def test_random_masked_sampling_never_raises_and_respects_the_masks(path):
    env = DialogueGymEnv(path, masked="raise")
    env.action_space.seed(0)
    obs, info = env.reset(seed=0)
    steps = 0
    for _ in range(300):
        mask = info["action_mask"]
        assert mask.dtype == np.int8 and mask.shape == (env.action_space.n,)
        np.testing.assert_array_equal(mask, env.action_masks())
        np.testing.assert_array_equal(mask.astype(bool), env.core.mask)
        assert mask.any()
        act = env.action_space.sample(mask=mask)
        assert mask[act]
        obs, reward, terminated, truncated, info = env.step(act)
        assert info["masked"] is False
        steps += 1
        if terminated or truncated:
            obs, info = env.reset()
    assert steps == 300


def test_a_masked_act_raises_with_masked_raise():
    env = DialogueGymEnv(ARM, masked="raise")
    obs, info = env.reset(seed=0)
    masked = int(np.flatnonzero(info["action_mask"] == 0)[0])
    with pytest.raises(ValueError, match=r"is masked in form .*; allowed: Provide\(GameInstructions\)"):
        env.step(masked)
    with pytest.raises(ValueError, match="not in the action space"):
        env.step(env.action_space.n)
    lenient = DialogueGymEnv(ARM)
    lenient.reset(seed=0)
    for bad in (-1, lenient.action_space.n, 0.5):
        with pytest.raises(ValueError, match="not in the action space"):
            lenient.step(bad)


def test_a_masked_act_by_default_passes_the_turn():
    env = DialogueGymEnv(ARM, max_turns=3)
    obs, info = env.reset(seed=0)
    masked = int(np.flatnonzero(info["action_mask"] == 0)[0])
    for turn in (1, 2):
        obs2, reward, terminated, truncated, info2 = env.step(masked)
        assert info2["masked"] is True and reward == -1.0  # the game's turn reward
        assert int(obs2["state"]) == int(obs["state"]) and info2["turns"] == turn
        assert (terminated, truncated) == (False, False)
    obs2, reward, terminated, truncated, info2 = env.step(masked)
    assert (terminated, truncated) == (False, True)
    env5 = DialogueGymEnv(ARM, masked_reward=-5)
    env5.reset(seed=0)
    assert env5.step(masked)[1] == -5.0
    with pytest.raises(ValueError, match="masked must be"):
        DialogueGymEnv(ARM, masked="ignore")


def test_stepping_before_reset_or_after_the_end_is_an_error():
    env = DialogueGymEnv(ARM, max_turns=1)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    *_, terminated, truncated, _ = env.step(0)
    assert truncated and not terminated
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)


@pytest.mark.parametrize("path", GAME_FILES, ids=lambda p: p.stem)
def test_observation_contents(path):
    env = DialogueGymEnv(path, observe=("state", "belief", "form", "fields"))
    layout = belief_layout(env.game)
    assert env.observation_space["belief"].shape == (len(layout),) and layout[-1] == "turns/max_turns"
    obs, info = env.reset(seed=2)
    rng = np.random.default_rng(2)
    seen_evidence = False
    while True:
        assert env.observation_space.contains(obs)
        assert int(obs["state"]) == env.core.state == env.state
        assert int(obs["form"]) == env.core.form and info["form"] == env.game.form_names[env.core.form]
        assert env.game.space.decode(int(obs["state"]))[0] == env.core.form
        belief = obs["belief"]
        assert belief.dtype == np.float32 and belief.min() >= 0.0 and belief.max() <= 1.0
        assert belief[-1] == pytest.approx(env.core.turns / env.core.max_turns)
        i = 0
        for b in env.game.model.beliefs:
            tracker = env.core.ctx.beliefs[b.name]
            k = len(next(n for n in b.nodes if n.name == b.estimate).states)
            for post in tracker.posteriors():
                part = belief[i:i + k]
                if post is None:
                    assert not part.any()
                else:
                    seen_evidence = True
                    np.testing.assert_allclose(part, post, rtol=1e-5, atol=1e-6)
                    assert part.sum() == pytest.approx(1.0, abs=1e-5)
                i += k
            assert belief[i] == pytest.approx(tracker.score(), abs=1e-6)
            i += 1
        assert i == len(layout) - 1
        act = int(rng.choice(np.flatnonzero(info["action_mask"])))
        obs, reward, terminated, truncated, info = env.step(act)
        if terminated or truncated:
            break
    assert seen_evidence or not env.game.model.beliefs or env.core.turns < 3


def test_terminated_at_the_goal_truncated_at_the_turn_limit():
    # wayfinding: Provide(Route) after the slots are filled reaches the goal form; play greedily until it does
    env = DialogueGymEnv(ROOT / "games" / "wayfinding.rdl")
    outcomes = set()
    for seed in range(30):
        _, info = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        while True:
            _, _, terminated, truncated, info = env.step(int(rng.choice(np.flatnonzero(info["action_mask"]))))
            assert not (terminated and truncated)
            if terminated or truncated:
                outcomes.add("terminated" if terminated else "truncated")
                assert env.core.truncated == truncated
                if terminated:
                    assert env.core.form == env.game.model.goal
                else:
                    assert env.core.turns == env.core.max_turns
                break
    assert "terminated" in outcomes
    short = DialogueGymEnv(ARM, max_turns=2)
    _, info = short.reset(seed=0)
    short.step(0)
    _, _, terminated, truncated, info = short.step(int(np.flatnonzero(info["action_mask"])[0]))
    assert truncated or terminated


def test_the_game_may_be_a_file_a_directory_or_a_compiled_game(tmp_path):
    game = compile_file(ARM)[0]
    game.save(tmp_path / "arm")
    runs = [play(DialogueGymEnv(g), seed=4, policy_seed=4, episodes=1) for g in (ARM, str(ARM), tmp_path / "arm", game)]
    assert all(r == runs[0] for r in runs)
    unbound = gymnasium.make(ENV_ID, game=str(ARM), unbind=["Gestures.sequence"], max_turns=7)
    assert unbound.observation_space["state"].n == 63 and unbound.unwrapped.core.max_turns == 7
    with pytest.raises(FileNotFoundError):
        DialogueGymEnv(tmp_path / "nothing.rdl")
    with pytest.raises(ValueError, match="unbind"):
        DialogueGymEnv(game, unbind=["Gestures.sequence"])
    with pytest.raises(ValueError, match="unknown channel"):
        DialogueGymEnv(game, channels="smell")
    with pytest.raises(ValueError, match="observe"):
        DialogueGymEnv(game, observe=("pixels",))


def test_render_ansi_shows_the_last_turn():
    env = gymnasium.make(ENV_ID, game=str(ARM), render_mode="ansi")
    env.reset(seed=1)
    text = env.render()
    assert "turn 0" in text and "allowed: Provide(GameInstructions)" in text
    env.step(0)
    text = env.render()
    assert "robot: Provide(GameInstructions)" in text and "user said:" in text and "perceived:" in text
    heard = False
    for _ in range(40):
        if env.unwrapped.core.done:
            env.reset()
        env.step(int(np.flatnonzero(env.unwrapped.action_masks())[-1]))
        text = env.render()
        heard = heard or " heard: " in text
    assert heard  # a recognition on a channel: "speech heard: Move(...) @ 0.87"
    assert DialogueGymEnv(ARM).render() is None


def test_import_rdsl_stays_light_and_make_works_without_the_import():
    code = ("import sys, rdsl, rdsl.runtime.env; print(json.dumps('gymnasium' in sys.modules))")
    r = subprocess.run([sys.executable, "-c", "import json;" + code], capture_output=True, text=True, check=True)
    assert json.loads(r.stdout) is False
    code = ("import gymnasium; env = gymnasium.make('rdsl.envs:rdsl/Dialogue-v0', game=sys.argv[1]);"
            "obs, info = env.reset(seed=0); print(int(obs['state']), info['form'])")
    r = subprocess.run([sys.executable, "-c", "import sys;" + code, str(ARM)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["0", "l01"]


@pytest.mark.skipif(importlib.util.find_spec("sb3_contrib") is None,
                    reason="sb3-contrib is not installed: pip install -e '.[sb3]' to run the MaskablePPO example")
def test_maskable_ppo_example_runs(capsys):
    spec = importlib.util.spec_from_file_location("maskable_ppo", ROOT / "examples" / "maskable_ppo.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    result = example.main(["--steps", "128", "--n-steps", "64", "--episodes", "2", "--max-turns", "20"])
    assert set(result) == {"steps", "trained", "random"} and np.isfinite(result["trained"])
    assert "MaskablePPO after 128 steps: mean reward" in capsys.readouterr().out


@pytest.mark.parametrize("action", [None, float("inf"), 1.0, 0.5, True, np.bool_(False), 1 + 0j, "1",
                                    np.array([0, 1]), [0], -1, 10**6])
def test_every_invalid_action_is_a_value_error(action):
    env = DialogueGymEnv(compile_file(ARM)[0])
    env.reset(seed=0)
    with pytest.raises(ValueError, match="is not in the action space"):
        env.step(action)


def test_integer_actions_of_every_kind_are_accepted():
    env = DialogueGymEnv(compile_file(ARM)[0])
    for action in (0, np.int64(0), np.array(0), np.uint8(0)):
        env.reset(seed=0)
        env.step(action)


@pytest.mark.parametrize("kwargs, message", [({"max_turns": 0}, "max_turns 0"), ({"max_turns": -3}, "max_turns -3"),
                                             ({"masked_reward": float("nan")}, "masked_reward nan"),
                                             ({"masked_reward": float("inf")}, "masked_reward inf")])
def test_settings_that_cannot_work_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DialogueGymEnv(compile_file(ARM)[0], **kwargs)


# ------------------------------------------------------------------ a game with sub-games (design section 4.5)
F_ROOT = ROOT / "tests" / "fixtures" / "hierarchy_faces" / "f_root.rdl"


def test_check_env_passes_for_a_hierarchys_root_mode():
    env = DialogueGymEnv(F_ROOT, render_mode="ansi")
    assert env.hierarchy == "root" and env.action_space.n == len(env.game.system_acts) == 4
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    assert [str(w.message) for w in caught if "not having a spec" not in str(w.message)] == []
    check_env(gymnasium.make(ENV_ID, game=str(F_ROOT), hierarchy="root").unwrapped)


def reference_sessions(seed: int, acts_seed: int, sessions: int = 3):
    """The same sessions as the root mode's, driven here on HierarchyEnv: per root turn (act, r_root + the
    sub-game's total, τ, R), the sub-games' agents learning from the gym's agent stream."""
    from rdsl.envs import SubAgents
    from rdsl.runtime.draws import Draws
    from rdsl.runtime.hierarchy import Decision, HierarchyEnv, Start, Step

    game = compile_file(F_ROOT)[0]
    session = HierarchyEnv(game, trace=True)
    agents = SubAgents(session)
    env_draws = Draws(np.random.default_rng(seed))
    agent_draws = Draws(np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0]))
    rng, out = np.random.default_rng(acts_seed), []
    session.reset(env_draws)
    for _ in range(sessions):
        events, turns = session.session(), []
        event, total = next(events), None
        while True:
            answer = None
            if isinstance(event, Decision):
                answer = (int(rng.choice(np.flatnonzero(session.root.mask))) if event.node == 0
                          else agents.choose(event, agent_draws))
            elif isinstance(event, Start):
                agents.start(event)
            elif isinstance(event, Step):
                if event.node:
                    agents.observe(event)
                else:
                    inv = event.invocation
                    turns.append((event.act, event.own + (inv.total if inv else 0.0), event.duration, event.reward))
            try:
                event = events.send(answer)
            except StopIteration as stop:
                total = stop.value.total
                break
        out.append((turns, total))
    return out


def test_root_mode_steps_are_the_hierarchys_turns():
    """Each step of the root mode is one root turn of HierarchyEnv's session: an invoking act runs the sub-game's
    whole dialogue, its reward is every primitive reward of the turn, `duration` τ and `discounted` R."""
    env = DialogueGymEnv(F_ROOT)
    rng = np.random.default_rng(4)
    obs, info = env.reset(seed=9)
    mine = []
    for e in range(6):
        if e:
            obs, info = env.reset()
        turns = []
        while True:
            act = int(rng.choice(np.flatnonzero(info["action_mask"])))
            obs, reward, terminated, truncated, info = env.step(act)
            turns.append((act, reward, info["duration"], info["discounted"]))
            if terminated or truncated:
                break
        mine.append((turns, sum(t[1] for t in turns)))
    reference = reference_sessions(9, 4, 6)
    assert [t for t, _ in mine] == [t for t, _ in reference]
    for (_, total), (_, expected) in zip(mine, reference):
        assert total == pytest.approx(expected)  # the session's total, summed in another order
    invoked = [t for turns, _ in mine for t in turns if t[2] > 1]
    assert invoked and all(env.game.system_acts[a] == "Play()" for a, *_ in invoked)
    assert env.sub_agents.episodes[1] == len(invoked) and env.sub_agents.agents[1].q  # the child learned


def test_hierarchy_modes_that_do_not_apply_are_refused():
    with pytest.raises(ValueError, match="for a game with sub-games; arm_imitation invokes none"):
        DialogueGymEnv(ARM, hierarchy="root")
    with pytest.raises(ValueError, match="hierarchy must be 'root' or 'flat'"):
        DialogueGymEnv(F_ROOT, hierarchy="both")


def test_check_env_passes_for_a_hierarchys_flat_mode():
    from rdsl.envs import FlatSessionGymEnv

    env = FlatSessionGymEnv(F_ROOT, render_mode="ansi")
    assert env.offsets == [0, 4] and env.action_space.n == 4 + 3
    # ids: the root's 7 states, then the child's 3 under each of (7 root states × 1 act invoking it)
    assert (env.bases, env.blocks, env.observation_space["state"].n) == ([0, 7], [7, 21], 28)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    assert [str(w.message) for w in caught if "not having a spec" not in str(w.message)] == []
    made = gymnasium.make(ENV_ID, game=str(F_ROOT), hierarchy="flat")
    assert isinstance(made.unwrapped, FlatSessionGymEnv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(made.unwrapped)
    assert [str(w.message) for w in caught] == []


def test_flat_mode_steps_are_every_games_turns():
    """Each flat step is one primitive turn of whichever game is running; an episode's rewards add up to the
    session's total; the state is the composite id of (the invoker's id, the invoking act, the child's state)."""
    from rdsl.envs import FlatSessionGymEnv
    from rdsl.runtime.draws import Draws
    from rdsl.runtime.hierarchy import Decision, HierarchyEnv

    env = FlatSessionGymEnv(F_ROOT, masked="raise")
    game = env.game
    session = HierarchyEnv(game, trace=True)
    session.reset(Draws(np.random.default_rng(5)))
    mine, theirs = np.random.default_rng(8), np.random.default_rng(8)
    obs, info = env.reset(seed=5)
    seen_child = False
    for _ in range(6):
        events = session.session()
        event, root_state = next(events), None
        rewards, turns = [], []
        while True:
            if isinstance(event, Decision):
                live = session.envs[event.node]
                act = int(theirs.choice(np.flatnonzero(live.mask)))
                assert info["game"] == session.nodes[event.node].label and int(obs["game"]) == event.node
                if event.node == 0:
                    root_state = event.state
                    assert int(obs["state"]) == event.state
                else:  # the child's 3 states under the root's state at its invoking act (the one act j = 0)
                    seen_child = True
                    assert int(obs["state"]) == 7 + root_state * 3 + event.state
                flat = int(mine.choice(np.flatnonzero(info["action_mask"])))
                assert flat == env.offsets[event.node] + act  # the same draw over the same allowed acts
                obs, reward, terminated, truncated, info = env.step(flat)
                rewards.append(reward)
                turns.append((terminated, truncated))
            try:
                event = events.send(act if isinstance(event, Decision) else None)
            except StopIteration as stop:
                total = stop.value
                break
        assert sum(rewards) == pytest.approx(total.total)
        assert turns[-1] == (session.root.done and not session.root.truncated, session.root.truncated)
        obs, info = env.reset()
    assert seen_child
    with pytest.raises(ValueError, match=r"act 4 is masked: the active game is f_root"):
        env.step(4)  # the child's first act, while the root decides


def test_root_mode_with_a_policy_keeps_the_sub_games_greedy(tmp_path):
    """policy=: each sub-game acts greedily with the hierarchy's values and learns nothing."""
    from rdsl.cli import main
    from rdsl.runtime.train import load_policies

    assert main(["train", str(F_ROOT), "--dialogues", "200", "--seed", "2", "--out", str(tmp_path), "--json"]) == 0
    env = DialogueGymEnv(F_ROOT, policy=tmp_path / "policy.npz")
    learned = load_policies(tmp_path / "policy.npz", env.game)[0]["quick"].q
    child = env.sub_agents.agents[1]
    assert not env.sub_agents.learning and child.q == learned
    obs, info = env.reset(seed=0)
    played = 0
    for _ in range(40):
        obs, reward, terminated, truncated, info = env.step(0 if info["action_mask"][0] else 2)  # Play() or Close()
        played += info["duration"] > 1
        if terminated or truncated:
            obs, info = env.reset()
    assert played and child.q == learned  # nothing learned, in any of its invocations
    with pytest.raises(ValueError, match="for a game with sub-games"):
        DialogueGymEnv(ARM, policy=tmp_path / "policy.npz")
