"""Random numbers in blocks from one numpy Generator: fast per call, and the same seed gives the same stream."""

from __future__ import annotations

import numpy as np

BLOCK = 2048


class Draws:
    __slots__ = ("rng", "_u", "_i", "_beta")

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self._u: list[float] = []
        self._i = 0
        self._beta: dict[tuple[float, float], list] = {}

    def random(self) -> float:
        i = self._i
        if i >= len(self._u):
            self._u = self.rng.random(BLOCK).tolist()
            i = 0
        self._i = i + 1
        return self._u[i]

    def integers(self, n: int) -> int:
        """Uniform on 0..n-1."""
        k = int(self.random() * n)
        return k if k < n else n - 1

    def beta(self, a: float, b: float) -> float:
        buf = self._beta.get((a, b))
        if buf is None or buf[1] >= len(buf[0]):
            buf = self._beta[(a, b)] = [self.rng.beta(a, b, BLOCK).tolist(), 0]
        v = buf[0][buf[1]]
        buf[1] += 1
        return v

    def uniform(self, lo: float, hi: float) -> float:
        return lo + (hi - lo) * self.random()

    # -- checkpoints: the exact position in the stream, as plain JSON
    def state(self) -> dict:
        return {"bit_generator": self.rng.bit_generator.state, "u": list(self._u), "i": self._i,
                "beta": [[a, b, list(buf), k] for (a, b), (buf, k) in self._beta.items()]}

    @classmethod
    def from_state(cls, state: dict) -> "Draws":
        bg = getattr(np.random, state["bit_generator"]["bit_generator"])()
        bg.state = state["bit_generator"]
        d = cls(np.random.Generator(bg))
        d._u, d._i = [float(x) for x in state["u"]], int(state["i"])
        d._beta = {(float(a), float(b)): [[float(x) for x in buf], int(k)] for a, b, buf, k in state["beta"]}
        return d
