"""Rotor speeds <-> inputs (eqs. 15-19) from the profile's motor geometry, and allocation under speed caps.

The mixer ``M`` (4 x n_motors) maps squared rotor speeds [rpm^2] to the inputs ``[u_z, u_phi, u_theta, u_psi]``:

- ``u_z     = sum b * w_i^2``
- ``u_phi   = sum b * y_i * w_i^2``        (roll moment about body x; y_i is the rotor's left offset)
- ``u_theta = sum -b * x_i * w_i^2``       (pitch moment about body y-left; x_i is the forward offset)
- ``u_psi   = sum d * s_i * w_i^2``        (reaction torque; s_i = +1 for cw rotors, -1 for ccw)

For the paper's plus layout (motor 1 front, 2 left, 3 rear, 4 right; 1 and 3 cw) these rows are exactly
eqs. (16)-(19). The gyroscopic speed of eq. (15) is ``sum s_i * w_i``.

Saturation policy (:func:`desaturate`): PX4's sequential desaturation with air-mode off. Roll and pitch are
mixed with thrust first; thrust may only be *reduced* to unsaturate; then roll and pitch are scaled; yaw is
added last and is the first thing given up (with 15 % headroom above the top, as PX4 allows), and finally
thrust is reduced again. The same function serves the model's allocation (bounds in rpm^2 from the motor caps)
and the fake autopilot's PX4-like allocator (bounds [0, 1], unaware of a degraded motor).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.errors import InputError
from companion.model.layout import U
from companion.profile import Vehicle

FloatArray = npt.NDArray[np.float64]

_EPS = 1e-12
YAW_HEADROOM = 0.15


def mixer_matrix(vehicle: Vehicle) -> FloatArray:
    """(4, n) matrix from squared rotor speeds [rpm^2] to inputs [N, N m, N m, N m]."""
    b, d = vehicle.thrust_coeff, vehicle.drag_coeff
    x = vehicle.motor_xy_flu_m[:, 0]
    y = vehicle.motor_xy_flu_m[:, 1]
    m = np.stack([b * np.ones_like(x), b * y, -b * x, d * vehicle.yaw_sign])
    m.setflags(write=False)
    return m


def allocation_matrix(vehicle: Vehicle) -> FloatArray:
    """(n, 4) inverse of :func:`mixer_matrix`: columns are the rpm^2 patterns of unit thrust, roll, pitch, yaw."""
    inv = np.asarray(np.linalg.inv(mixer_matrix(vehicle)), dtype=np.float64)
    inv.setflags(write=False)
    return inv


def _lincomb(coeffs: FloatArray, w: FloatArray) -> FloatArray:
    """``w @ coeffs.T`` as an explicit sum, so batched and single calls round identically."""
    out = np.zeros((*w.shape[:-1], coeffs.shape[0]))
    for j in range(coeffs.shape[1]):
        out = out + coeffs[:, j] * w[..., j : j + 1]
    return out


def inputs_from_rotor_speeds(rotor_rpm: npt.ArrayLike, vehicle: Vehicle) -> FloatArray:
    """Eqs. (16)-(19): rotor speeds (..., n) [rpm] -> inputs (..., 4)."""
    w = np.asarray(rotor_rpm, dtype=np.float64)
    return _lincomb(mixer_matrix(vehicle), w * w)


def gyro_speed_radps(rotor_rpm: npt.ArrayLike, vehicle: Vehicle) -> FloatArray:
    """Eq. (15): signed sum of rotor speeds (...,) in rad/s (the paper writes it in rpm; J_T needs rad/s)."""
    w = np.asarray(rotor_rpm, dtype=np.float64)
    return _lincomb(vehicle.yaw_sign[None, :], w)[..., 0] * (2.0 * np.pi / 60.0)


def _desaturation_gain(vec: FloatArray, sp: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """PX4's computeDesaturationGain, batched: the gain along ``vec`` that best removes the saturation."""
    usable = np.abs(vec) > _EPS
    safe = np.where(usable, vec, 1.0)
    k_lo = np.where(usable & (sp < lo), (lo - sp) / safe, 0.0)
    k_hi = np.where(usable & (sp > hi), (hi - sp) / safe, 0.0)
    k = np.concatenate([k_lo, k_hi], axis=-1)
    k_min = np.minimum(k.min(axis=-1), 0.0)
    k_max = np.maximum(k.max(axis=-1), 0.0)
    return np.asarray(k_min + k_max, dtype=np.float64)[..., None]


