"""Simulated time for asyncio: an event loop whose clock jumps to the next timer instead of sleeping.

With the fake autopilot and the service in one process (:mod:`companion.sim.inprocess`), nothing waits on the
outside world, so time can run as fast as the CPU allows: when no callback is ready the loop advances its clock
to the earliest scheduled timer. Every ``asyncio.sleep``, ``asyncio.timeout`` and ``loop.time()`` -- the
fake's physics scheduler and the service's clock alike -- then runs on simulated seconds.

CPU-heavy work keeps its real cost: :class:`InlineExecutor` runs a submitted call at once in the loop's thread
and delivers its result after as many simulated seconds as the call took on the CPU, so a plan that takes 50 ms
to compute arrives 50 ms (simulated) after it was asked for, as it would from a worker process.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import selectors
import time
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")


class _JumpingSelector(selectors.DefaultSelector):
    """Never blocks: a wait for ``timeout`` seconds advances the loop's simulated clock by that much."""

    def __init__(self, loop: VirtualTimeLoop) -> None:
        super().__init__()
        self._loop = loop

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        ready = super().select(0)
        if not ready and timeout is not None and timeout > 0:
            self._loop.advance(timeout)
        return ready


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """A selector event loop on simulated time, starting at ``start_s``."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_s = start_s
        super().__init__(_JumpingSelector(self))

    def time(self) -> float:
        return self._now_s

    def advance(self, seconds: float) -> None:
        self._now_s += seconds


def run_virtual(main: Coroutine[Any, Any, T], start_s: float = 0.0) -> T:
    """``asyncio.run`` on simulated time."""
    loop = VirtualTimeLoop(start_s)
    try:
        asyncio.set_event_loop(loop)
        return loop.run_until_complete(main)
    finally:
        try:
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            asyncio.set_event_loop(None)
            loop.close()


def _complete(fut: concurrent.futures.Future[Any], outcome: tuple[bool, Any]) -> None:
    if fut.done():  # cancelled by the caller meanwhile
        return
    ok, value = outcome
    if ok:
        fut.set_result(value)
    else:
        fut.set_exception(value)


class InlineExecutor(concurrent.futures.Executor):
    """Runs each call in the loop's thread and completes it after its CPU time has passed in simulated time.

    ``latency_scale`` multiplies the measured time (e.g. to model a companion board slower than this machine);
    ``fixed_latency_s`` instead delivers every result after that many simulated seconds, so a flight does not
    depend on the machine's load (campaigns: the same inputs give the same row on any worker).
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, latency_scale: float = 1.0,
                 fixed_latency_s: float | None = None) -> None:
        self._loop = loop
        self._scale = latency_scale
        self._fixed_s = fixed_latency_s

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> concurrent.futures.Future[T]:
        fut: concurrent.futures.Future[T] = concurrent.futures.Future()
        t0 = time.process_time()
        try:
            outcome: tuple[bool, Any] = (True, fn(*args, **kwargs))
        except Exception as e:
            outcome = (False, e)
        delay = (time.process_time() - t0) * self._scale if self._fixed_s is None else self._fixed_s
        self._loop.call_later(delay, _complete, fut, outcome)
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        return None
