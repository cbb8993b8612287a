"""Random numbers in blocks from one numpy Generator: fast per call, and the same seed gives the same stream.

A stream is a chain of blocks drawn from the Generator when the previous block runs
out, so taking one number is a C-level `next` (the simulation takes several per
turn). Every block is drawn at the moment it is first needed, so the Generator
sees the same calls in the same order whatever else is interleaved.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from itertools import chain
from operator import length_hint

import numpy as np

BLOCK = 2048
BIT_GENERATORS = {g.__name__: g for g in (np.random.PCG64, np.random.PCG64DXSM, np.random.Philox, np.random.SFC64,
                                          np.random.MT19937)}


def _beta_fill(rng: np.random.Generator, a: float, b: float) -> Callable[[], list]:
    """The filler of a Beta(a, b) stream: the next block of its draws."""
    return lambda: rng.beta(a, b, BLOCK).tolist()


def _unit(x) -> float:
    v = float(x)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{v!r} is not a draw in [0, 1]")
    return v


class _Stream:
    """One chained stream of blocks; `position` is how far into the current block it stands."""

    __slots__ = ("block", "current", "next")

    def __init__(self, fill: Callable[[], list], block: list | None = None, used: int = 0):
        self.block: list = block if block is not None else []
        self.current: Iterator | None = None
        if block is not None:
            self.current = iter(block)
            for _ in range(used):
                next(self.current)
        self.next: Callable[[], float] = chain.from_iterable(self._blocks(fill)).__next__

    def _blocks(self, fill: Callable[[], list]):
        if self.current is not None:
            yield self.current
        while True:
            self.block = fill()
            self.current = iter(self.block)
            yield self.current

    @property
    def position(self) -> int:
        return len(self.block) - length_hint(self.current) if self.current is not None else 0


class Draws:
    __slots__ = ("_beta", "_uniform", "random", "rng")

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self._uniform = _Stream(lambda: rng.random(BLOCK).tolist())
        self._beta: dict[tuple[float, float], _Stream] = {}
        self.random: Callable[[], float] = self._uniform.next  # uniform on [0, 1)

    def integers(self, n: int) -> int:
        """Uniform on 0..n-1."""
        k = int(self.random() * n)
        return k if k < n else n - 1

    def beta_sampler(self, a: float, b: float) -> Callable[[], float]:
        """Beta(a, b) draws, one per call; samplers of equal parameters share one stream."""
        stream = self._beta.get((a, b))
        if stream is None:
            stream = self._beta[(a, b)] = _Stream(_beta_fill(self.rng, a, b))
        return stream.next

    def beta(self, a: float, b: float) -> float:
        return self.beta_sampler(a, b)()

    def uniform(self, lo: float, hi: float) -> float:
        return lo + (hi - lo) * self.random()

    # -- checkpoints: the exact position in the stream, as plain JSON
    def state(self) -> dict:
        u = self._uniform
        return {"bit_generator": self.rng.bit_generator.state, "u": list(u.block), "i": u.position,
                "beta": [[a, b, list(s.block), s.position] for (a, b), s in self._beta.items()]}

    @classmethod
    def from_state(cls, state: dict) -> Draws:
        """A stream where `state()` left it. Anything but such a state is a ValueError: the bit
        generator is one of numpy's by an allow-list, never a name looked up on a module."""
        try:
            return cls._from_state(state)
        except (KeyError, TypeError, IndexError, AttributeError, OverflowError) as e:
            raise ValueError(f"not a random stream's state ({type(e).__name__}: {e})") from None

    @classmethod
    def _from_state(cls, state: dict) -> Draws:
        name = state["bit_generator"]["bit_generator"]
        if name not in BIT_GENERATORS:
            raise ValueError(f"{name!r} is not one of numpy's bit generators ({', '.join(BIT_GENERATORS)})")
        bg = BIT_GENERATORS[name]()
        bg.state = state["bit_generator"]
        d = cls(np.random.Generator(bg))
        rng = d.rng
        u = [_unit(x) for x in state["u"]]
        i = state["i"]
        if len(u) > BLOCK or not isinstance(i, int) or not 0 <= i <= len(u):
            raise ValueError("the uniform stream's block or position is out of range")
        d._uniform = _Stream(lambda: rng.random(BLOCK).tolist(), u, i) if u else d._uniform
        d.random = d._uniform.next
        for a, b, buf, k in state["beta"]:
            a, b = float(a), float(b)
            if not (0.0 < a < math.inf and 0.0 < b < math.inf) or len(buf) > BLOCK or not isinstance(k, int) \
                    or not 0 <= k <= len(buf):
                raise ValueError("a Beta stream's parameters, block or position are out of range")
            d._beta[(a, b)] = _Stream(_beta_fill(rng, a, b), [_unit(x) for x in buf], k)
        return d
