"""The paper's quadrotor model (eqs. 1-14, 20-22) as pure functions over a leading batch axis.

Frames: world ENU-like (x, y horizontal, z up), body FLU (x forward, y left, z up), ZYX Euler angles.
With these conventions a positive pitch tilts the thrust towards +x (eq. 1).

Deviations from the printed equations, all documented in ``docs/model.md``:
- rotational drag (eq. 13) is applied as ``-k * p * |p|`` so that it always opposes the motion (the printed
  ``-k p^2`` would accelerate a negative rate); a linear damping term from the profile is added.
- the gyroscopic speed of eq. (15) is in rad/s (J_T is in kg m^2).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from companion.model.layout import EULER, N_STATE, RATES, VEL, S, U
from companion.profile import Vehicle

FloatArray = npt.NDArray[np.float64]


def thrust_direction(euler: FloatArray) -> FloatArray:
    """World-frame unit thrust direction (..., 3) of eqs. (1)-(3) for Euler angles (..., 3)."""
    phi, theta, psi = euler[..., 0], euler[..., 1], euler[..., 2]
    sphi, cphi = np.sin(phi), np.cos(phi)
    sth, cth = np.sin(theta), np.cos(theta)
    spsi, cpsi = np.sin(psi), np.cos(psi)
    return np.stack(
        [
            spsi * sphi + cpsi * sth * cphi,
            -cpsi * sphi + spsi * sth * cphi,
            cth * cphi,
        ],
        axis=-1,
    )


def translational_acceleration(
    velocity: FloatArray, euler: FloatArray, thrust_n: FloatArray, vehicle: Vehicle
) -> FloatArray:
    """Eqs. (1)-(4): acceleration (..., 3) from velocity (..., 3), Euler angles (..., 3), thrust u_z (...,)."""
    m = vehicle.mass_kg
    acc: FloatArray = thrust_direction(euler) * (np.asarray(thrust_n)[..., None] / m)
    acc = acc - vehicle.drag_lin_ns_per_m / m * velocity
    gravity: FloatArray = np.array([0.0, 0.0, vehicle.gravity_mps2])
    return acc - gravity


def angular_acceleration(
    rates: FloatArray, moments: FloatArray, vehicle: Vehicle, gyro_radps: FloatArray | float = 0.0
) -> FloatArray:
    """Eqs. (5)-(14): body angular acceleration (..., 3) from rates (..., 3), moments (..., 3) [N m].

    ``gyro_radps`` (...,) is eq. (15)'s signed rotor speed sum (0 when the caller does not track rotors).
    """
    ix, iy, iz = vehicle.inertia_kgm2
    p, q, r = rates[..., 0], rates[..., 1], rates[..., 2]
    kq = vehicle.rot_drag_quad
    kl = vehicle.rot_damping_lin
    jt = vehicle.rotor_inertia_kgm2
    g = np.asarray(gyro_radps, dtype=np.float64)
    pdot = (iy - iz) / ix * q * r + moments[..., 0] / ix - (kq[0] * p * np.abs(p) + kl[0] * p) / ix + jt / ix * q * g
    qdot = (iz - ix) / iy * p * r + moments[..., 1] / iy - (kq[1] * q * np.abs(q) + kl[1] * q) / iy - jt / iy * p * g
    rdot = (ix - iy) / iz * p * q + moments[..., 2] / iz - (kq[2] * r * np.abs(r) + kl[2] * r) / iz
    return np.stack([pdot, qdot, rdot], axis=-1)


def euler_rates(euler: FloatArray, rates: FloatArray) -> FloatArray:
    """Eqs. (20)-(22): Euler angle derivatives (..., 3) from Euler angles and body rates (..., 3)."""
    phi, theta = euler[..., 0], euler[..., 1]
    p, q, r = rates[..., 0], rates[..., 1], rates[..., 2]
    sphi, cphi = np.sin(phi), np.cos(phi)
    cth = np.cos(theta)
    tth = np.tan(theta)
    return np.stack(
        [
            p + q * sphi * tth + r * cphi * tth,
            q * cphi - r * sphi,
            (q * sphi + r * cphi) / cth,
        ],
        axis=-1,
    )


def state_derivative(
    x: npt.ArrayLike,
    u: npt.ArrayLike,
    vehicle: Vehicle,
    gyro_radps: FloatArray | float = 0.0,
    ext_accel_mps2: FloatArray | None = None,
) -> FloatArray:
    """Full model ``xdot = f(x, u)``: state (..., 12), inputs (..., 4) -> derivative (..., 12).

    ``ext_accel_mps2`` (..., 3) adds a disturbance acceleration (wind gusts) in the world frame.
    """
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    xdot = np.empty(np.broadcast_shapes(x.shape, (*u.shape[:-1], N_STATE)))
    xdot[..., S.X : S.Z + 1] = x[..., VEL]
    acc = translational_acceleration(x[..., VEL], x[..., EULER], u[..., U.THRUST], vehicle)
    if ext_accel_mps2 is not None:
        acc = acc + ext_accel_mps2
    xdot[..., VEL] = acc
    xdot[..., EULER] = euler_rates(x[..., EULER], x[..., RATES])
    xdot[..., RATES] = angular_acceleration(x[..., RATES], u[..., U.ROLL :], vehicle, gyro_radps)
    return xdot


def hover_state(position_m: npt.ArrayLike = (0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> FloatArray:
    """A state (12,) at rest at ``position_m`` with level attitude."""
    x = np.zeros(N_STATE)
    x[S.X : S.Z + 1] = np.asarray(position_m, dtype=np.float64)
    x[S.YAW] = yaw_rad
    return x
