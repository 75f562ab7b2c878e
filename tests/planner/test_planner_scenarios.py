"""Typical emergencies are planned feasibly, close to the product's targets."""

from __future__ import annotations

import dataclasses
import statistics
from collections.abc import Callable

import pytest

from companion.planner import PlanRequest, plan_landing
from companion.profile import Vehicle

SCENARIOS = [
    PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0)),
    PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0), motor_limits=(1.0, 0.8, 1.0, 1.0)),
    PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0), motor_limits=(1.0, 0.6, 1.0, 1.0)),
    PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0), algorithm="mpso", cost="min-distance"),
    PlanRequest(start_m=(0.0, 0.0, 100.0), target_m=(0.0, 0.0, 0.0)),  # straight down, descent-limited
    PlanRequest(start_m=(2.0, 0.0, 1.0), target_m=(0.0, 0.0, 0.0)),  # a short hop
    PlanRequest(start_m=(50.0, 0.0, 20.0), target_m=(0.0, 0.0, 0.0), start_velocity_mps=(0.0, 10.0, -2.0)),
    PlanRequest(start_m=(5.0, 5.0, 20.0), target_m=(0.0, 0.0, 0.0), start_velocity_mps=(11.0, -5.0, -2.9)),
    PlanRequest(start_m=(-60.0, 20.0, 30.0), target_m=(10.0, -5.0, 3.0), yaw_mode="held"),
]


@pytest.mark.parametrize("request_", SCENARIOS)
@pytest.mark.parametrize("profile", ["s500", "x500"])
def test_typical_scenarios_are_feasible(
    request: pytest.FixtureRequest, profile: str, request_: PlanRequest, check_constraints: Callable[..., list[str]]
) -> None:
    vehicle: Vehicle = request.getfixturevalue(profile)
    plan = plan_landing(vehicle, request_)
    assert plan.feasible, plan.report.violations
    assert check_constraints(plan, vehicle) == []
    assert plan.touchdown_speed_mps is not None and plan.touchdown_speed_mps <= vehicle.limits.touchdown_speed_mps
    assert plan.final_error_m <= 1.0


def test_headline_lands_in_about_fourteen_seconds(s500: Vehicle) -> None:
    # The direct optimal-control optimum of the same model and constraints is 13.03 s (benchmarks/planner.py).
    plan = plan_landing(s500, PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0), seed=1))
    assert plan.landing_time_s is not None and plan.landing_time_s <= 1.10 * 13.03


# Two cases of the development sets (benchmarks/planner.py's generator, seeds 33 and 31; never the held-out ones):
# the direct optimum of the same model and constraints (CasADi/IPOPT), and a bound on the median landing time of
# seeds 0-2 that the seeds before it missed (12.20 and 9.20 s).
SEEDED = {
    # x500, horizontal leg clearly the longer: the seeds' drop used to fall inside the full-tilt speed-up
    "drop after the speed-up": (
        "x500",
        PlanRequest(start_m=(139.9, 8.5, 22.2), target_m=(17.7, 5.4, 0.0), motor_limits=(1.0, 1.0, 0.99, 1.0)),
        11.54, 12.05,
    ),
    # S500, critical descent: the speed-up shares the drop, braking the flare
    "critical descent": (
        "s500",
        PlanRequest(start_m=(-49.2, -49.7, 20.7), target_m=(5.9, 13.4, 0.0), motor_limits=(1.0, 1.0, 0.79, 1.0)),
        8.65, 9.10,
    ),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(SEEDED))
def test_seeded_searches_land_nearer_the_optimum(request: pytest.FixtureRequest, case: str) -> None:
    profile, landing, optimum_s, bound_s = SEEDED[case]
    vehicle: Vehicle = request.getfixturevalue(profile)
    times = []
    for seed in range(3):
        plan = plan_landing(vehicle, dataclasses.replace(landing, seed=seed))
        assert plan.feasible, plan.report.violations
        assert plan.landing_time_s is not None and plan.landing_time_s >= optimum_s
        times.append(plan.landing_time_s)
    assert statistics.median(times) <= bound_s
