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
import contextvars
import heapq
import itertools
import selectors
import time
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar, TypeVarTuple

T = TypeVar("T")
Ts = TypeVarTuple("Ts")
# timers closer than this count as due together (asyncio pops every timer within its clock resolution, 1 ns)
SAME_TIME_S = 1e-8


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


class _Timer(asyncio.TimerHandle):
    """A timer that fires after the timers made before it for the very same time.

    asyncio's heap breaks such ties by its own history (which timers came and went before), so that a run that
    merely skipped a trip through the loop (:meth:`VirtualTimeLoop.skip_idle`) would order them differently.
    """

    __slots__ = ("_seq",)

    def __init__(self, seq: int, when: float, callback: Callable[..., object], args: tuple[Any, ...],
                 loop: asyncio.AbstractEventLoop, context: contextvars.Context | None) -> None:
        super().__init__(when, callback, args, loop, context)
        self._seq = seq

    def __lt__(self, other: asyncio.TimerHandle) -> bool:  # heapq orders by < alone
        if isinstance(other, _Timer):
            return (self.when(), self._seq) < (other.when(), other._seq)
        return super().__lt__(other)


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """A selector event loop on simulated time, starting at ``start_s``; timers due at the same time fire in the
    order they were made."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_s = start_s
        self._timers_made = itertools.count()
        super().__init__(_JumpingSelector(self))

    def call_at(self, when: float, callback: Callable[[*Ts], object], *args: *Ts,
                context: contextvars.Context | None = None) -> asyncio.TimerHandle:
        """:meth:`asyncio.BaseEventLoop.call_at` with a :class:`_Timer` (CPython 3.11-3.13's implementation)."""
        self._check_closed()  # type: ignore[attr-defined]
        timer = _Timer(next(self._timers_made), when, callback, args, self, context)
        heapq.heappush(self._scheduled, timer)  # type: ignore[attr-defined]
        timer._scheduled = True  # type: ignore[attr-defined]
        return timer

    def time(self) -> float:
        return self._now_s

    def advance(self, seconds: float) -> None:
        self._now_s += seconds

    def skip_idle(self, delay_s: float) -> bool:
        """``await asyncio.sleep(delay_s)`` without the round trip through the loop, when nothing else would run
        meanwhile: no callback is ready and no timer is due before the sleeper's (nor at the same time). Then the
        clock advances exactly as that sleep's select would advance it and True is returned; else False (sleep).
        """
        if delay_s <= 0.0 or self._ready:  # type: ignore[attr-defined]
            return False
        now = self._now_s
        when = now + delay_s  # as call_later computes the sleeper's timer
        scheduled: list[asyncio.TimerHandle] = self._scheduled  # type: ignore[attr-defined]
        if scheduled and scheduled[0].when() < when + SAME_TIME_S:
            return False
        self._now_s = now + (when - now)  # as _run_once: select(timeout = when - time()) advances by the timeout
        return True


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
