"""One planning problem as the strategies see it, the deadline, and what a strategy hands back."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from companion.envelope import Envelope
from companion.planner.constraints import PlanBounds
from companion.planner.plan import Trajectory
from companion.planner.request import PlannerTuning, PlanRequest
from companion.profile import Vehicle

FloatArray = npt.NDArray[np.float64]
Clock = Callable[[], float]
Progress = Callable[[float], None]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Problem:
    vehicle: Vehicle
    request: PlanRequest
    tuning: PlannerTuning
    envelope: Envelope
    bounds: PlanBounds

    # Computed once per problem (the search reads them every generation), read-only since they are shared.
    @cached_property
    def p0(self) -> FloatArray:
        return _read_only(self.request.start_m)

    @cached_property
    def v0(self) -> FloatArray:
        return _read_only(self.request.start_velocity_mps)

    @cached_property
    def target(self) -> FloatArray:
        return _read_only(self.request.target_m)

    @cached_property
    def touchdown_velocity_mps(self) -> FloatArray:
        """What the plans aim for at touchdown: straight down, a fraction of the profile's limit."""
        vz = self.tuning.touchdown_fraction * self.bounds.touchdown_speed_max_mps
        return _read_only((0.0, 0.0, -vz))


def _read_only(values: tuple[float, ...]) -> FloatArray:
    out = np.array(values, dtype=np.float64)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class Deadline:
    """The optimisation's time budget on an injectable clock (``budget_s`` None: no deadline)."""

    clock: Clock
    start: float
    budget_s: float | None

    @classmethod
    def starting_now(cls, clock: Clock, budget_s: float | None) -> Deadline:
        return cls(clock, clock(), budget_s)

    def elapsed_s(self) -> float:
        return self.clock() - self.start

    def expired(self) -> bool:
        return self.budget_s is not None and self.elapsed_s() >= self.budget_s


@dataclass(frozen=True, eq=False)
class SearchResult:
    trajectory: Trajectory
    evaluations: int
    generations: int
    search_time_s: float
    stopped_by_deadline: bool
    notes: tuple[str, ...] = ()  # violations that the trajectory's constraints do not show
