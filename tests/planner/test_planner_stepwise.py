"""The paper's stepwise algorithms: bang-bang thrust, the paper's parameters, an honest report."""

from __future__ import annotations

import numpy as np
import pytest

from companion.planner import PlannerTuning, PlanRequest, plan_landing
from companion.profile import Vehicle


@pytest.mark.parametrize("algorithm", ["mga", "mpso"])
@pytest.mark.parametrize("cost", ["min-time", "min-distance"])
def test_stepwise_reaches_the_ground_with_bang_bang_thrust(s500: Vehicle, algorithm: str, cost: str) -> None:
    req = PlanRequest(
        start_m=(15.0, 10.0, 6.0), target_m=(0.0, 0.0, 0.0), strategy="stepwise", algorithm=algorithm, cost=cost
    )
    plan = plan_landing(s500, req)
    tr = plan.trajectory
    assert tr.position_m[-1, 2] <= 0.0 < tr.position_m[-2, 2]  # ends on the first sample at the ground
    thrusts = set(np.round(tr.thrust_n, 9))
    assert len(thrusts) <= 2  # eq. (29): u_min or u_max only
    assert plan.stats.evaluations > 0 and plan.stats.generations > 0
    tilt = PlannerTuning()
    assert tilt.stepwise.ga.selection_pressure == 0.1 and tilt.stepwise.pso.inertia == 1.45
    if not plan.feasible:
        assert plan.report.violations


def test_stepwise_is_the_hard_landing_baseline(s500: Vehicle) -> None:
    plan = plan_landing(s500, PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0), strategy="stepwise"))
    assert not plan.feasible
    assert any(v.startswith("touchdown_speed") for v in plan.report.violations)
