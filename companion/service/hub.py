"""Latest-value fan-out of telemetry: one producer per stream, any number of readers.

MAVSDK gives each subscriber an unbounded queue with no conflation, so a slow consumer would read stale
samples. The link subscribes once per stream and publishes here; readers see only the newest value (older
values are dropped, never queued) and wait on conditions with timeouts instead of sleeping.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class Stamped(Generic[T]):
    value: T
    t_s: float  # monotonic receive time
    seq: int


class Topic(Generic[T]):
    """One stream's latest value plus a sequence number, so readers can tell a new sample from an old one."""

    def __init__(self, name: str, clock: Callable[[], float]) -> None:
        self.name = name
        self._clock = clock
        self._latest: Stamped[T] | None = None
        self._seq = 0
        # Set and replaced on every publish: waking readers costs no task and never blocks the publisher.
        self._event = asyncio.Event()

    @property
    def latest(self) -> Stamped[T] | None:
        return self._latest

    @property
    def value(self) -> T | None:
        return None if self._latest is None else self._latest.value

    def age_s(self) -> float:
        return math.inf if self._latest is None else self._clock() - self._latest.t_s

    def publish(self, value: T) -> None:
        self._seq += 1
        self._latest = Stamped(value, self._clock(), self._seq)
        event, self._event = self._event, asyncio.Event()
        event.set()

    async def _wait(self, ready: Callable[[], bool], timeout_s: float) -> bool:
        try:
            async with asyncio.timeout(timeout_s):
                while not ready():
                    await self._event.wait()
        except TimeoutError:
            return ready()
        return True

    async def next_after(self, seq: int, timeout_s: float) -> Stamped[T] | None:
        """The first sample newer than ``seq`` (the latest one, older ones are dropped), or None on timeout."""
        if await self._wait(lambda: self._latest is not None and self._latest.seq > seq, timeout_s):
            return self._latest
        return None

    async def wait_for(self, predicate: Callable[[T], bool], timeout_s: float) -> T | None:
        """Wait until the latest value satisfies ``predicate``; None on timeout."""
        if await self._wait(lambda: self._latest is not None and predicate(self._latest.value), timeout_s):
            assert self._latest is not None
            return self._latest.value
        return None
