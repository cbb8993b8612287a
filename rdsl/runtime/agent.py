"""Masked tabular Q-learning over relational states.

Only states with two or more allowed acts are decisions; their values live in a
dict (the relational space may have a million states, of which a run visits few).
A run of forced states in between is one step of a semi-Markov decision: its
rewards are summed with discounting and the update bootstraps from the next
decision state, so no value is ever stored for a state without a choice. A step
may itself last several primitive steps (an act that invokes a sub-game, HSMQ):
`observe`'s duration advances the discount by that many.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from rdsl.compiler.game import CompiledGame
from rdsl.runtime.draws import Draws
from rdsl.semantics.work import DEFAULT_MAX_TURNS


@dataclass(frozen=True)
class Settings:
    dialogues: int = 10_000
    max_turns: int = DEFAULT_MAX_TURNS
    alpha: float = 0.1
    alpha_decay: float = 1.0
    alpha_min: float = 0.0
    gamma: float = 0.99
    epsilon: float = 0.3
    epsilon_decay: float = 1.0
    epsilon_min: float = 0.0

    @staticmethod
    def game_seed(game: CompiledGame) -> int | None:
        """The `seed` of the game's learning block: the run's seed when the command line gives none."""
        value = game.program.setting("seed")
        return int(value) if value is not None else None

    @classmethod
    def from_game(cls, game: CompiledGame, **overrides) -> Settings:
        s = cls()
        # each name is a field of its own type (ints for dialogues and max_turns, floats for the rates); Any,
        # as mypy would check a **dict against every field of Settings
        values: dict[str, Any] = {}
        for setting in game.program.learning:
            name, value, decay, minimum = setting.name, setting.value, setting.decay, setting.minimum
            if name in ("dialogues", "max_turns"):
                values[name] = int(value)
            elif name in ("alpha", "epsilon", "gamma"):
                values[name] = float(value)
                if decay is not None and name != "gamma":
                    values[f"{name}_decay"] = float(decay)
                if minimum is not None and name != "gamma":
                    values[f"{name}_min"] = float(minimum)
        s = replace(s, **values)
        return replace(s, **{k: v for k, v in overrides.items() if v is not None})

    def schedule(self, start: float, decay: float, minimum: float, episode: int) -> float:
        return max(minimum, start * decay**episode)


class QAgent:
    def __init__(self, game: CompiledGame, settings: Settings):
        self.settings = settings
        self.mask = game.mask
        self.allowed = [np.flatnonzero(row).tolist() for row in game.mask]  # lists: indexed per turn
        self.position = [{a: i for i, a in enumerate(acts)} for acts in self.allowed]
        self.decides = [len(acts) > 1 for acts in self.allowed]
        self.q: dict[int, list[float]] = {}  # a decision state's values, one per allowed act
        self.epsilon = settings.epsilon
        self.alpha = settings.alpha
        self._pending: tuple | None = None

    def begin(self, episode: int) -> None:
        s = self.settings
        self.epsilon = s.schedule(s.epsilon, s.epsilon_decay, s.epsilon_min, episode)
        self.alpha = s.schedule(s.alpha, s.alpha_decay, s.alpha_min, episode)
        self._pending = None
        self._acc = 0.0
        self._k = 0

    def values(self, state: int, form: int) -> list[float]:
        v = self.q.get(state)
        if v is None:
            v = self.q[state] = [0.0] * len(self.allowed[form])
        return v

    def choose(self, state: int, form: int, rng: Draws, explore: bool = True) -> int:
        acts = self.allowed[form]
        if len(acts) == 1:
            return acts[0]
        if explore and rng.random() < self.epsilon:
            return acts[rng.integers(len(acts))]
        v = self.q.get(state)
        return acts[v.index(max(v))] if v is not None else acts[0]  # first best, as argmax

    def observe(self, state: int, form: int, act: int, reward: float, next_state: int, next_form: int,
                done: bool, duration: int = 1) -> None:
        """One environment step: start a decision, accumulate a forced step, or close a decision.

        `duration` is the number of primitive steps the step took (an act that invokes a sub-game: 1 + the
        sub-game's turns), and `reward` their reward discounted to the step's start. The step's reward is
        discounted by γ^k, k the primitive steps since the pending decision, and k advances by `duration`,
        so that a decision closed after it bootstraps at γ^(k + duration): the semi-Markov update
        Q(s,a) += α(R + γ^τ max Q(s′,·) − Q(s,a)). With durations 1 it is the one-step update.
        """
        if self.decides[form]:
            if self._pending is not None:
                self._close(state, form)  # a new decision starts here
            self._pending = (state, form, self.position[form][act])
            self._acc, self._k = 0.0, 0
        if self._pending is not None:
            self._acc += self.settings.gamma**self._k * reward
            self._k += duration
        if done and self._pending is not None:
            self._close(None, None)

    def _close(self, state: int | None, form: int | None) -> None:
        if self._pending is None:
            return
        s, f, a = self._pending
        target = self._acc
        if state is not None:
            nxt = self.q.get(state)  # an unseen state's values are all 0
            target += self.settings.gamma**self._k * (max(nxt) if nxt is not None else 0.0)
        v = self.values(s, f)
        v[a] += self.alpha * (target - v[a])
        self._pending = None

    # -- persistence
    def table(self, game: CompiledGame) -> tuple[np.ndarray, np.ndarray]:
        """(state ids, Q [n × n_system_acts] with NaN for masked acts), sorted by state id."""
        states = np.array(sorted(self.q), dtype=np.int64)
        table = np.full((len(states), game.mask.shape[1]), np.nan)
        for row, (sid, form) in enumerate(zip(states.tolist(), game.space.forms_of(states).tolist())):
            table[row, self.allowed[form]] = self.q[sid]
        return states, table

    def load_table(self, game: CompiledGame, states: np.ndarray, table: np.ndarray) -> None:
        self.q = {}
        for sid, form, row in zip(states.tolist(), game.space.forms_of(states).tolist(), table):
            self.q[sid] = row[self.allowed[form]].tolist()
