"""What the vehicle can still do with degraded motors: the degraded-rotor envelope.

Law: a motor whose rotor speed is limited to ``e_i * max_rpm`` can give at most ``b (e_i max_rpm)^2`` newtons
(thrust ~ rotor speed squared, eq. 16), i.e. the fraction ``e_i^2`` of its healthy thrust. Its minimum is the
idle speed.

Two yaw modes:

- ``held``: all three moments are zero (full attitude *and* yaw control). For a symmetric quad every motor
  must then give the same thrust, so one weak motor caps the collective thrust at ``4 e^2 T_motor``.
- ``relaxed``: roll and pitch moments are zero but the yaw moment is free (the vehicle is allowed to spin;
  rotor-inflow and rotational drag balance the yaw moment at a steady spin rate). On a quad-X the weak motor's
  diagonal partner must match it, the other pair may run up to full: ``2 (e^2 + 1) T_motor``.

Paper check (Table 1: healthy 32 N; Fig. 11 quotes 26.2 N and 19.2 N for 20 % and 40 % loss):
- 32 N: four motors at ``max_rpm`` (the profile's max_rpm is chosen for this).
- 26.2 N: one motor at 0.8 of its speed with yaw relaxed gives 16 (1 + 0.64) = 26.24 N.
- 19.2 N: *not* one motor at 0.6 relaxed (21.76 N) nor held (11.52 N); it is 0.6 x 32 N, i.e. a 40 % loss of
  *thrust* (speed fraction sqrt(0.6) = 0.775) on one motor with yaw held (or on all motors). The paper mixes the
  two readings; ``docs/model.md`` records this, and the tests check each figure under its reading.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from companion.errors import InputError
from companion.model.layout import U
from companion.model.mixer import allocation_matrix, check_motor_limits, rotor_speed_bounds_rpm2
from companion.profile import Vehicle

FloatArray = npt.NDArray[np.float64]
YawMode = Literal["held", "relaxed"]
YAW_MODES: tuple[YawMode, ...] = ("held", "relaxed")


def _feasible_interval(base: FloatArray, direction: FloatArray, lo: FloatArray, hi: FloatArray) -> tuple[float, float]:
    """Interval of s with ``lo <= base + s * direction <= hi`` (empty -> (inf, -inf))."""
    s_lo, s_hi = -math.inf, math.inf
    for b, d, lo_i, hi_i in zip(base, direction, lo, hi, strict=True):
        if abs(d) < 1e-18:
            if b < lo_i - 1e-9 or b > hi_i + 1e-9:
                return math.inf, -math.inf
            continue
        a1, a2 = (lo_i - b) / d, (hi_i - b) / d
        s_lo = max(s_lo, min(a1, a2))
        s_hi = min(s_hi, max(a1, a2))
    return s_lo, s_hi


def _thrust_range_2d(c_t: FloatArray, c_y: FloatArray, lo: FloatArray, hi: FloatArray) -> tuple[float, float]:
    """Min and max of T over {(T, Y): lo <= T c_t + Y c_y <= hi} by vertex enumeration (a 2-variable LP)."""
    rows = []
    for i in range(len(lo)):
        rows.append((c_t[i], c_y[i], lo[i]))
        rows.append((c_t[i], c_y[i], hi[i]))
    best_lo, best_hi = math.inf, -math.inf
    for (a1, b1, r1), (a2, b2, r2) in itertools.combinations(rows, 2):
        det = a1 * b2 - a2 * b1
        if abs(det) < 1e-30:
            continue
        t = (r1 * b2 - r2 * b1) / det
        y = (a1 * r2 - a2 * r1) / det
        w = t * c_t + y * c_y
        tol = 1e-9 * max(1.0, float(np.max(hi)))
        if np.all(w >= lo - tol) and np.all(w <= hi + tol):
            best_lo, best_hi = min(best_lo, t), max(best_hi, t)
    return best_lo, best_hi


@dataclass(frozen=True)
class Envelope:
    """The envelope for one set of motor limits and one yaw mode (all SI units)."""

    motor_limits: tuple[float, float, float, float]
    yaw_mode: YawMode
    weight_n: float
    max_thrust_held_n: float
    max_thrust_relaxed_n: float
    min_thrust_n: float
    max_tilt_rad: float  # largest tilt that still holds altitude at max thrust (and within the profile's limit)
    max_vertical_decel_mps2: float  # upward acceleration available at max thrust while level
    u_min: FloatArray  # (4,) [N, N m, N m, N m] bounds for the planner, moments at hover thrust
    u_max: FloatArray
    hover_yaw_moment_nm: float  # smallest |yaw moment| the allocation needs to hover (0 when yaw held)

    @property
    def max_thrust_n(self) -> float:
        return self.max_thrust_relaxed_n if self.yaw_mode == "relaxed" else self.max_thrust_held_n

    @property
    def can_hover(self) -> bool:
        return bool(self.max_thrust_n >= self.weight_n)

    @property
    def thrust_margin(self) -> float:
        """Max thrust over weight (1.0 = just hovers)."""
        return self.max_thrust_n / self.weight_n


def compute_envelope(
    vehicle: Vehicle, motor_limits: npt.ArrayLike = (1.0, 1.0, 1.0, 1.0), yaw_mode: YawMode = "relaxed"
) -> Envelope:
    """The degraded-rotor envelope of ``vehicle`` with per-motor speed limits ``e_i`` (1.0 healthy)."""
    if yaw_mode not in YAW_MODES:
        raise InputError(f"yaw_mode must be one of {YAW_MODES}, got {yaw_mode!r}")
    e = check_motor_limits(motor_limits)
    lo, hi = rotor_speed_bounds_rpm2(vehicle, e)
    alloc = allocation_matrix(vehicle)
    c_t, c_r, c_p, c_y = (alloc[:, k] for k in (U.THRUST, U.ROLL, U.PITCH, U.YAW))
    zero = np.zeros_like(c_t)

    held_lo, held_hi = _feasible_interval(zero, c_t, lo, hi)
    relaxed_lo, relaxed_hi = _thrust_range_2d(c_t, c_y, lo, hi)
    max_held = max(held_hi, 0.0)
    max_relaxed = max(relaxed_hi, max_held)
    t_max = max_relaxed if yaw_mode == "relaxed" else max_held
    t_min = relaxed_lo if yaw_mode == "relaxed" else held_lo
    w = vehicle.weight_n
    m = vehicle.mass_kg

    tilt = math.acos(min(1.0, w / t_max)) if t_max > w else 0.0
    tilt = min(tilt, vehicle.limits.max_tilt_rad)
    decel = max(0.0, (t_max - w) / m)

    # Moment bounds at hover thrust (or at the max thrust if it cannot hover); yaw is free in relaxed mode.
    t_ref = min(w, t_max)
    base = t_ref * c_t
    yaw_lo, yaw_hi = _feasible_interval(base, c_y, lo, hi)
    if yaw_mode == "relaxed" and yaw_lo <= yaw_hi:
        yaw_need = 0.0 if yaw_lo <= 0.0 <= yaw_hi else min(abs(yaw_lo), abs(yaw_hi))
        y_ref = 0.0 if yaw_need == 0.0 else (yaw_lo if abs(yaw_lo) < abs(yaw_hi) else yaw_hi)
    else:
        yaw_need, y_ref = 0.0, 0.0
    base = base + y_ref * c_y
    roll_lo, roll_hi = _feasible_interval(base, c_r, lo, hi)
    pitch_lo, pitch_hi = _feasible_interval(base, c_p, lo, hi)
    if yaw_mode == "held":
        yaw_lo, yaw_hi = _feasible_interval(t_ref * c_t, c_y, lo, hi)

    def _bound(v: float) -> float:
        return 0.0 if not math.isfinite(v) else v

    u_min = np.array([t_min, _bound(roll_lo), _bound(pitch_lo), _bound(yaw_lo)])
    u_max = np.array([t_max, _bound(roll_hi), _bound(pitch_hi), _bound(yaw_hi)])
    u_min.setflags(write=False)
    u_max.setflags(write=False)
    return Envelope(
        motor_limits=(float(e[0]), float(e[1]), float(e[2]), float(e[3])),
        yaw_mode=yaw_mode,
        weight_n=w,
        max_thrust_held_n=float(max_held),
        max_thrust_relaxed_n=float(max_relaxed),
        min_thrust_n=float(t_min),
        max_tilt_rad=float(tilt),
        max_vertical_decel_mps2=float(decel),
        u_min=u_min,
        u_max=u_max,
        hover_yaw_moment_nm=float(yaw_need),
    )


def steady_spin_rate_radps(vehicle: Vehicle, yaw_moment_nm: float) -> float:
    """Yaw rate at which the profile's rotational drag balances a constant yaw moment (signed)."""
    kq = float(vehicle.rot_drag_quad[2])
    kl = float(vehicle.rot_damping_lin[2])
    m = abs(yaw_moment_nm)
    if m == 0.0:
        return 0.0
    r = m / kl if kq < 1e-15 else (-kl + math.sqrt(kl * kl + 4.0 * kq * m)) / (2.0 * kq)
    return math.copysign(r, yaw_moment_nm)
