"""From held attitudes and thrust (or world thrust vectors) to a full :class:`Trajectory`.

Positions and velocities come from eqs. (1)-(4) (:func:`companion.model.translational_acceleration`) under a
zero-order hold, solved exactly by :mod:`companion.planner.zoh`. Body rates invert eqs. (20)-(22) on the
attitude change between samples; the moments that change them come from eqs. (5)-(14) inverted, and the
rotor speeds from eqs. (16)-(19) inverted under the motor caps.

Yaw: held, the plan keeps the start yaw. Relaxed, the allocation is given the smallest yaw moment that keeps
every rotor within its cap at the planned thrust, and the yaw that moment causes is integrated with the
rotational model (the vehicle spins; roll and pitch follow so that the thrust direction is the planned one).
"""

from __future__ import annotations

import logging
import math

import numpy as np
import numpy.typing as npt

from companion.envelope import YawMode
from companion.frames import euler_from_rotation, wrap_angle
from companion.model import (
    U,
    allocate,
    allocation_matrix,
    angular_acceleration,
    rotor_speed_bounds_rpm2,
    translational_acceleration,
)
from companion.planner.plan import Trajectory
from companion.planner.request import PlanRequest
from companion.planner.zoh import decay_rates, rollout
from companion.profile import Vehicle

FloatArray = npt.NDArray[np.float64]

log = logging.getLogger(__name__)


def euler_from_thrust_direction(direction: FloatArray, yaw_rad: FloatArray) -> FloatArray:
    """Roll and pitch that point the thrust along ``direction`` (..., 3) at a yaw (...,): eqs. (1)-(3) inverted."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    dx = c * direction[..., 0] + s * direction[..., 1]  # direction in the yaw-aligned frame
    dy = -s * direction[..., 0] + c * direction[..., 1]
    roll = -np.arcsin(np.clip(dy, -1.0, 1.0))
    pitch = np.arctan2(dx, direction[..., 2])
    return np.stack([roll, pitch, np.broadcast_to(yaw_rad, roll.shape)], axis=-1)


def body_rates_between(euler_from: FloatArray, euler_to: FloatArray, dt_s: float) -> FloatArray:
    """Body rates p, q, r (..., 3) that carry one attitude to the next in ``dt_s``: eqs. (20)-(22) inverted."""
    d = euler_to - euler_from
    d[..., 2] = wrap_angle(d[..., 2])
    mid = euler_from + 0.5 * d
    rate = d / dt_s
    phi, theta = mid[..., 0], mid[..., 1]
    sphi, cphi, sth, cth = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    droll, dpitch, dyaw = rate[..., 0], rate[..., 1], rate[..., 2]
    return np.stack(
        [droll - dyaw * sth, dpitch * cphi + dyaw * sphi * cth, -dpitch * sphi + dyaw * cphi * cth], axis=-1
    )


def min_yaw_moment(thrust_n: FloatArray, vehicle: Vehicle, motor_limits: npt.ArrayLike) -> FloatArray:
    """Smallest |yaw moment| (...,) with which ``thrust_n`` fits every rotor's cap at zero roll/pitch moment."""
    alloc = allocation_matrix(vehicle)
    lo, hi = rotor_speed_bounds_rpm2(vehicle, motor_limits)
    c_t, c_y = alloc[:, U.THRUST], alloc[:, U.YAW]
    base = thrust_n[..., None] * c_t
    a1, a2 = (lo - base) / c_y, (hi - base) / c_y
    y_lo = np.max(np.minimum(a1, a2), axis=-1)
    y_hi = np.min(np.maximum(a1, a2), axis=-1)
    # Above the relaxed maximum no yaw moment fits: take the middle, the rotor caps then clip the thrust.
    moment: FloatArray = np.where(y_lo <= y_hi, np.clip(0.0, y_lo, y_hi), 0.5 * (y_lo + y_hi))
    return moment


def rotor_rpm(inputs: FloatArray, vehicle: Vehicle, motor_limits: npt.ArrayLike, yaw_mode: YawMode) -> FloatArray:
    """Rotor speeds (..., 4) for inputs (..., 4) = [u_z, u_phi, u_theta, u_psi].

    Held: the model's PX4-like allocation. Relaxed: eqs. (16)-(19) inverted directly and clipped to the caps,
    because that allocation reduces thrust before it spends yaw, which is the opposite of relaxing yaw.
    """
    if yaw_mode == "held":
        return allocate(inputs, vehicle, motor_limits).rotor_rpm
    lo, hi = rotor_speed_bounds_rpm2(vehicle, motor_limits)
    w2 = inputs @ allocation_matrix(vehicle).T
    return np.sqrt(np.clip(w2, lo, hi))


def _tilt_rotation(direction: FloatArray) -> FloatArray:
    """(..., 3, 3) the smallest rotation taking the body z axis to ``direction`` (no twist about it)."""
    nx, ny, nz = direction[..., 0], direction[..., 1], direction[..., 2]
    k = 1.0 / (1.0 + nz)
    return np.stack(
        [
            np.stack([1.0 - k * nx * nx, -k * nx * ny, nx], axis=-1),
            np.stack([-k * nx * ny, 1.0 - k * ny * ny, ny], axis=-1),
            np.stack([-nx, -ny, nz], axis=-1),
        ],
        axis=-2,
    )


