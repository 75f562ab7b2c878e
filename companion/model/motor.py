"""Motor and ESC behaviour: the output-to-rpm curve, PWM, first-order lag, and degradation laws.

Curve (see :mod:`companion.profile`): command ``c`` in [0, 1] -> normalized thrust
``t = (1 - k) c + k c^2`` (PX4's ``THR_MDL_FAC`` = k) -> ``rpm = sqrt(idle^2 + t (max^2 - idle^2))``.
Degradation of motor i with limit ``e`` (fraction of max rotor speed):
- ``cap``:   rpm = min(rpm_cmd, e * max_rpm)   -- invisible until the motor is asked for more than e
- ``scale``: rpm = e * rpm_cmd                 -- a weak motor or damaged prop, visible at any command
"""

from __future__ import annotations

import math
from typing import Literal, TypeVar

import numpy as np
import numpy.typing as npt

from companion.profile import Vehicle

FloatArray = npt.NDArray[np.float64]
DegradationLaw = Literal["cap", "scale"]
Num = TypeVar("Num", float, FloatArray)  # the curve's arithmetic, shared by the array and the per-sample paths


def _thrust_fraction(c: Num, vehicle: Vehicle) -> Num:
    """The curve's thrust for a command already clipped to [0, 1]."""
    k = vehicle.thrust_model_factor
    return (1.0 - k) * c + k * c * c


def _rpm2(t: Num, vehicle: Vehicle) -> Num:
    """The squared rotor speed for a thrust fraction."""
    idle2 = vehicle.idle_rpm**2
    return idle2 + t * (vehicle.max_rpm**2 - idle2)


def _command(pwm_us: Num, vehicle: Vehicle) -> Num:
    """The unclipped normalized command of a PWM output."""
    return (pwm_us - vehicle.pwm_min_us) / (vehicle.pwm_max_us - vehicle.pwm_min_us)


def _clipped(c: float) -> float:
    return min(max(c, 0.0), 1.0)


def thrust_fraction_from_command(command: npt.ArrayLike, vehicle: Vehicle) -> FloatArray:
    return _thrust_fraction(np.clip(np.asarray(command, dtype=np.float64), 0.0, 1.0), vehicle)


def command_from_thrust_fraction(fraction: npt.ArrayLike, vehicle: Vehicle) -> FloatArray:
    t = np.clip(np.asarray(fraction, dtype=np.float64), 0.0, 1.0)
    k = vehicle.thrust_model_factor
    if k < 1e-9:
        return t
    return (-(1.0 - k) + np.sqrt((1.0 - k) ** 2 + 4.0 * k * t)) / (2.0 * k)


def rpm_from_command(command: npt.ArrayLike, vehicle: Vehicle) -> FloatArray:
    """Steady-state rotor speed [rpm] of a healthy motor for a normalized command in [0, 1]."""
    return np.sqrt(_rpm2(thrust_fraction_from_command(command, vehicle), vehicle))


def rpm_from_command_float(command: float, vehicle: Vehicle) -> float:
    """:func:`rpm_from_command` of one command, on a plain float (the per-sample paths: no array overhead)."""
    return math.sqrt(_rpm2(_thrust_fraction(_clipped(command), vehicle), vehicle))


def command_from_rpm(rpm: npt.ArrayLike, vehicle: Vehicle) -> FloatArray:
    """Inverse of :func:`rpm_from_command` (clipped to [0, 1])."""
    w = np.asarray(rpm, dtype=np.float64)
    idle2 = vehicle.idle_rpm**2
    t = (w * w - idle2) / (vehicle.max_rpm**2 - idle2)
    return command_from_thrust_fraction(t, vehicle)


def pwm_from_command(command: npt.ArrayLike, vehicle: Vehicle) -> FloatArray:
    c = np.clip(np.asarray(command, dtype=np.float64), 0.0, 1.0)
    return vehicle.pwm_min_us + c * (vehicle.pwm_max_us - vehicle.pwm_min_us)


def command_from_pwm(pwm_us: npt.ArrayLike, vehicle: Vehicle) -> FloatArray:
    return np.clip(_command(np.asarray(pwm_us, dtype=np.float64), vehicle), 0.0, 1.0)


def command_from_pwm_float(pwm_us: float, vehicle: Vehicle) -> float:
    """:func:`command_from_pwm` of one output, on a plain float."""
    return _clipped(_command(pwm_us, vehicle))


def degraded_rpm(
    rpm_cmd: npt.ArrayLike, motor_limits: npt.ArrayLike, laws: npt.ArrayLike, vehicle: Vehicle
) -> FloatArray:
    """Rotor speed (..., n) a degraded motor reaches for a commanded speed; ``laws`` is 'cap'/'scale' per motor."""
    w = np.asarray(rpm_cmd, dtype=np.float64)
    e = np.asarray(motor_limits, dtype=np.float64)
    is_scale = np.asarray(laws) == "scale"
    return np.where(is_scale, e * w, np.minimum(w, e * vehicle.max_rpm))


def lag_step(rpm: FloatArray, rpm_target: FloatArray, dt_s: float, vehicle: Vehicle) -> FloatArray:
    """Exact first-order response over ``dt_s`` with the profile's motor time constant."""
    alpha = 1.0 - math.exp(-dt_s / vehicle.motor_time_constant_s)
    return np.asarray(rpm + alpha * (rpm_target - rpm), dtype=np.float64)
