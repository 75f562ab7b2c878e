"""Figures from a SITL recording: ground contact and impact speed on the truth, PX4's view against it.

Contact is where a real ground would be: the truth height reaching 0, and the impact speed is the truth velocity
of the last sample before it (truth arrives at ~100 Hz). SIH's own ground is softer than that: it stops a
multicopter dead in one step (every velocity component to zero), but only while the net force points down. A
vehicle that reaches height 0 with thrust at or above its weight (a companion braking its final descent) sinks
on through it (0.07-0.25 m in PX4 v1.16 runs, for up to 1.3 s) until its thrust drops below its weight. Nothing
a companion senses changes at height 0 then, so when it noticed the contact is measured from the **stop**: the
first truth sample at or after the contact with no motion at all.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from companion.sitl.recording import (
    EstimateSample,
    LandedSample,
    Recording,
    StatusSample,
    T,
    TruthSample,
    between,
)

log = logging.getLogger(__name__)

CONTACT_HEIGHT_M = 0.02  # truth height at or below this is on the ground (SIH's ground: down = 0)
AIRBORNE_HEIGHT_M = 0.5  # contact counts only after the vehicle was at least this high
STOPPED_SPEED_MPS = 0.005  # HIL_STATE_QUATERNION carries whole cm/s: SIH's stop reads 0 in every component
MAV_LANDED_STATE_ON_GROUND = 1


@dataclass(frozen=True)
class Contact:
    t_s: float  # receive time of the first truth sample on the ground
    vertical_mps: float  # down speed just before (positive = sinking)
    horizontal_mps: float
    north_m: float
    east_m: float


def height_m(s: TruthSample) -> float:
    return -s.position_ned_m[2]


def horizontal_speed_mps(s: TruthSample) -> float:
    return math.hypot(s.velocity_ned_mps[0], s.velocity_ned_mps[1])


def tilt_rad(s: TruthSample) -> float:
    roll, pitch, _ = s.euler_rad
    return math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch))))


def first_contact(truth: list[TruthSample], after_s: float) -> Contact | None:
    """The first ground contact after ``after_s`` of a vehicle that was airborne; None if it never landed."""
    airborne = False
    previous: TruthSample | None = None
    for s in truth:
        if s.t_s < after_s:
            continue
        if height_m(s) > AIRBORNE_HEIGHT_M:
            airborne = True
        if airborne and height_m(s) <= CONTACT_HEIGHT_M:
            last = previous or s
            return Contact(s.t_s, last.velocity_ned_mps[2], horizontal_speed_mps(last), s.position_ned_m[0],
                           s.position_ned_m[1])
        previous = s
    return None


def first_stop(truth: list[TruthSample], contact_t_s: float) -> float | None:
    """When SIH's ground took the vehicle (see the module's doc): the first sample from the contact on with every
    velocity component zero; None if it never stopped in the recording."""
    for s in truth:
        if s.t_s >= contact_t_s and max(abs(v) for v in s.velocity_ned_mps) < STOPPED_SPEED_MPS:
            return s.t_s
    return None


def at(samples: list[T], t_s: float) -> T | None:
    """The last sample received at or before ``t_s`` (None before the first)."""
    found: T | None = None
    for s in samples:
        if s.t_s > t_s:
            break
        found = s
    return found


def first_landed(landed: list[LandedSample], after_s: float) -> float | None:
    for s in landed:
        if s.t_s >= after_s and s.landed_state == MAV_LANDED_STATE_ON_GROUND:
            return s.t_s
    return None


def first_disarmed(status: list[StatusSample], after_s: float) -> float | None:
    for s in status:
        if s.t_s >= after_s and not s.armed:
            return s.t_s
    return None


def first_mode(status: list[StatusSample], custom_mode: int, after_s: float) -> float | None:
    for s in status:
        if s.t_s >= after_s and s.custom_mode == custom_mode:
            return s.t_s
    return None


@dataclass(frozen=True)
class EstimateError:
    """PX4's LOCAL_POSITION_NED minus the truth (altitude = up, positive: PX4 thinks it is higher)."""

    max_altitude_error_m: float
    max_vertical_speed_error_mps: float
    samples: int


def estimate_error(estimate: list[EstimateSample], truth: list[TruthSample], t0_s: float, t1_s: float,
                   origin_down_m: float = 0.0) -> EstimateError | None:
    """Worst altitude and vertical-speed error of PX4's estimate over [t0, t1] against the nearest truth."""
    worst_alt = 0.0
    worst_vz = 0.0
    n = 0
    for e in between(estimate, t0_s, t1_s):
        s = at(truth, e.t_s)
        if s is None:
            continue
        alt_err = -(e.position_ned_m[2] + origin_down_m) - height_m(s)
        vz_err = e.velocity_ned_mps[2] - s.velocity_ned_mps[2]
        worst_alt = alt_err if abs(alt_err) > abs(worst_alt) else worst_alt
        worst_vz = vz_err if abs(vz_err) > abs(worst_vz) else worst_vz
        n += 1
    return None if n == 0 else EstimateError(worst_alt, worst_vz, n)


def altitude_error_at(rec: Recording, t_s: float, origin_down_m: float = 0.0) -> float | None:
    """PX4's altitude estimate minus the truth at ``t_s`` (positive: PX4 thinks it is higher)."""
    e = at(rec.estimate.snapshot(), t_s)
    s = at(rec.truth.snapshot(), t_s)
    if e is None or s is None:
        return None
    return -(e.position_ned_m[2] + origin_down_m) - height_m(s)


def max_tilt_rad(truth: list[TruthSample], t0_s: float, t1_s: float) -> float:
    return max((tilt_rad(s) for s in between(truth, t0_s, t1_s)), default=math.nan)


def max_yaw_rate_radps(truth: list[TruthSample], t0_s: float, t1_s: float) -> float:
    """Largest |r| (body yaw rate) over the window: the spin rate of a vehicle that gave up yaw."""
    return max((abs(s.rates_radps[2]) for s in between(truth, t0_s, t1_s)), default=math.nan)


def mean_yaw_rate_radps(truth: list[TruthSample], t0_s: float, t1_s: float) -> float:
    window = between(truth, t0_s, t1_s)
    return sum(abs(s.rates_radps[2]) for s in window) / len(window) if window else math.nan
