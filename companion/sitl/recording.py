"""What a SITL session records: SIH's ground truth and what PX4 reports, each sample timed on receipt.

Times are wall-clock seconds (``time.time()``), so they line up with the service's flight record (its
``start`` event carries the offset of its own clock). Truth positions are local NED about home with the
ground at ``down = 0`` (HIL_STATE_QUATERNION carries AMSL altitude; SIH's ground is at ``SIH_LOC_H0``).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import Generic, Protocol, TypeVar

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]
S = TypeVar("S")


class Timed(Protocol):
    @property
    def t_s(self) -> float: ...


T = TypeVar("T", bound=Timed)


@dataclass(frozen=True)
class TruthSample:
    t_s: float
    position_ned_m: Vec3  # about home, down = 0 on the ground
    velocity_ned_mps: Vec3
    euler_rad: Vec3  # roll, pitch, yaw (ZYX, NED/FRD)
    rates_radps: Vec3  # body p, q, r


@dataclass(frozen=True)
class EstimateSample:
    """LOCAL_POSITION_NED: PX4's estimate about its local origin (home at takeoff in SITL)."""

    t_s: float
    position_ned_m: Vec3
    velocity_ned_mps: Vec3


@dataclass(frozen=True)
class AttitudeSample:
    t_s: float
    euler_rad: Vec3
    rates_radps: Vec3


@dataclass(frozen=True)
class StatusSample:
    """HEARTBEAT: PX4 custom mode and armed flag."""

    t_s: float
    custom_mode: int
    armed: bool


@dataclass(frozen=True)
class LandedSample:
    """EXTENDED_SYS_STATE landed state (MAV_LANDED_STATE: 1 on ground, 2 in air, 3 takeoff, 4 landing)."""

    t_s: float
    landed_state: int


@dataclass(frozen=True)
class OutputsSample:
    """ACTUATOR_OUTPUT_STATUS: the first four raw outputs (PWM microseconds in SITL)."""

    t_s: float
    values: Vec4


@dataclass(frozen=True)
class EscSample:
    """ESC_STATUS (index 0): rpm of the first four ESCs."""

    t_s: float
    rpm: Vec4


@dataclass
class Series(Generic[S]):
    """An append-only list of samples shared between the receive thread and readers."""

    samples: list[S] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def append(self, sample: S) -> None:
        with self.lock:
            self.samples.append(sample)

    def snapshot(self) -> list[S]:
        with self.lock:
            return list(self.samples)

    def latest(self) -> S | None:
        with self.lock:
            return self.samples[-1] if self.samples else None

    def __len__(self) -> int:
        with self.lock:
            return len(self.samples)


@dataclass
class Recording:
    truth: Series[TruthSample] = field(default_factory=Series)
    estimate: Series[EstimateSample] = field(default_factory=Series)
    attitude: Series[AttitudeSample] = field(default_factory=Series)
    status: Series[StatusSample] = field(default_factory=Series)
    landed: Series[LandedSample] = field(default_factory=Series)
    outputs: Series[OutputsSample] = field(default_factory=Series)
    esc: Series[EscSample] = field(default_factory=Series)


def between(samples: list[T], t0_s: float, t1_s: float) -> list[T]:
    """Samples with ``t0_s <= t_s < t1_s``."""
    return [s for s in samples if t0_s <= s.t_s < t1_s]
