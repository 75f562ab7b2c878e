"""Physics that admits no landing is reported as infeasible, with the reason; bad input is rejected."""

from __future__ import annotations

import dataclasses

import pytest

from companion.errors import InputError
from companion.planner import PlanRequest, plan_landing
from companion.profile import Vehicle

HEADLINE = PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0))


@pytest.mark.parametrize(
    ("limits", "yaw"),
    [((0.6, 0.6, 0.6, 0.6), "relaxed"), ((1.0, 0.6, 1.0, 1.0), "held"), ((1.0, 0.0, 1.0, 1.0), "relaxed")],
)
def test_motors_that_cannot_hover(s500: Vehicle, limits: tuple[float, float, float, float], yaw: str) -> None:
    plan = plan_landing(s500, dataclasses.replace(HEADLINE, motor_limits=limits, yaw_mode=yaw))
    assert not plan.feasible
    assert plan.report.violations[0].startswith("hover:")
    assert plan.landing_time_s is None and plan.touchdown_speed_mps is None


def test_thrust_margin_leaves_no_hover(s500: Vehicle) -> None:
    # Held yaw with one motor at 0.73 hovers on paper (17.05 N > 16.68 N) but not inside the 95 % margin.
    plan = plan_landing(s500, dataclasses.replace(HEADLINE, motor_limits=(1.0, 0.73, 1.0, 1.0), yaw_mode="held"))
    assert not plan.feasible and "hover" in plan.report.violations[0]


@pytest.mark.parametrize(
    "change",
    [
        {"start_m": (0.0, 0.0, -1.0)},
        {"start_m": (float("nan"), 0.0, 1.0)},
        {"motor_limits": (1.0, 1.2, 1.0, 1.0)},
        {"cost": "fastest"},
        {"deadline_s": 0.0},
        {"yaw_mode": "spin"},
    ],
)
def test_bad_requests_raise_input_error(s500: Vehicle, change: dict[str, object]) -> None:
    with pytest.raises(InputError):
        plan_landing(s500, dataclasses.replace(HEADLINE, **change))