def spin_rates(yaw_moment_nm: FloatArray, rate0_radps: float, dt_s: float, vehicle: Vehicle) -> FloatArray:
    """Yaw rates (N,) of a level spin under held yaw moments (N,), Euler steps of eq. (7) with eq. (13)'s drag.

    Sequential (the rate feeds back through the drag), so it runs on Python floats: with p = q = 0 the model's
    :func:`companion.model.angular_acceleration` reduces to ``(M - k r |r| - c r) / I_z`` (tested equal).
    """
    iz = float(vehicle.inertia_kgm2[2])
    kq, kl = float(vehicle.rot_drag_quad[2]), float(vehicle.rot_damping_lin[2])
    out = []
    r = rate0_radps
    for moment in yaw_moment_nm.tolist():
        out.append(r)
        r += dt_s * (moment - kq * r * abs(r) - kl * r) / iz
    return np.asarray(out, dtype=np.float64)


def _spin_attitude(
    direction: FloatArray, yaw_moment: FloatArray, yaw0: float, rate0: float, dt_s: float, vehicle: Vehicle
) -> FloatArray:
    """Euler angles (N, 3) of a vehicle spinning under ``yaw_moment`` (N,) while its thrust points along ``direction``.

    The attitude is the tilt onto ``direction`` followed by the spin angle about the thrust axis; the spin rate
    follows the rotational model (eqs. 7, 13) under the yaw moment, and the start yaw is ``yaw0``.
    """
    rates = spin_rates(yaw_moment, rate0, dt_s, vehicle)
    spin = np.concatenate([[0.0], np.cumsum(rates[:-1]) * dt_s])
    tilt = _tilt_rotation(direction)
    # The start yaw of a tilted attitude is not its spin angle: the yaw of tilt Rz(offset) is the heading of its
    # first column, tilt[:2, :2] (cos, sin)(offset) in the horizontal plane, so that column points along yaw0
    # for (cos, sin)(offset) along tilt[:2, :2]^-1 (cos, sin)(yaw0).
    heading = np.linalg.solve(tilt[0, :2, :2], np.array([math.cos(yaw0), math.sin(yaw0)]))
    offset = math.atan2(float(heading[1]), float(heading[0]))
    return euler_from_rotation(tilt @ _rz(spin + offset))


def _rz(angle: FloatArray) -> FloatArray:
    c, s = np.cos(angle), np.sin(angle)
    z, o = np.zeros_like(angle), np.ones_like(angle)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def build(
    vehicle: Vehicle,
    request: PlanRequest,
    euler_rad: FloatArray,
    thrust_n: FloatArray,
    dt_s: float,
    yaw_moment_nm: FloatArray | None = None,
) -> Trajectory:
    """The trajectory flown with ``euler_rad`` (N, 3) and ``thrust_n`` (N,) held over N intervals of ``dt_s``.

    ``yaw_moment_nm`` (N,) replaces the yaw moment of the inverse dynamics (the relaxed spin's moment).
    """
    n = thrust_n.shape[0]
    p0 = np.asarray(request.start_m, dtype=np.float64)
    v0 = np.asarray(request.start_velocity_mps, dtype=np.float64)
    force = translational_acceleration(np.zeros((n, 3)), euler_rad, thrust_n, vehicle)
    pos, vel = rollout(p0, v0, force, np.asarray(dt_s), decay_rates(vehicle))
    euler = np.concatenate([euler_rad, euler_rad[-1:]])
    thrust = np.concatenate([thrust_n, thrust_n[-1:]])
    rates = np.zeros((n + 1, 3))
    rates[:-1] = body_rates_between(euler[:-1], euler[1:], dt_s)
    rate_change = np.zeros((n + 1, 3))
    rate_change[:-1] = np.diff(rates, axis=0) / dt_s
    moments = vehicle.inertia_kgm2 * (rate_change - angular_acceleration(rates, np.zeros((n + 1, 3)), vehicle))
    if yaw_moment_nm is not None:
        moments[:, 2] = np.concatenate([yaw_moment_nm, yaw_moment_nm[-1:]])
    inputs = np.concatenate([thrust[:, None], moments], axis=1)
    rpm = rotor_rpm(inputs, vehicle, request.motor_limits, request.yaw_mode)
    return Trajectory(
        t_s=np.arange(n + 1) * dt_s,
        position_m=pos,
        velocity_mps=vel,
        euler_rad=euler,
        body_rates_radps=rates,
        thrust_n=thrust,
        rotor_rpm=rpm,
    )


def build_from_thrust_vectors(vehicle: Vehicle, request: PlanRequest, force_n: FloatArray, dt_s: float) -> Trajectory:
    """The trajectory flown with world thrust vectors ``force_n`` (N, 3) held over N intervals."""
    thrust = np.linalg.norm(force_n, axis=-1)
    direction = force_n / thrust[:, None]
    if request.yaw_mode == "held":
        yaw = np.full(thrust.shape, request.start_yaw_rad)
        return build(vehicle, request, euler_from_thrust_direction(direction, yaw), thrust, dt_s)
    moment = min_yaw_moment(thrust, vehicle, request.motor_limits)
    euler = _spin_attitude(direction, moment, request.start_yaw_rad, request.start_yaw_rate_radps, dt_s, vehicle)
    return build(vehicle, request, euler, thrust, dt_s, moment)