def _desaturate_along(
    sp: FloatArray, vec: FloatArray, lo: FloatArray, hi: FloatArray, reduce_only: bool = False
) -> FloatArray:
    gain = _desaturation_gain(vec, sp, lo, hi)
    if reduce_only:
        # ``vec`` points towards more thrust; only a negative gain (less thrust) is allowed
        gain = np.minimum(gain, 0.0)
    sp = sp + gain * vec
    return sp + 0.5 * _desaturation_gain(vec, sp, lo, hi) * vec


def desaturate(control: npt.ArrayLike, alloc: FloatArray, lo: npt.ArrayLike, hi: npt.ArrayLike) -> FloatArray:
    """Allocate ``control`` (..., 4) [thrust, roll, pitch, yaw] to actuators (..., n) within [lo, hi].

    ``alloc`` (n, 4) maps controls to actuator values (both linear); ``lo``/``hi`` broadcast to (..., n).
    Returns actuator values clipped to the bounds, following PX4's air-mode-off sequential desaturation.
    """
    control = np.asarray(control, dtype=np.float64)
    lo = np.broadcast_to(np.asarray(lo, dtype=np.float64), (*control.shape[:-1], alloc.shape[0]))
    hi = np.broadcast_to(np.asarray(hi, dtype=np.float64), lo.shape)
    col = [np.broadcast_to(alloc[:, k], lo.shape) for k in range(4)]
    sp = (
        col[U.THRUST] * control[..., U.THRUST : U.THRUST + 1]
        + col[U.ROLL] * control[..., U.ROLL : U.ROLL + 1]
        + col[U.PITCH] * control[..., U.PITCH : U.PITCH + 1]
    )
    sp = _desaturate_along(sp, col[U.THRUST], lo, hi, reduce_only=True)
    sp = _desaturate_along(sp, col[U.ROLL], lo, hi)
    sp = _desaturate_along(sp, col[U.PITCH], lo, hi)
    sp = sp + col[U.YAW] * control[..., U.YAW : U.YAW + 1]
    sp = _desaturate_along(sp, col[U.YAW], lo, hi + YAW_HEADROOM * (hi - lo))
    sp = _desaturate_along(sp, col[U.THRUST], lo, hi, reduce_only=True)
    return np.clip(sp, lo, hi)


def check_motor_limits(motor_limits: npt.ArrayLike, n_motors: int = 4) -> FloatArray:
    """Validate per-motor limits ``e_i`` (fractions of max rotor speed) and return them as an array."""
    e = np.asarray(motor_limits, dtype=np.float64)
    if e.shape[-1:] != (n_motors,):
        raise InputError(f"motor_limits must have {n_motors} entries, got shape {e.shape}")
    if not np.all(np.isfinite(e)) or np.any(e < 0.0) or np.any(e > 1.0):
        raise InputError(f"motor_limits must be fractions in [0, 1], got {e.tolist()}")
    return e


def rotor_speed_bounds_rpm2(vehicle: Vehicle, motor_limits: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Bounds on squared rotor speeds (..., n): idle below, ``(e_i * max_rpm)^2`` above (never below idle)."""
    e = check_motor_limits(motor_limits)
    hi = (e * vehicle.max_rpm) ** 2
    lo = np.minimum(np.full_like(hi, vehicle.idle_rpm**2), hi)
    return lo, hi


@dataclass(frozen=True)
class Allocation:
    """Result of :func:`allocate`: rotor speeds, the inputs they really produce, and what was given up."""

    rotor_rpm: FloatArray  # (..., n)
    inputs: FloatArray  # (..., 4)
    saturated: npt.NDArray[np.bool_]  # (..., n) motor at its idle or capped speed
    limited: npt.NDArray[np.bool_]  # (...,) the produced inputs differ from the request


def allocate(inputs: npt.ArrayLike, vehicle: Vehicle, motor_limits: npt.ArrayLike = (1.0, 1.0, 1.0, 1.0)) -> Allocation:
    """Inverse of eqs. (16)-(19) under per-motor speed caps, with the roll/pitch-before-yaw policy."""
    u = np.asarray(inputs, dtype=np.float64)
    lo, hi = rotor_speed_bounds_rpm2(vehicle, motor_limits)
    w2 = desaturate(u, allocation_matrix(vehicle), lo, hi)
    tol = 1e-9 * vehicle.max_rpm**2
    saturated = (w2 <= lo + tol) | (w2 >= hi - tol)
    produced = _lincomb(mixer_matrix(vehicle), w2)
    scale = np.maximum(np.abs(u), 1e-3)
    limited = np.any(np.abs(produced - u) > 1e-9 * scale, axis=-1)
    return Allocation(np.sqrt(w2), produced, saturated, limited)
