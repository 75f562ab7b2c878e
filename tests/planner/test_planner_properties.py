"""Every returned feasible plan keeps every constraint, across random starts, targets and motor limits."""

from __future__ import annotations

from collections.abc import Callable

from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from companion.planner import PlanRequest, plan_landing
from companion.profile import Vehicle

coords = st.floats(-150.0, 150.0, allow_nan=False)
ground = st.floats(-5.0, 5.0, allow_nan=False)


@st.composite
def requests(draw: st.DrawFn) -> PlanRequest:
    z0 = draw(ground)
    limits = [1.0, 1.0, 1.0, 1.0]
    if draw(st.booleans()):
        limits[draw(st.integers(0, 3))] = draw(st.floats(0.55, 1.0))
    return PlanRequest(
        start_m=(draw(coords), draw(coords), z0 + draw(st.floats(1.0, 60.0))),
        target_m=(draw(st.floats(-20.0, 20.0)), draw(st.floats(-20.0, 20.0)), z0),
        start_velocity_mps=(draw(st.floats(-6.0, 6.0)), draw(st.floats(-6.0, 6.0)), draw(st.floats(-2.5, 1.0))),
        cost=draw(st.sampled_from(["min-time", "min-distance"])),
        algorithm=draw(st.sampled_from(["mga", "mpso"])),
        motor_limits=(limits[0], limits[1], limits[2], limits[3]),
        yaw_mode=draw(st.sampled_from(["relaxed", "held"])),
        seed=draw(st.integers(0, 2**31)),
    )


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(request_=requests(), use_x500=st.booleans())
def test_feasible_plans_keep_every_constraint(
    s500: Vehicle, x500: Vehicle, request_: PlanRequest, use_x500: bool, check_constraints: Callable[..., list[str]]
) -> None:
    vehicle = x500 if use_x500 else s500
    plan = plan_landing(vehicle, request_)
    event("feasible" if plan.feasible else plan.report.violations[0].split(":")[0])
    if plan.feasible:
        assert check_constraints(plan, vehicle) == []
        assert plan.report.violations == ()
    else:
        assert plan.report.violations  # never a silent bad plan


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(request_=requests())
def test_stepwise_reports_what_it_breaks(
    s500: Vehicle, request_: PlanRequest, check_constraints: Callable[..., list[str]]
) -> None:
    short = PlanRequest(
        start_m=(request_.start_m[0] / 10, request_.start_m[1] / 10, request_.target_m[2] + 4.0),
        target_m=request_.target_m,
        strategy="stepwise",
        algorithm=request_.algorithm,
        cost=request_.cost,
        seed=request_.seed,
    )
    plan = plan_landing(s500, short)
    broken = check_constraints(plan, s500)
    names = {v.split(":")[0] for v in plan.report.violations}
    assert set(broken) <= names
    assert plan.feasible == (not broken and not plan.report.violations)
