"""Latest-value fan-out of telemetry: one producer per stream, any number of readers, a gate in front.

MAVSDK gives each subscriber an unbounded queue with no conflation, so a slow consumer would read stale
samples. A link subscribes once per stream and publishes here; readers see only the newest value (older
values are dropped, never queued) and wait on conditions with timeouts instead of sleeping. A reader that must
see every sample (the detector's feeds) subscribes instead: it is called inside each publish.

Every topic may have a plausibility gate (:mod:`companion.service.plausibility`): a sample it refuses is
dropped and counted, never published, so nothing downstream can act on it; a stream of refused samples
simply ages the topic, which the service treats like a lost link.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, NamedTuple, TypeVar

from companion.service import plausibility as p
from companion.service.telemetry import (
    ActuatorOutputs,
    AttitudeState,
    FlightStatus,
    HomePosition,
    Imu,
    Kinematics,
    RawMessage,
)

log = logging.getLogger(__name__)

T = TypeVar("T")
REJECT_LOG_EVERY_S = 5.0  # at most one warning per topic in this interval, with the count since the last


class Stamped(NamedTuple, Generic[T]):
    value: T
    t_s: float  # receive time on the hub's clock
    seq: int


# A gate sees the candidate, the last accepted sample (or None) and the receive time; it returns None to
# accept, or the reason it refuses.
Gate = Callable[[T, "Stamped[T] | None", float], "str | None"]


class Topic(Generic[T]):
    """One stream's latest value plus a sequence number, so readers can tell a new sample from an old one."""

    def __init__(self, name: str, clock: Callable[[], float], gate: Gate[T] | None = None) -> None:
        self.name = name
        self._clock = clock
        self._gate = gate
        self._latest: Stamped[T] | None = None
        self._seq = 0
        # Readers waiting for the next publish: it wakes them all (no task, never blocks the publisher).
        self._waiters: list[asyncio.Future[None]] = []
        self._subscribers: list[Callable[[T, float], None]] = []
        self.rejected = 0
        self.last_rejection = ""
        self._rejected_since_log = 0
        self._last_reject_log_t = -math.inf

    @property
    def latest(self) -> Stamped[T] | None:
        return self._latest

    @property
    def value(self) -> T | None:
        return None if self._latest is None else self._latest.value

    def age_s(self) -> float:
        return math.inf if self._latest is None else self._clock() - self._latest.t_s

    def publish(self, value: T, t_s: float | None = None) -> bool:
        """Publish ``value`` unless the gate refuses it; returns whether it was accepted. ``t_s``: when it arrived
        (a link that hands samples over in batches stamps them on arrival), else now; never before the latest."""
        now = self._clock() if t_s is None else t_s
        if self._latest is not None:
            now = max(now, self._latest.t_s)
        if self._gate is not None:
            reason = self._gate(value, self._latest, now)
            if reason is not None:
                self._reject(reason, now)
                return False
        self._seq += 1
        self._latest = Stamped(value, now, self._seq)
        for take in self._subscribers:
            take(value, now)
        if self._waiters:
            waiters, self._waiters = self._waiters, []
            for fut in waiters:
                _wake(fut)
        return True

    def subscribe(self, take: Callable[[T, float], None]) -> None:
        """Call ``take(value, t_s)`` with every accepted sample, inside :meth:`publish` (before waiting readers
        wake): a reader that must see every sample needs no task and no wait per sample. ``take`` must not raise
        (it runs in the link's delivery) and must be quick."""
        self._subscribers.append(take)

    def _reject(self, reason: str, now: float) -> None:
        self.rejected += 1
        self._rejected_since_log += 1
        self.last_rejection = reason
        if now - self._last_reject_log_t >= REJECT_LOG_EVERY_S:
            log.warning("%s: dropped %d implausible sample(s), latest: %s", self.name, self._rejected_since_log,
                        reason)
            self._rejected_since_log = 0
            self._last_reject_log_t = now

    async def _wait(self, ready: Callable[[], bool], timeout_s: float) -> bool:
        """Until ``ready()`` (checked after every publish) or ``timeout_s``: one future and one timer per wait
        (the feeds wait once per sample: ``asyncio.timeout`` and an ``Event`` per publish cost more)."""
        if ready():
            return True
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            fut: asyncio.Future[None] = loop.create_future()
            self._waiters.append(fut)
            timer = loop.call_at(deadline, _wake, fut)
            try:
                await fut
            finally:
                timer.cancel()
                expired = fut in self._waiters  # not taken by a publish: the timer woke it (or a cancellation)
                if expired:
                    self._waiters.remove(fut)
            if ready():
                return True
            if expired:
                return False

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


def _wake(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


@dataclass
class TelemetryHub:
    """The latest value of every stream the stages use; links publish here, the service reads here."""

    kinematics: Topic[Kinematics]
    attitude: Topic[AttitudeState]
    status: Topic[FlightStatus]
    actuators: Topic[ActuatorOutputs]
    esc_status: Topic[RawMessage]
    esc_info: Topic[RawMessage]
    home: Topic[HomePosition]
    imu: Topic[Imu]

    @staticmethod
    def create(clock: Callable[[], float], gated: bool = True) -> TelemetryHub:
        """A hub on ``clock``; ``gated`` puts the plausibility gates in front of the physical streams."""
        return TelemetryHub(
            Topic("kinematics", clock, p.KinematicsGate() if gated else None),
            Topic("attitude", clock, p.attitude_gate if gated else None),
            Topic("status", clock),
            Topic("actuators", clock, p.actuator_gate if gated else None),
            Topic("esc_status", clock),
            Topic("esc_info", clock),
            Topic("home", clock, p.home_gate if gated else None),
            Topic("imu", clock, p.imu_gate if gated else None),
        )

    def topics(self) -> tuple[Topic[object], ...]:
        return (self.kinematics, self.attitude, self.status, self.actuators, self.esc_status,  # type: ignore[return-value]
                self.esc_info, self.home, self.imu)

    def rejections(self) -> dict[str, int]:
        """Implausible samples dropped so far, per topic (for the record and the result)."""
        return {t.name: t.rejected for t in self.topics() if t.rejected}
