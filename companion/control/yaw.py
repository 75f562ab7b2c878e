"""Yaw relaxation: the lever that saves a quad with one weak motor (see ``docs/service.md``).

PX4's allocator keeps yaw, so with one weak motor it pulls the healthy pair down and the vehicle sinks. Two
levels of relaxation, chosen from the envelope and the detector's estimate:

- ``ZERO_FEEDBACK``: zero the yaw-rate PID (``MC_YAWRATE_P/I/D = 0``, ``MC_YAW_P = 0``, ``MC_YR_INT_LIM = 0``).
  The allocator is still asked for *zero* yaw torque, so the weak motor's command must still fit in [0, 1];
  :func:`zero_feedback_max_thrust_n` computes how much collective thrust that leaves.
- ``TORQUE``: additionally ``MC_YAWRATE_FF = 1`` and the ``body_yaw_rate`` of SET_ATTITUDE_TARGET carries a
  normalized yaw torque in the direction of the spin, which unloads the weak motor (:class:`YawTorqueSizer`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.envelope import YawMode, compute_envelope
from companion.errors import InputError
from companion.model import U, allocation_matrix, check_motor_limits, desaturate
from companion.profile import Vehicle

FloatArray = npt.NDArray[np.float64]


class YawLevel(enum.Enum):
    NONE = "none"
    ZERO_FEEDBACK = "zero_feedback"
    TORQUE = "torque"


# Parameter values per level, and the range each one must fall in before it is sent (PX4 does not check).
_ZERO = {"MC_YAWRATE_P": 0.0, "MC_YAWRATE_I": 0.0, "MC_YAWRATE_D": 0.0, "MC_YAW_P": 0.0, "MC_YR_INT_LIM": 0.0}
PARAM_RANGES: dict[str, tuple[float, float]] = {
    "MC_YAWRATE_P": (0.0, 0.6),
    "MC_YAWRATE_I": (0.0, 0.6),
    "MC_YAWRATE_D": (0.0, 0.1),
    "MC_YAW_P": (0.0, 5.0),
    "MC_YR_INT_LIM": (0.0, 1.0),
    "MC_YAWRATE_FF": (0.0, 1.0),
}


def param_changes(level: YawLevel) -> dict[str, float]:
    """The PX4 parameters to set for a level (validated against :data:`PARAM_RANGES`)."""
    if level is YawLevel.NONE:
        return {}
    changes = dict(_ZERO)
    if level is YawLevel.TORQUE:
        changes["MC_YAWRATE_FF"] = 1.0
    for name, value in changes.items():
        validate_param(name, value)
    return changes


def validate_param(name: str, value: float) -> None:
    lo, hi = PARAM_RANGES[name]
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InputError(f"refusing to set {name}={value}: outside [{lo}, {hi}]")


def normalized_allocation(vehicle: Vehicle) -> FloatArray:
    """PX4-style normalized allocation (n, 4): thrust column 1 per motor, other columns max |entry| = 1."""
    alloc = allocation_matrix(vehicle).copy()
    alloc[:, U.THRUST] /= alloc[:, U.THRUST].max()
    for k in (U.ROLL, U.PITCH, U.YAW):
        alloc[:, k] /= np.abs(alloc[:, k]).max()
    return alloc


def _zero_feedback_thrust(
    commands: FloatArray, alloc: FloatArray, cap: FloatArray, iterations: int
) -> tuple[FloatArray, FloatArray]:
    """Physical thrust fractions (sum per command) and whether roll/pitch balance was reached."""
    rp = np.zeros((commands.size, 2))
    zeros = np.zeros_like(commands)
    for _ in range(iterations):
        u = desaturate(np.stack([commands, rp[:, 0], rp[:, 1], zeros], axis=-1), alloc, 0.0, 1.0)
        # physical roll/pitch moments in the normalized frame (columns are +-1 patterns)
        moment = np.minimum(u, cap) @ alloc[:, [U.ROLL, U.PITCH]] / 4.0
        rp = rp - moment  # unit gain: one-step convergence while no motor is saturated
    f = np.minimum(desaturate(np.stack([commands, rp[:, 0], rp[:, 1], zeros], axis=-1), alloc, 0.0, 1.0), cap)
    balanced = np.abs(f @ alloc[:, [U.ROLL, U.PITCH]] / 4.0).max(axis=1) < 1e-5
    return f.sum(axis=1), balanced


def zero_feedback_max_thrust_n(vehicle: Vehicle, motor_limits: npt.ArrayLike, iterations: int = 20) -> float:
    """Collective thrust PX4 can hold level with zero yaw feedback and an allocator unaware of the caps.

    For each collective command the attitude loop's integrators settle roll/pitch commands that balance the
    *physical* moments (the weak motor gives ``min(command, e^2)`` of its thrust); the answer is the largest
    physical thrust over commands whose balance is reached. Solved by iterating that integrator for a coarse
    grid of commands at once, then for a fine grid around the best one.
    """
    e = check_motor_limits(motor_limits)
    alloc = normalized_allocation(vehicle)
    cap = e**2  # thrust fraction available per motor (command ~ thrust with THR_MDL_FAC = 0)
    best = 0.0
    lo, hi = 0.2, 1.0
    for _ in range(3):  # coarse grid, then two refinements around the best balanced command
        commands = np.linspace(lo, hi, 21)
        total, balanced = _zero_feedback_thrust(commands, alloc, cap, iterations)
        if not balanced.any():
            break
        i = int(np.argmax(np.where(balanced, total, -np.inf)))
        best = max(best, float(total[i]))
        step = commands[1] - commands[0]
        lo, hi = max(0.0, commands[i] - step), min(1.0, commands[i] + step)
    return best * vehicle.max_motor_thrust_n


@dataclass(frozen=True)
class YawDecision:
    level: YawLevel
    max_thrust_n: float  # the collective thrust the chosen level leaves, for planning
    reason: str

    @property
    def yaw_mode(self) -> YawMode:
        """The envelope to plan and track with: yaw held unless the level relaxes it."""
        return "held" if self.level is YawLevel.NONE else "relaxed"


def choose_level(vehicle: Vehicle, motor_limits: npt.ArrayLike, min_margin: float = 1.15) -> YawDecision:
    """The least intrusive level that leaves ``min_margin`` x weight of thrust (or the strongest one)."""
    held = compute_envelope(vehicle, motor_limits, "held")
    if held.thrust_margin >= min_margin:
        return YawDecision(YawLevel.NONE, held.max_thrust_n, f"yaw held leaves T/W {held.thrust_margin:.2f}")
    zf = zero_feedback_max_thrust_n(vehicle, motor_limits)
    if zf / vehicle.weight_n >= min_margin:
        return YawDecision(YawLevel.ZERO_FEEDBACK, zf, f"zero yaw feedback leaves T/W {zf / vehicle.weight_n:.2f}")
    relaxed = compute_envelope(vehicle, motor_limits, "relaxed")
    return YawDecision(
        YawLevel.TORQUE, relaxed.max_thrust_n, f"yaw torque needed: relaxed envelope T/W {relaxed.thrust_margin:.2f}"
    )


class YawTorqueSizer:
    """Normalized yaw torque for level TORQUE: ``-(T - e^2 + margin)`` in the spin direction, bounded and rate-limited.

    ``T`` is the collective command; with thrust linear in command the weak motor gives ``e^2`` at most, and a
    yaw torque of ``T - e^2`` moves its diagonal pair's load onto the healthy pair (derivation in
    ``docs/service.md``). The healthy pair then runs at ``T + |Y| = 2 T - e^2 + margin``; it must stay below
    ``top`` so PX4's allocator keeps roll/pitch authority (at saturation it cuts the collective thrust). Hence
    the collective ceiling :attr:`max_collective` that the tracker must respect in this mode.
    """

    def __init__(
        self, vehicle: Vehicle, weak_motor: int, limit_e: float, margin: float = 0.03,
        max_torque: float = 0.7, rate_per_s: float = 1.5, top: float = 0.97,
    ) -> None:
        if not 1 <= weak_motor <= len(vehicle.yaw_sign):
            raise InputError(f"weak motor must be 1..{len(vehicle.yaw_sign)}, got {weak_motor}")
        # NED yaw is clockwise-positive; a weak ccw rotor (yaw_sign -1, FLU) lets the vehicle spin ccw (NED -).
        self._sign = float(vehicle.yaw_sign[weak_motor - 1])
        self._cap = limit_e**2
        self._margin = margin
        self._max = max_torque
        self._rate = rate_per_s
        self._top = top
        self._value = 0.0

    @property
    def max_collective(self) -> float:
        """The largest useful collective command: above it the healthy pair loses its control headroom."""
        return (self._top + self._cap - self._margin) / 2.0

    def update(self, thrust_command: float, dt_s: float) -> float:
        magnitude = min(max(thrust_command - self._cap + self._margin, 0.0), self._max, self._top - thrust_command)
        target = self._sign * max(magnitude, 0.0)
        step = self._rate * max(dt_s, 0.0)
        self._value += min(max(target - self._value, -step), step)
        return self._value
