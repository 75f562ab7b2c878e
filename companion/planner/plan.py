"""The planner's result: a frozen :class:`Plan` with the full trajectory at a fixed sample period.

Sample ``k`` holds the state at ``t_s[k]`` and the attitude and thrust held over ``[t_s[k], t_s[k+1])``
(zero-order hold); the last sample is the touchdown and repeats the last attitude and thrust. Body rates at
``k`` are those that carry the attitude of sample ``k`` to that of ``k + 1`` (eqs. 20-22 inverted).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.planner.request import PlanRequest
from companion.planner.zones import clearance_m

FloatArray = npt.NDArray[np.float64]


log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Trajectory:
    t_s: FloatArray  # (N,)
    position_m: FloatArray  # (N, 3)
    velocity_mps: FloatArray  # (N, 3)
    euler_rad: FloatArray  # (N, 3) roll, pitch, yaw (ZYX, paper frame)
    body_rates_radps: FloatArray  # (N, 3) p, q, r
    thrust_n: FloatArray  # (N,) collective thrust u_z
    rotor_rpm: FloatArray  # (N, 4) PX4 motor order

    def __post_init__(self) -> None:
        for arr in vars(self).values():
            arr.setflags(write=False)

    @property
    def n_samples(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def tilt_rad(self) -> FloatArray:
        """Angle between the thrust axis and the vertical."""
        c = np.cos(self.euler_rad[:, 0]) * np.cos(self.euler_rad[:, 1])
        tilt: FloatArray = np.arccos(np.clip(c, -1.0, 1.0))
        return tilt


@dataclass(frozen=True)
class Feasibility:
    """``violations`` are broken constraints (empty when feasible); ``active`` are bounds the plan rides."""

    violations: tuple[str, ...]
    active: tuple[str, ...]

    @property
    def feasible(self) -> bool:
        return not self.violations


@dataclass(frozen=True)
class PlanStats:
    evaluations: int
    generations: int
    planning_time_s: float  # wall time of the optimisation alone
    stopped_by_deadline: bool


@dataclass(frozen=True, eq=False)
class Plan:
    request: PlanRequest
    profile: str
    trajectory: Trajectory
    cost: float  # landing time [s] (min-time) or eq. (23)'s integral [m s] (min-distance); nan if none
    report: Feasibility
    stats: PlanStats

    @property
    def feasible(self) -> bool:
        return self.report.feasible

    @property
    def landed(self) -> bool:
        """Whether the trajectory reaches the ground (a plan for a vehicle that cannot hover has one sample)."""
        return self.trajectory.n_samples > 1

    @property
    def landing_time_s(self) -> float | None:
        return float(self.trajectory.t_s[-1]) if self.landed else None

    @property
    def touchdown_speed_mps(self) -> float | None:
        return float(np.linalg.norm(self.trajectory.velocity_mps[-1])) if self.landed else None

    @property
    def final_position_m(self) -> tuple[float, float, float]:
        p = self.trajectory.position_m[-1]
        return float(p[0]), float(p[1]), float(p[2])

    @property
    def final_error_m(self) -> float:
        return math.dist(self.final_position_m, self.request.target_m)

    @property
    def max_tilt_rad(self) -> float:
        return float(np.max(self.trajectory.tilt_rad))

    @property
    def keep_out_clearance_m(self) -> tuple[float, ...]:
        """Closest approach of the trajectory's samples to each zone of the request (negative: inside)."""
        pos = self.trajectory.position_m
        return tuple(float(np.min(clearance_m(z, pos))) for z in self.request.keep_out)
