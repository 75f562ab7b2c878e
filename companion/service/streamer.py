"""Fixed-rate setpoint stream on the monotonic clock (no drift), with its own stall watchdog.

Each tick asks a setpoint function for the next :class:`AttitudeSetpoint`, validates it and sends it. Ticks are
scheduled at ``t0 + k * period``; a late tick is sent at once and the schedule skips missed slots instead of
bursting. If the gap between two sends exceeds ``max_age_s`` (the event loop stalled, or sending blocked) the
streamer reports it; the service then falls back. PX4's own ``COM_OF_LOSS_T`` failsafe covers a stall of the
whole process, because raw setpoints stop when Python stops.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

import numpy as np

from companion.control.setpoint import AttitudeSetpoint
from companion.errors import LinkError

log = logging.getLogger(__name__)


class SetpointStallError(LinkError):
    """Setpoints stopped for longer than the configured bound."""


@dataclass
class StreamStats:
    intervals_s: list[float] = field(default_factory=list)
    sent: int = 0
    rejected: int = 0

    def percentile(self, q: float) -> float:
        return float(np.percentile(self.intervals_s, q)) if self.intervals_s else math.nan


SetpointFn = Callable[[float], AttitudeSetpoint | None]


class SetpointStreamer:
    def __init__(
        self, send: Callable[[AttitudeSetpoint], Awaitable[None]], rate_hz: float, max_age_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._send = send
        self._period = 1.0 / rate_hz
        self._max_age = max_age_s
        self._clock = clock
        self.stats = StreamStats()
        self.last_sent: AttitudeSetpoint | None = None
        self._last_send_t: float | None = None

    def age_s(self) -> float:
        return math.inf if self._last_send_t is None else self._clock() - self._last_send_t

    async def send_once(self, sp: AttitudeSetpoint) -> None:
        """Validate and send one setpoint, updating the interval statistics and the stall watchdog."""
        if not sp.is_finite() or not 0.0 <= sp.thrust <= 1.0:
            # never let NaN or an out-of-range thrust out: repeat the last good setpoint instead
            self.stats.rejected += 1
            log.error("rejected invalid setpoint %s", sp)
            if self.last_sent is None:
                raise LinkError(f"first setpoint invalid: {sp}")
            sp = self.last_sent
        now = self._clock()  # intervals are start to start, the period the autopilot sees
        if self._last_send_t is not None:
            gap = now - self._last_send_t
            self.stats.intervals_s.append(gap)
            if gap > self._max_age:
                raise SetpointStallError(f"setpoint gap {gap * 1000:.0f} ms > {self._max_age * 1000:.0f} ms")
        await self._send(sp)
        self._last_send_t = now
        self.last_sent = sp
        self.stats.sent += 1

    async def run(self, setpoint: SetpointFn, stop: asyncio.Event) -> None:
        """Stream until ``stop`` is set or ``setpoint`` returns None; raises :class:`SetpointStallError`/LinkError."""
        t0 = self._clock()
        k = 0
        while not stop.is_set():
            now = self._clock()
            sp = setpoint(now - t0)
            if sp is None:
                return
            await self.send_once(sp)
            k = max(k + 1, math.ceil((self._clock() - t0) / self._period))
            delay = t0 + k * self._period - self._clock()
            if delay > 0:
                try:
                    async with asyncio.timeout(delay):
                        await stop.wait()
                except TimeoutError:
                    pass
