"""MaskablePPO (sb3-contrib) on the arm-imitation game through rdsl's Gymnasium face.

    pip install -e '.[sb3]'
    python examples/maskable_ppo.py                       # 5,000 steps, then 50 evaluation dialogues
    python examples/maskable_ppo.py --steps 20000 --episodes 200

The policy sees the current form (one-hot), the fields (normalised value indices) and the
belief features rather than the relational state id: a one-hot over the arm game's 873,823
states would be a very large first layer. MaskablePPO reads `env.action_masks()` before each
act, so it never takes a masked act. The script prints the mean reward per dialogue of the
trained policy and of a uniformly random masked policy, on the same evaluation seeds.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium
import numpy as np

import rdsl.envs  # noqa: F401  registers "rdsl/Dialogue-v0"

GAME = Path(__file__).resolve().parent.parent / "games" / "arm_imitation.rdl"


def make_env(game: str, max_turns: int | None):
    return gymnasium.make("rdsl/Dialogue-v0", game=game, channels="joint", max_turns=max_turns,
                          observe=("form", "fields", "belief"))


def evaluate(env, choose, episodes: int, seed: int) -> float:
    """Mean reward per dialogue over `episodes` dialogues seeded seed, seed+1, ..."""
    totals = []
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(choose(obs, info["action_mask"]))
            total += reward
            done = terminated or truncated
        totals.append(total)
    return float(np.mean(totals))


def main(argv: list[str] | None = None) -> dict:
    from sb3_contrib import MaskablePPO

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--game", default=str(GAME))
    p.add_argument("--steps", type=int, default=5000, help="training steps (system acts)")
    p.add_argument("--episodes", type=int, default=50, help="evaluation dialogues")
    p.add_argument("--max-turns", type=int, default=None, help="default: the game's learning block")
    p.add_argument("--n-steps", type=int, default=512, help="PPO rollout length")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    env = make_env(args.game, args.max_turns)
    model = MaskablePPO("MultiInputPolicy", env, n_steps=args.n_steps, batch_size=min(64, args.n_steps),
                        seed=args.seed, verbose=0, device="cpu")
    model.learn(total_timesteps=args.steps)

    def trained(obs, mask):
        action, _ = model.predict(obs, action_masks=mask, deterministic=True)
        return int(action)

    rng = np.random.default_rng(args.seed)

    def random_masked(obs, mask):
        return int(rng.choice(np.flatnonzero(mask)))

    eval_env = make_env(args.game, args.max_turns)
    result = {"steps": args.steps,
              "trained": evaluate(eval_env, trained, args.episodes, seed=10_000),
              "random": evaluate(eval_env, random_masked, args.episodes, seed=10_000)}
    print(f"MaskablePPO after {args.steps} steps: mean reward {result['trained']:.2f} per dialogue "
          f"over {args.episodes} dialogues (random masked policy: {result['random']:.2f})")
    return result


if __name__ == "__main__":
    main()
