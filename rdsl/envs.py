"""Gymnasium face: any compiled game as a `gymnasium.Env`.

    import gymnasium
    import rdsl.envs  # registers "rdsl/Dialogue-v0"

    env = gymnasium.make("rdsl/Dialogue-v0", game="games/arm_imitation.rdl", channels="joint")
    obs, info = env.reset(seed=7)
    obs, reward, terminated, truncated, info = env.step(int(info["action_mask"].nonzero()[0][0]))

Without the import, gymnasium's module prefix loads it: ``gymnasium.make("rdsl.envs:rdsl/Dialogue-v0", ...)``
(gymnasium 1.x has no entry-point plugins).

* **Actions**: ``Discrete(n_system_acts)``, in the order of ``game.system_acts``.
* **Observation**: a ``Dict``; by default ``{"state": Discrete(relational_states), "belief": Box(0, 1, (F,))}``.
  ``observe=`` picks the keys from ``state`` (the relational state id), ``belief`` (below),
  ``form`` (``Discrete(n_forms)``, the current form's index) and ``fields`` (``Box(0, 1, (n_fields,))``,
  each field's value index divided by its domain size − 1; the propositional state, for neural
  policies, since a one-hot over the relational states is huge).
* **Belief features**, float32 in [0, 1], for each belief in declaration order: its posterior over
  the estimate node's states in each slot, ``slots × states`` flattened slot-major (a row of zeros
  for a slot without evidence), then its score ``belief(name)``; after all the beliefs, one last
  feature: the turns taken divided by ``max_turns``. ``belief_layout(game)`` names every feature.
* **info** at reset and at every step: ``action_mask`` (a new ``np.int8`` array, 1 where the act is
  allowed: gymnasium's convention, so ``env.action_space.sample(mask=info["action_mask"])`` works;
  ``action_masks()`` returns the same for sb3-contrib's MaskablePPO), ``form`` (its name),
  ``turns`` and, after a step, ``masked`` (whether the act was masked).
* **Masked acts.** Every act of the action space may be passed to ``step`` (``check_env`` samples
  acts without a mask). With ``masked="skip"`` (the default) a masked act is not performed: the turn
  passes with nothing said and costs ``masked_reward`` (default: the game's ``turn`` reward).
  With ``masked="raise"`` it raises ``ValueError``. An act outside the action space always raises.
* **Episodes.** ``terminated`` when the goal form holds; ``truncated`` at ``max_turns``.
* **Seeding.** ``reset(seed=s)`` reseeds ``self.np_random`` and the dialogue draws from it: the
  same seed gives the same episodes, and the first one is the one ``DialogueEnv.reset(s)`` gives.
  ``reset()`` without a seed goes on with the same stream.
* **Rendering.** ``render_mode="ansi"``: ``render()`` returns the last turn as text.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from rdsl.compiler.game import CompiledGame
from rdsl.runtime.draws import Draws
from rdsl.runtime.env import FALSE_ALARM, DialogueEnv, TurnRecord

ENV_ID = "rdsl/Dialogue-v0"
OBSERVATION_KEYS = ("state", "belief", "form", "fields")

_compiled: dict[tuple, CompiledGame] = {}


def load_game(game: str | os.PathLike | CompiledGame, unbind: tuple[str, ...] | list[str] = (),
              max_states: int | None = None) -> CompiledGame:
    """A CompiledGame from a game, a compiled-game directory or a `.rdl` file (compiled once per file version)."""
    if isinstance(game, CompiledGame):
        if unbind:
            raise ValueError("unbind applies when compiling a .rdl file, not to a CompiledGame")
        return game
    path = Path(game)
    if path.is_dir():
        if unbind:
            raise ValueError(f"{path}: unbind applies when compiling a .rdl file, not to a compiled game")
        return CompiledGame.load(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no game file or compiled-game directory here")
    from rdsl.compiler.compile import DEFAULT_STATE_BUDGET, compile_file
    from rdsl.diagnostics import RdslError

    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size, tuple(sorted(unbind)), max_states)
    hit = _compiled.get(key)
    if hit is None:
        try:
            hit, _, _ = compile_file(path, budget=max_states or DEFAULT_STATE_BUDGET, unbind=tuple(unbind))
        except RdslError as e:
            first = "; ".join(d.message for d in e.diagnostics if d.is_error)
            raise ValueError(f"{path}: the game does not compile: {first}") from e
        _compiled[key] = hit
    return hit


def belief_layout(game: CompiledGame) -> list[str]:
    """The name of each belief feature: `belief[slot]=state`, `belief.score`, then `turns/max_turns`."""
    names = []
    for b in game.model.beliefs:
        states = next(n for n in b.nodes if n.name == b.estimate).states
        names += [f"{b.name}[{i}]={s}" for i in range(b.slots) for s in states]
        names.append(f"{b.name}.score")
    names.append("turns/max_turns")
    return names


class DialogueGymEnv(gymnasium.Env):
    """One simulated dialogue of a compiled game per episode (see the module's docstring)."""

    # a plain class attribute, as gymnasium.Env declares it (a ClassVar would clash with the base's declaration)
    metadata = {"render_modes": ["ansi"], "render_fps": 4}  # noqa: RUF012
    action_space: spaces.Discrete  # one action per system act (the base declares any Space)

    def __init__(self, game: str | os.PathLike | CompiledGame, channels: str | None = "joint",
                 max_turns: int | None = None, unbind: tuple[str, ...] | list[str] = (),
                 max_states: int | None = None, observe: tuple[str, ...] | list[str] = ("state", "belief"),
                 masked: str = "skip", masked_reward: float | None = None, render_mode: str | None = None):
        if max_turns is not None and (not isinstance(max_turns, (int, np.integer)) or isinstance(max_turns, bool)
                                      or max_turns < 1):
            raise ValueError(f"max_turns {max_turns!r} is not a whole number from 1")
        if masked_reward is not None and not (isinstance(masked_reward, (int, float, np.number))
                                              and math.isfinite(masked_reward)):
            raise ValueError(f"masked_reward {masked_reward!r} is not a finite number")
        self.game = load_game(game, unbind, max_states)
        self.core = DialogueEnv(self.game, channels=channels, max_turns=max_turns, trace=True)
        if masked not in ("skip", "raise"):
            raise ValueError(f"masked must be 'skip' or 'raise', not {masked!r}")
        unknown = [k for k in observe if k not in OBSERVATION_KEYS]
        if unknown or not observe:
            raise ValueError(f"observe: {unknown or 'nothing'}; choose from {', '.join(OBSERVATION_KEYS)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.masked = masked
        self.masked_reward = masked_reward
        self.render_mode = render_mode
        self.observe = tuple(observe)
        m = self.game.model
        self._beliefs = [(self.core.trackers[b.name], b.slots,
                          len(next(n for n in b.nodes if n.name == b.estimate).states)) for b in m.beliefs]
        self.n_belief_features = sum(s * k + 1 for _, s, k in self._beliefs) + 1
        self._sizes = np.array([max(f.domain.size - 1, 1) for f in m.fields], dtype=np.float64)
        every = {
            "state": spaces.Discrete(self.game.relational_states),
            "belief": spaces.Box(0.0, 1.0, (self.n_belief_features,), dtype=np.float32),
            "form": spaces.Discrete(len(m.forms)),
            "fields": spaces.Box(0.0, 1.0, (len(m.fields),), dtype=np.float32),
        }
        self.observation_space = spaces.Dict({k: every[k] for k in self.observe})
        self.action_space = spaces.Discrete(len(m.system_acts))
        self._draws: Draws | None = None
        self._draws_for: np.random.Generator | None = None
        self._last: tuple[str, int] | None = None

    def _action(self, action) -> int:
        """An action as an int, or ValueError: integers only (numpy's and 0-d integer arrays too), never a
        bool, a float, None or an array of several."""
        if isinstance(action, np.ndarray) and action.ndim == 0:
            action = action[()]
        ok = isinstance(action, (int, np.integer)) and not isinstance(action, (bool, np.bool_))
        if not ok or not 0 <= int(action) < self.action_space.n:
            raise ValueError(f"action {action!r} is not in the action space Discrete({self.action_space.n}): "
                             "give a whole number")
        return int(action)

    # ------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        if self._draws is None or seed is not None or self._draws_for is not rng:
            self._draws, self._draws_for = Draws(rng), rng
        self.core.reset(self._draws)
        self._last = None
        return self._observation(), self._info()

    def step(self, action):
        core = self.core
        if core.ctx is None or core.done:
            raise RuntimeError("call reset() before step(), and again after an episode ends")
        act = self._action(action)
        masked = not core.mask[act]
        if masked:
            form = self.game.form_names[core.form]
            if self.masked == "raise":
                raise ValueError(f"act {act} ({self.game.system_acts[act]}) is masked in form {form}; "
                                 f"allowed: {', '.join(self.game.system_acts[a] for a in core.allowed())}")
            if self.masked_reward is not None:
                reward = float(self.masked_reward)
            else:
                turn = core.run.turn_reward
                reward = float(turn(core.ctx)) if turn is not None else 0.0
            core.turns += 1
            if core.turns >= core.max_turns:
                core.done = core.truncated = True
        else:
            _, reward, _ = core.step(act)
        self._last = ("masked" if masked else "turn", act)
        info = self._info()
        info["masked"] = masked
        return self._observation(), float(reward), bool(core.done and not core.truncated), bool(core.truncated), info

    def action_masks(self) -> np.ndarray:
        """The allowed acts of the current state (an int8 array, 1 where allowed), as MaskablePPO asks for them."""
        return np.array(self.core.mask, dtype=np.int8)

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        return self.describe_last_turn()

    # ------------------------------------------------------------ reading
    @property
    def state(self) -> int:
        return self.core.state

    def belief_features(self) -> np.ndarray:
        out = np.zeros(self.n_belief_features, dtype=np.float32)
        i = 0
        for tracker, slots, k in self._beliefs:
            posts = tracker.posteriors()
            for s in range(slots):
                if posts[s] is not None:
                    out[i + s * k:i + (s + 1) * k] = posts[s]
            i += slots * k
            out[i] = tracker.score()
            i += 1
        out[i] = self.core.turns / self.core.max_turns
        return np.clip(out, 0.0, 1.0, out=out)

    def describe_last_turn(self) -> str:
        g, core = self.game, self.core
        lines = []
        if self._last is None:
            lines.append(f"turn 0 · form {g.form_names[core.form]}")
        elif self._last[0] == "masked":
            lines.append(f"turn {core.turns} · robot: {g.system_acts[self._last[1]]} is masked: the turn passes")
        else:
            rec: TurnRecord = core.history[-1]
            lines.append(f"turn {core.turns} · robot: {g.system_acts[rec.act]}   reward {rec.reward:g}")
            lines.append("  user said: " + (", ".join(g.user_acts[u] for u in rec.said) or "nothing"))
            channels = g.model.channels
            for r in rec.recognitions:
                mark = "" if r.heard == r.said else "  (a false alarm: nobody said it)" if r.said == FALSE_ALARM \
                    else f"  (said {g.user_acts[r.said]})"
                lines.append(f"  {channels[r.channel].name} heard: {g.user_acts[r.heard]} @ {r.confidence:.2f}{mark}")
            lines.append("  perceived: " + (", ".join(g.user_acts[u] for u in rec.perceived) or "nothing"))
        end = " · goal" if core.done and not core.truncated else " · cut at max_turns" if core.truncated else ""
        lines.append(f"  now: form {g.form_names[core.form]} (state {core.state}){end}")
        if not core.done:
            lines.append("  allowed: " + ", ".join(g.system_acts[a] for a in core.allowed()))
        return "\n".join(lines) + "\n"

    # ------------------------------------------------------------ internals
    def _observation(self) -> dict[str, Any]:
        core = self.core
        obs: dict[str, Any] = {}
        for k in self.observe:
            if k == "state":
                obs[k] = np.int64(core.state)
            elif k == "belief":
                obs[k] = self.belief_features()
            elif k == "form":
                obs[k] = np.int64(core.form)
            else:
                assert core.ctx is not None  # an observation is of a dialogue that reset() began
                fields = np.asarray(core.ctx.fields, dtype=np.float64)
                obs[k] = np.clip(fields / self._sizes, 0.0, 1.0).astype(np.float32)
        return obs

    def _info(self) -> dict[str, Any]:
        return {"action_mask": self.action_masks(), "form": self.game.form_names[self.core.form],
                "turns": self.core.turns}


if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point="rdsl.envs:DialogueGymEnv")
