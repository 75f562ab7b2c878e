"""Exact zero-order-hold solution of the translational model, eqs. (1)-(4), batched and loop-free.

With the attitude and thrust held over an interval the specific force ``u = thrust_dir * u_z / m - g e_z`` is
constant and eq. (4)'s drag is linear, so each axis obeys ``v' = u - c v`` (``c = k / m``) and has a closed-form
step. A whole rollout is then a discounted cumulative sum, so the population of every generation is rolled out
in one numpy call without a Python loop over time. The closed form is exact: the plan it produces agrees with an
RK4 integration of :func:`companion.model.translational_acceleration` to rounding error (tested).
"""

from __future__ import annotations

import logging

import numpy as np
import numpy.typing as npt

from companion.profile import Vehicle

FloatArray = npt.NDArray[np.float64]

log = logging.getLogger(__name__)

_SERIES_BELOW = 1e-3  # c * t below which the Taylor series is more accurate than expm1


def decay_rates(vehicle: Vehicle) -> FloatArray:
    """Eq. (4)'s drag as a decay rate per axis, ``k / m`` [1/s]."""
    return np.asarray(vehicle.drag_lin_ns_per_m / vehicle.mass_kg, dtype=np.float64)


def _phi(c: FloatArray, t: FloatArray) -> FloatArray:
    """``integral_0^t exp(-c s) ds`` (velocity gained per unit force, and distance per unit initial speed)."""
    x = c * t
    small = np.abs(x) < _SERIES_BELOW
    exact = -np.expm1(-x) / np.where(small, 1.0, c)
    series = t * (1.0 - x / 2.0 + x * x / 6.0 - x * x * x / 24.0)
    return np.where(small, series, exact)


def _psi(c: FloatArray, t: FloatArray) -> FloatArray:
    """``integral_0^t phi(c, s) ds`` (distance per unit force over a held interval)."""
    x = c * t
    small = np.abs(x) < _SERIES_BELOW
    exact = (t - _phi(c, t)) / np.where(small, 1.0, c)
    series = t * t * (0.5 - x / 6.0 + x * x / 24.0 - x * x * x / 120.0)
    return np.where(small, series, exact)


def rollout(
    p0: FloatArray, v0: FloatArray, accel: FloatArray, dt_s: FloatArray, decay: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Positions and velocities (..., N + 1, 3) from p0, v0 (..., 3) under held specific forces (..., N, 3).

    ``dt_s`` (...,) is each batch member's interval; ``decay`` (3,) from :func:`decay_rates`.
    """
    n = accel.shape[-2]
    dt = np.asarray(dt_s, dtype=np.float64)[..., None]  # (..., 1)
    cdt = decay * dt  # (..., 3)
    beta = _phi(decay, dt)
    delta = _psi(decay, dt)
    k = np.arange(n + 1, dtype=np.float64)[:, None]  # (N + 1, 1)
    # v_k = a^k (v0 + beta sum_{j<k} a^-(j+1) u_j), a = exp(-c dt): a discounted cumulative sum
    log_pw = -cdt[..., None, :] * k  # (..., N + 1, 3)
    scaled = accel * np.exp(-log_pw[..., 1:, :])
    csum = np.zeros((*accel.shape[:-2], n + 1, 3))
    np.cumsum(scaled, axis=-2, out=csum[..., 1:, :])
    vel = np.exp(log_pw) * (v0[..., None, :] + beta[..., None, :] * csum)
    step = beta[..., None, :] * vel[..., :-1, :] + delta[..., None, :] * accel
    pos = np.zeros_like(vel)
    np.cumsum(step, axis=-2, out=pos[..., 1:, :])
    pos += p0[..., None, :]
    return pos, vel


def terminal_map(
    p0: FloatArray, v0: FloatArray, dt_s: FloatArray, n: int, decay: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The final state as an affine function of the held forces: ``p_N = pf + sum_k wp_k u_k``, same for v.

    Returns ``pf, vf`` (..., 3) (the response with ``u = 0``, i.e. hover thrust) and the weights
    ``wp, wv`` (..., N, 3).
    """
    dt = np.asarray(dt_s, dtype=np.float64)[..., None]  # (..., 1)
    horizon = dt * n
    pf = p0 + v0 * _phi(decay, horizon)
    vf = v0 * np.exp(-decay * horizon)
    beta = _phi(decay, dt)[..., None, :]  # (..., 1, 3)
    remaining = dt[..., None, :] * np.arange(n - 1, -1, -1, dtype=np.float64)[:, None]  # (..., N, 1)
    wv = beta * np.exp(-decay * remaining)
    wp = _psi(decay, dt)[..., None, :] + beta * _phi(decay, remaining)
    return pf, vf, wp, wv
