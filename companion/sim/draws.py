"""The fake's noise: standard normal draws from its one generator, fetched in blocks.

Telemetry noise, the estimator's biases and gusts all draw from the fake's seeded generator, a few numbers at a
time. numpy's ``Generator.standard_normal(n)`` fills an array draw by draw, so a block of n gives the very
numbers n single draws would, in the same order; handing them out from a list costs a fraction of a numpy call
per draw. The flight is the same for a seed; only the generator runs ahead of what was used.
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)

DRAW_BLOCK = 1024  # draws fetched per numpy call (a flight uses ~2,000 per simulated second)


class NormalDraws:
    """Standard normal numbers from ``rng``, in the order a caller drawing them one by one would get them."""

    def __init__(self, rng: np.random.Generator, block: int = DRAW_BLOCK) -> None:
        self._rng = rng
        self._block = block
        self._buf: list[float] = []
        self._next = 0

    @classmethod
    def of(cls, source: np.random.Generator | NormalDraws) -> NormalDraws:
        """``source`` itself when it already is a stream of draws (shared by its users), else a new one."""
        return source if isinstance(source, NormalDraws) else cls(source)

    def _refill(self, k: int) -> None:
        fresh: list[float] = self._rng.standard_normal(max(self._block, k)).tolist()
        self._buf = self._buf[self._next:] + fresh
        self._next = 0

    def one(self) -> float:
        """The next draw."""
        if self._next >= len(self._buf):
            self._refill(1)
        v = self._buf[self._next]
        self._next += 1
        return v

    def take(self, k: int) -> list[float]:
        """The next ``k`` draws."""
        if self._next + k > len(self._buf):
            self._refill(k)
        i = self._next
        self._next = i + k
        return self._buf[i:i + k]
