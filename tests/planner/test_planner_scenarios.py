"""Typical emergencies are planned feasibly, close to the product's targets."""

from __future__ import annotations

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
