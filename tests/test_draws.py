"""The random streams: one Generator, blocks drawn when first needed, checkpoints exact."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rdsl.runtime.draws import BLOCK, Draws


class Reference:
    """The streams spelled out: a buffer per distribution, refilled from the Generator on demand."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)
        self.u: list[float] = []
        self.beta_bufs: dict[tuple[float, float], list] = {}

    def random(self) -> float:
        if not self.u:
            self.u = self.rng.random(BLOCK).tolist()[::-1]
        return self.u.pop()

    def beta(self, a: float, b: float) -> float:
        buf = self.beta_bufs.get((a, b))
        if not buf:
            buf = self.beta_bufs[(a, b)] = self.rng.beta(a, b, BLOCK).tolist()[::-1]
        return buf.pop()


def script(seed: int, n: int) -> list[int]:
    """Which stream each of n draws takes: uniform, integers, Beta(5, 2) or Beta(2, 5)."""
    return np.random.default_rng(seed).choice(4, size=n, p=[0.5, 0.1, 0.25, 0.15]).tolist()


def take(d, kind: int) -> float:
    if kind == 0:
        return d.random()
    if kind == 1:
        return float(d.integers(7)) if isinstance(d, Draws) else float(min(int(d.random() * 7), 6))
    return d.beta(5.0, 2.0) if kind == 2 else d.beta(2.0, 5.0)


def test_interleaved_draws_equal_the_spelled_out_streams():
    kinds = script(1, 3 * BLOCK + 17)  # crosses several refills of every stream
    ours, ref = Draws(np.random.default_rng(42)), Reference(42)
    assert [take(ours, k) for k in kinds] == [take(ref, k) for k in kinds]


def test_samplers_share_the_stream_of_their_parameters():
    a, b = Draws(np.random.default_rng(3)), Draws(np.random.default_rng(3))
    s1, s2 = a.beta_sampler(5.0, 2.0), a.beta_sampler(5.0, 2.0)
    got = [s1() if i % 3 else s2() for i in range(BLOCK + 5)]
    assert got == [b.beta(5.0, 2.0) for _ in range(BLOCK + 5)]


@pytest.mark.parametrize("cut", [0, 1, BLOCK - 1, BLOCK, BLOCK + 1, 2 * BLOCK + 300])
def test_a_checkpoint_continues_the_streams_exactly(cut):
    kinds = script(2, 2 * BLOCK + 900)
    whole = Draws(np.random.default_rng(7))
    expected = [take(whole, k) for k in kinds]
    first = Draws(np.random.default_rng(7))
    head = [take(first, k) for k in kinds[:cut]]
    state = json.loads(json.dumps(first.state()))  # plain JSON, as checkpoints store it
    resumed = Draws.from_state(state)
    assert head + [take(resumed, k) for k in kinds[cut:]] == expected


def test_a_checkpoint_before_any_draw_is_a_fresh_stream():
    fresh = Draws.from_state(json.loads(json.dumps(Draws(np.random.default_rng(9)).state())))
    ref = Reference(9)
    assert [take(fresh, k) for k in script(4, 500)] == [take(ref, k) for k in script(4, 500)]
