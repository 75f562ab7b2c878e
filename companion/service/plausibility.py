"""Plausibility gates in front of the telemetry topics: range and jump checks against physics.

A finite value is not a plausible one: a valid-CRC LOCAL_POSITION_NED claiming 3e38 m once turned a landing into
a crash. Each gate returns None to accept a sample or the reason it refuses it; the topic drops and counts
refused samples (see :class:`companion.service.hub.Topic`). Bounds are generous on purpose (an impact, an EKF
reset and a spinning vehicle must pass); they refuse what no quadrotor can do.

Jumps: a position or velocity that disagrees with the last accepted sample by more than the vehicle could have
moved is refused, unless the following samples confirm it (PX4 resets its local position estimate now and
then, and a gate that refused a real reset forever would blind the service).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from companion.service.telemetry import ActuatorOutputs, AttitudeState, HomePosition, Imu, Kinematics

if TYPE_CHECKING:
    from companion.service.hub import Stamped

MAX_POSITION_M = 1e5  # 100 km from the EKF origin
MAX_SPEED_MPS = 100.0
MAX_ACCEL_MPS2 = 80.0  # an impact spike on the estimate; no manoeuvre comes close
JUMP_SLACK_M = 5.0  # EKF corrections and GPS glitches the estimator itself absorbs
VELOCITY_SLACK_MPS = 4.0
HISTORY_STALE_S = 1.0  # older than this, the last sample says nothing about the next one
RESET_CONFIRM_SAMPLES = 5  # consecutive self-consistent samples that confirm an estimator reset
MAX_ANGLE_RAD = 2.0 * math.pi + 1e-3
MAX_SPECIFIC_FORCE_MPS2 = 160.0  # 16 g: PX4's accelerometer range; beyond it a reading is corrupt
MAX_OUTPUT_COUNT = 32
OUTPUT_RANGE = (-1.5, 3000.0)  # normalized outputs (-1..1) or PWM microseconds (PX4: 0..2500)
MAX_HOME_ALT_M = 10_000.0


def _consistent(a: Kinematics, b: Kinematics, dt_s: float) -> str | None:
    """None when ``b`` can follow ``a`` after ``dt_s``, else why not."""
    dt = max(dt_s, 0.0)
    predicted = [a.position_ned_m[i] + a.velocity_ned_mps[i] * dt for i in range(3)]
    dp = math.dist(predicted, b.position_ned_m)
    if dp > JUMP_SLACK_M + 0.5 * MAX_ACCEL_MPS2 * dt * dt:
        return f"position jumped {dp:.1f} m in {dt:.2f} s"
    dv = math.dist(a.velocity_ned_mps, b.velocity_ned_mps)
    if dv > VELOCITY_SLACK_MPS + MAX_ACCEL_MPS2 * dt:
        return f"velocity jumped {dv:.1f} m/s in {dt:.2f} s"
    return None


def kinematics_range(k: Kinematics) -> str | None:
    values = (*k.position_ned_m, *k.velocity_ned_mps)
    if not all(math.isfinite(v) for v in values):
        return "non-finite position or velocity"
    if max(abs(v) for v in k.position_ned_m) > MAX_POSITION_M:
        return f"position {k.position_ned_m} beyond {MAX_POSITION_M:.0f} m"
    if math.hypot(*k.velocity_ned_mps) > MAX_SPEED_MPS:
        return f"speed {math.hypot(*k.velocity_ned_mps):.3g} m/s beyond {MAX_SPEED_MPS:.0f} m/s"
    return None


class KinematicsGate:
    """Range check, then a jump check against the last accepted sample, with confirmation of resets."""

    def __init__(self) -> None:
        self._candidate: tuple[Kinematics, float] | None = None
        self._confirmations = 0

    def __call__(self, k: Kinematics, last: Stamped[Kinematics] | None, t_s: float) -> str | None:
        bad = kinematics_range(k)
        if bad is not None:
            return bad
        if last is None or t_s - last.t_s > HISTORY_STALE_S:
            self._candidate = None
            return None
        jump = _consistent(last.value, k, t_s - last.t_s)
        if jump is None:
            self._candidate = None
            return None
        # a jump: refuse it unless it is the start of a new, self-consistent history (an estimator reset)
        if self._candidate is not None and _consistent(self._candidate[0], k, t_s - self._candidate[1]) is None:
            self._confirmations += 1
        else:
            self._confirmations = 0
        self._candidate = (k, t_s)
        if self._confirmations >= RESET_CONFIRM_SAMPLES:
            self._candidate = None
            self._confirmations = 0
            return None
        return jump


def attitude_gate(a: AttitudeState, last: Stamped[AttitudeState] | None, t_s: float) -> str | None:
    if not all(math.isfinite(v) and abs(v) <= MAX_ANGLE_RAD for v in a.euler_ned_rad):
        return f"attitude {a.euler_ned_rad} not an angle"
    return None


def imu_gate(m: Imu, last: Stamped[Imu] | None, t_s: float) -> str | None:
    if not all(math.isfinite(v) and abs(v) <= MAX_SPECIFIC_FORCE_MPS2 for v in m.accel_frd_mps2):
        return f"specific force {m.accel_frd_mps2} beyond an accelerometer's range"
    return None


def actuator_gate(o: ActuatorOutputs, last: Stamped[ActuatorOutputs] | None, t_s: float) -> str | None:
    if not 0 <= o.active <= MAX_OUTPUT_COUNT:
        return f"output count {o.active}"
    lo, hi = OUTPUT_RANGE
    used = o.actuator[: o.active]
    if not all(math.isfinite(v) and lo <= v <= hi for v in used):
        return f"actuator output outside [{lo}, {hi}]"
    return None


def home_gate(h: HomePosition, last: Stamped[HomePosition] | None, t_s: float) -> str | None:
    if not (abs(h.lat_deg) <= 90.0 and abs(h.lon_deg) <= 180.0 and abs(h.alt_m) <= MAX_HOME_ALT_M):
        return f"home ({h.lat_deg}, {h.lon_deg}, {h.alt_m}) out of range"
    return None
