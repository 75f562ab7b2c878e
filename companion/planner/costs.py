"""The paper's costs: eq. (23) minimum distance and eq. (25) minimum time as distance over speed.

Both use the 1-norm, as the paper says of eq. (23) ("it has vector 1-norm") and prints in eq. (25).
"""

from __future__ import annotations

import logging

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

log = logging.getLogger(__name__)

_MIN_SPEED_MPS = 1e-3  # eq. (25) divides by a speed; a vehicle at rest has a large but finite cost


def distance_to_target(position_m: FloatArray, target_m: FloatArray) -> FloatArray:
    """``||p_d - p(t)||_1`` (...,) for positions (..., 3): eq. (23)'s integrand."""
    d: FloatArray = np.sum(np.abs(target_m - position_m), axis=-1)
    return d


def time_to_target(position_m: FloatArray, velocity_mps: FloatArray, target_m: FloatArray) -> FloatArray:
    """``||p_d - p(t)||_1 / ||pdot(t)||_1`` (...,): eq. (25)'s integrand, the speed being the one reached."""
    speed = np.maximum(np.sum(np.abs(velocity_mps), axis=-1), _MIN_SPEED_MPS)
    t: FloatArray = distance_to_target(position_m, target_m) / speed
    return t


def distance_integral(position_m: FloatArray, target_m: FloatArray, dt_s: FloatArray) -> FloatArray:
    """Eq. (23), ``integral ||p_d - p||_1 dt`` (...,) over samples (..., N + 1, 3), trapezoidal rule."""
    d = distance_to_target(position_m, target_m)
    return np.asarray(dt_s * (np.sum(d, axis=-1) - 0.5 * (d[..., 0] + d[..., -1])), dtype=np.float64)
