"""Typical emergencies are planned feasibly, close to the product's targets."""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Callable

import numpy as np
import pytest

from companion.envelope import compute_envelope
from companion.planner import PlannerTuning, PlanRequest, plan_landing
from companion.planner.constraints import PlanBounds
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


THRUST_LIMITED = PlanRequest(
    start_m=(-59.1, 125.1, 24.1), target_m=(11.2, -14.8, 0.0), motor_limits=(1.0, 1.0, 0.67, 1.0)
)

# Cases of the development sets (benchmarks/planner.py's generator, seeds 33, 31 and 32; never the held-out ones):
# the direct optimum of the same model and constraints (CasADi/IPOPT), and a bound on the median landing time of
# seeds 0-2 that the planner before each case's change missed (12.20, 9.20 and 15.30 s).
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
    # x500, motor 3 at 0.67: its thrust cannot hold level flight at the tilt bound; it sinks to reach it
    "thrust-limited sink": (
        "x500",
        THRUST_LIMITED,
        14.80, 15.20,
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


def test_thrust_limited_vehicle_speeds_up_at_the_tilt_bound_by_sinking(x500: Vehicle) -> None:
    # At the plan's thrust limit this vehicle holds level flight only up to acos(W / T) (33.5 deg, the bound is 35):
    # the plans before flew level at that tilt. Sinking while it speeds up, full thrust meets the bound.
    envelope = compute_envelope(x500, THRUST_LIMITED.motor_limits, THRUST_LIMITED.yaw_mode)
    bounds = PlanBounds.for_problem(x500, envelope, THRUST_LIMITED, PlannerTuning())
    level_tilt = math.acos(x500.mass_kg * x500.gravity_mps2 / bounds.thrust_max_n)
    assert level_tilt < bounds.tilt_max_rad - 0.02
    plan = plan_landing(x500, dataclasses.replace(THRUST_LIMITED, seed=0))
    assert plan.feasible, plan.report.violations
    tr = plan.trajectory
    speed_up = tr.t_s < 2.0  # the first seconds: speeding up towards the cruise speed
    tilted = speed_up & (tr.tilt_rad > level_tilt + 0.01)
    assert np.count_nonzero(tilted) >= 10
    assert np.all(tr.velocity_mps[tilted][:, 2] < 0.0)  # sinking meanwhile (z is up)
    assert np.max(tr.tilt_rad) <= bounds.tilt_max_rad + 1e-6

