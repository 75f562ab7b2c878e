"""What the caller asks for (:class:`PlanRequest`) and how the planner is tuned (:class:`PlannerTuning`).

Both are frozen values passed explicitly; the planner keeps no module-level state. Vectors are metres (m/s)
in the paper's frame: x, y horizontal, z up; the target's z is the ground.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Literal, get_args

from companion.envelope import YAW_MODES, YawMode
from companion.errors import InputError
from companion.planner.zones import KeepOutZone, validate_zones

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]
MotorLimits = tuple[float, float, float, float]
CostKind = Literal["min-time", "min-distance"]
Algorithm = Literal["mga", "mpso"]
Strategy = Literal["horizon", "stepwise"]

MAX_COORDINATE_M = 1e5  # 100 km from the plan's origin: anything farther is a units mistake, not a landing
MAX_SPEED_MPS = 100.0  # no multirotor this planner serves flies faster

COSTS: tuple[CostKind, ...] = get_args(CostKind)
ALGORITHMS: tuple[Algorithm, ...] = get_args(Algorithm)
STRATEGIES: tuple[Strategy, ...] = get_args(Strategy)


@dataclass(frozen=True)
class PlanRequest:
    """One planning problem: where the vehicle is, where it may land, what its motors can still do."""

    start_m: Vec3
    target_m: Vec3
    start_velocity_mps: Vec3 = (0.0, 0.0, 0.0)
    start_yaw_rad: float = 0.0
    start_yaw_rate_radps: float = 0.0  # a vehicle already spinning (yaw relaxed) keeps spinning at first
    cost: CostKind = "min-time"
    algorithm: Algorithm = "mga"
    strategy: Strategy = "horizon"
    motor_limits: MotorLimits = (1.0, 1.0, 1.0, 1.0)
    yaw_mode: YawMode = "relaxed"
    seed: int = 0
    deadline_s: float | None = None
    keep_out: tuple[KeepOutZone, ...] = ()  # zones every sample stays clear of, by each zone's margin

    def validate(self) -> None:
        """Raise :class:`InputError` naming the first bad field."""
        for name, vec in (("start_m", self.start_m), ("target_m", self.target_m)):
            check_vector(name, vec, MAX_COORDINATE_M, "m")
        check_vector("start_velocity_mps", self.start_velocity_mps, MAX_SPEED_MPS, "m/s")
        for name, value in (("start_yaw_rad", self.start_yaw_rad), ("start_yaw_rate_radps", self.start_yaw_rate_radps)):
            if not math.isfinite(value):
                raise InputError(f"{name} must be finite, got {value}")
        if self.start_m[2] < self.target_m[2]:
            raise InputError(f"start z ({self.start_m[2]} m) is below the target's ground z ({self.target_m[2]} m)")
        choices: tuple[tuple[str, str, tuple[str, ...]], ...] = (
            ("cost", self.cost, COSTS),
            ("algorithm", self.algorithm, ALGORITHMS),
            ("strategy", self.strategy, STRATEGIES),
            ("yaw_mode", self.yaw_mode, YAW_MODES),
        )
        for field_name, choice, allowed in choices:
            if choice not in allowed:
                raise InputError(f"{field_name} must be one of {', '.join(allowed)}, got {choice!r}")
        if len(self.motor_limits) != 4 or not all(math.isfinite(e) and 0.0 <= e <= 1.0 for e in self.motor_limits):
            raise InputError(f"motor_limits must be four fractions in [0, 1], got {self.motor_limits}")
        if self.deadline_s is not None and not (math.isfinite(self.deadline_s) and self.deadline_s > 0.0):
            raise InputError(f"deadline_s must be a positive number of seconds, got {self.deadline_s}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InputError(f"seed must be a non-negative integer, got {self.seed!r}")
        validate_zones(self.keep_out)


def check_vector(name: str, vec: tuple[float, ...], limit: float, unit: str) -> None:
    """Three finite numbers, each within +-``limit``; the message names ``name`` (a field or a CLI option)."""
    if len(vec) != 3 or not all(math.isfinite(v) for v in vec):
        raise InputError(f"{name} must be three finite numbers, got {vec}")
    if not all(abs(v) <= limit for v in vec):
        raise InputError(f"{name} {vec}: each value must be within +-{limit:g} {unit}")


@dataclass(frozen=True)
class GAParams:
    """M-GA (Algorithm 2). Defaults are the paper's eta_s, eta_c, eta_m = 0.1, 0.02, 0.1.

    ``selection_pressure`` is eta_s in ``p_i ~ exp(-eta_s e_i / mean(e))``, ``crossover_extension`` eta_c of the
    blend crossover (31), ``mutation_rate`` eta_m the per-gene probability of (32) and ``mutation_scale`` the
    step as a fraction of the gene's range (the paper writes ``eta_s * randn``: the same 0.1).
    """

    selection_pressure: float = 0.1
    crossover_extension: float = 0.02
    mutation_rate: float = 0.1
    mutation_scale: float = 0.1


@dataclass(frozen=True)
class PSOParams:
    """M-PSO (Algorithm 1). Defaults are the paper's eta_v, eta_p, eta_g = 1.45, 2.99, 2.99.

    The paper leaves the inertia discount eta_d open; 0.9 brings the inertia below 1 after four iterations.
    ``velocity_limit`` is the paper's 0.2 of the range.
    """

    inertia: float = 1.45
    cognitive: float = 2.99
    social: float = 2.99
    inertia_discount: float = 0.9
    velocity_limit: float = 0.2


@dataclass(frozen=True)
class HorizonConfig:
    """Whole-descent search: population, generations, and the grid and margins used while searching."""

    population: int = 32
    scouts: int = 0  # random members scored with the seeds beyond those that fill the population; the best start
    max_generations: int = 40
    stall_generations: int = 3  # stop after this many generations without improvement ...
    walking_stall_generations: int = 4  # ... or this many (if more) once it has improved on its initial members
    detour_generations: int = 20  # the same two with keep-out zones in the way (a detour to find)
    detour_stall_generations: int = 5
    search_steps: int = 32  # grid intervals per individual on which the search checks states
    search_margin: float = 0.997  # bounds are tightened by this factor while searching, so the fine plan holds
    speed_margin: float = 0.998  # speed bounds are tightened by this factor (resampling barely changes speeds)
    rate_margin: float = 0.98  # the thrust axis' turn rate is held below this * body-rate limit (the fine check
    # measures max(|p|, |q|) from the held attitudes: at 0.95-1.0 it peaked at 0.92-0.96 of the limit, spin included)
    ramp_s: float = 0.2  # rise time of a thrust pulse; keeps the tilt rate well inside the body-rate limit
    polish_rounds: int = 2  # batched compass-search rounds (two step sizes each) on the best after the GA/PSO
    ga: GAParams = field(
        default_factory=lambda: GAParams(selection_pressure=4.0, crossover_extension=0.3, mutation_scale=0.2)
    )
    pso: PSOParams = field(default_factory=PSOParams)


@dataclass(frozen=True)
class StepwiseConfig:
    """The paper's per-time-step search (Algorithms 1-2)."""

    population: int = 20  # the paper's "search length"
    iterations: int = 5  # the paper's "repeat length" (M-PSO) / generations per time step (M-GA)
    max_duration_s: float = 120.0  # give up (infeasible) if the ground is not reached by then
    ga: GAParams = field(default_factory=GAParams)
    pso: PSOParams = field(default_factory=PSOParams)


@dataclass(frozen=True)
class PlannerTuning:
    """Everything that tunes the planner; the defaults are what the benchmark measures."""

    sample_period_s: float = 0.05
    thrust_margin: float = 0.95  # u_max is this fraction of the envelope's thrust: headroom for the attitude loop
    touchdown_fraction: float = 0.8  # aim the touchdown speed at this fraction of the profile's limit
    position_tolerance_m: float = 1.0
    touchdown_tilt_rad: float = 0.1  # "near-level" at touchdown
    active_fraction: float = 0.98  # a bound reached within 2 % is reported as active
    horizon: HorizonConfig = field(default_factory=HorizonConfig)
    stepwise: StepwiseConfig = field(default_factory=StepwiseConfig)
