"""Fixed-step integration of the model (classic RK4), batched like the model itself."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from companion.model.dynamics import state_derivative
from companion.profile import Vehicle

FloatArray = npt.NDArray[np.float64]


def rk4_step(
    x: FloatArray,
    u: FloatArray,
    dt_s: float,
    vehicle: Vehicle,
    gyro_radps: FloatArray | float = 0.0,
    ext_accel_mps2: FloatArray | None = None,
) -> FloatArray:
    """One RK4 step of length ``dt_s`` with inputs ``u`` (..., 4) held constant; x (..., 12)."""
    k1 = state_derivative(x, u, vehicle, gyro_radps, ext_accel_mps2)
    k2 = state_derivative(x + 0.5 * dt_s * k1, u, vehicle, gyro_radps, ext_accel_mps2)
    k3 = state_derivative(x + 0.5 * dt_s * k2, u, vehicle, gyro_radps, ext_accel_mps2)
    k4 = state_derivative(x + dt_s * k3, u, vehicle, gyro_radps, ext_accel_mps2)
    return x + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def simulate(x0: npt.ArrayLike, u_seq: npt.ArrayLike, dt_s: float, vehicle: Vehicle) -> FloatArray:
    """Roll out inputs ``u_seq`` (..., N, 4) from ``x0`` (..., 12); returns states (..., N + 1, 12)."""
    x = np.asarray(x0, dtype=np.float64)
    u_seq = np.asarray(u_seq, dtype=np.float64)
    n = u_seq.shape[-2]
    out = np.empty((*np.broadcast_shapes(x.shape[:-1], u_seq.shape[:-2]), n + 1, x.shape[-1]))
    out[..., 0, :] = x
    for k in range(n):
        x = rk4_step(x, u_seq[..., k, :], dt_s, vehicle)
        out[..., k + 1, :] = x
    return out
