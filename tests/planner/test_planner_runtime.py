"""Seeds reproduce plans exactly; the deadline is honoured on an injected clock (anytime behaviour)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.planner import HorizonConfig, Plan, PlannerTuning, PlanRequest, plan_landing
from companion.profile import Vehicle

HEADLINE = PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0), seed=7)


class FakeClock:
    """Advances by ``step`` seconds every time it is read."""

    def __init__(self, step: float) -> None:
        self.now, self.step, self.reads = 0.0, step, 0

    def __call__(self) -> float:
        self.now += self.step
        self.reads += 1
        return self.now


def _same(a: Plan, b: Plan) -> None:
    for field in dataclasses.fields(a.trajectory):
        np.testing.assert_array_equal(getattr(a.trajectory, field.name), getattr(b.trajectory, field.name))
    assert a.cost == b.cost and a.stats.evaluations == b.stats.evaluations


@pytest.mark.parametrize("strategy", ["horizon", "stepwise"])
@pytest.mark.parametrize("algorithm", ["mga", "mpso"])
def test_a_seed_reproduces_the_plan_exactly(s500: Vehicle, strategy: str, algorithm: str) -> None:
    start = (100.0, 100.0, 20.0) if strategy == "horizon" else (8.0, 6.0, 4.0)
    req = dataclasses.replace(HEADLINE, start_m=start, strategy=strategy, algorithm=algorithm)
    _same(plan_landing(s500, req), plan_landing(s500, req))


def test_different_seeds_search_differently(s500: Vehicle) -> None:
    # with a weak motor: healthy, an analytic seed is already the best and the search stops on it whatever the seed
    weak = dataclasses.replace(HEADLINE, motor_limits=(1.0, 0.6, 1.0, 1.0))
    a = plan_landing(s500, weak)
    b = plan_landing(s500, dataclasses.replace(weak, seed=8))
    assert a.stats.evaluations != b.stats.evaluations or not np.array_equal(
        a.trajectory.thrust_n, b.trajectory.thrust_n
    )


@pytest.mark.parametrize("algorithm", ["mga", "mpso"])
def test_deadline_stops_the_search_and_returns_the_best_feasible_so_far(s500: Vehicle, algorithm: str) -> None:
    # a search that would run its 20 generations without a deadline
    long = PlannerTuning(horizon=dataclasses.replace(HorizonConfig(), max_generations=20, stall_generations=20))
    free = plan_landing(s500, dataclasses.replace(HEADLINE, algorithm=algorithm), long, clock=FakeClock(0.001))
    clock = FakeClock(0.01)
    req = dataclasses.replace(HEADLINE, algorithm=algorithm, deadline_s=0.035)
    plan = plan_landing(s500, req, long, clock=clock)
    assert free.stats.generations == 20
    assert plan.stats.stopped_by_deadline
    assert plan.stats.generations <= 3  # one clock read per generation: the budget allowed three
    if plan.feasible:
        assert plan.report.violations == ()
    else:
        assert any(v.startswith("deadline") for v in plan.report.violations)


def test_an_expired_deadline_is_reported_not_hidden(s500: Vehicle) -> None:
    plan = plan_landing(s500, dataclasses.replace(HEADLINE, deadline_s=1e-9), clock=FakeClock(1.0))
    assert plan.stats.stopped_by_deadline
    assert plan.feasible or any(v.startswith("deadline") for v in plan.report.violations)


def test_stepwise_deadline(s500: Vehicle) -> None:
    req = dataclasses.replace(HEADLINE, strategy="stepwise", deadline_s=5.0)
    plan = plan_landing(s500, req, clock=FakeClock(1.0))
    assert plan.stats.stopped_by_deadline and not plan.feasible
    assert any(v.startswith("deadline") for v in plan.report.violations)


def test_planning_time_is_measured_on_the_clock(s500: Vehicle) -> None:
    # Without a deadline the clock is read when planning starts and when the optimisation ends.
    plan = plan_landing(s500, HEADLINE, clock=FakeClock(0.5))
    assert plan.stats.planning_time_s == 0.5


def test_progress_is_reported_up_to_one(s500: Vehicle) -> None:
    seen: list[float] = []
    plan_landing(s500, HEADLINE, progress=seen.append)
    assert seen and seen[-1] == 1.0 and all(0.0 <= f <= 1.0 for f in seen)


@pytest.mark.parametrize("algorithm", ["mga", "mpso"])
def test_scouting_more_members_first_keeps_the_population(s500: Vehicle, algorithm: str) -> None:
    # more members scored before the search than the population holds: both optimizers start from the best 32
    tuning = PlannerTuning(horizon=dataclasses.replace(HorizonConfig(), scouts=40))
    plan = plan_landing(s500, dataclasses.replace(HEADLINE, algorithm=algorithm), tuning)
    assert plan.feasible, plan.report.violations


def test_the_polish_stops_at_the_deadline(s500: Vehicle) -> None:
    # no generations: scouting, then the compass search; the clock allows one of its four rounds
    tuning = PlannerTuning(horizon=dataclasses.replace(HorizonConfig(), max_generations=0))
    scouting = dataclasses.replace(tuning, horizon=dataclasses.replace(tuning.horizon, polish_rounds=0))
    scouted = plan_landing(s500, HEADLINE, scouting).stats.evaluations  # the seeds, or the population if more
    free = plan_landing(s500, HEADLINE, tuning, clock=FakeClock(0.01))
    plan = plan_landing(s500, dataclasses.replace(HEADLINE, deadline_s=0.025), tuning, clock=FakeClock(0.01))
    rounds = tuning.horizon.polish_rounds
    per_round = (free.stats.evaluations - scouted) // rounds
    assert scouted >= tuning.horizon.population and per_round > 0
    assert not free.stats.stopped_by_deadline and plan.stats.stopped_by_deadline
    assert plan.stats.evaluations == scouted + per_round
    assert plan.feasible or any(v.startswith("deadline") for v in plan.report.violations)


def test_a_search_that_improves_waits_longer_before_it_stalls(s500: Vehicle) -> None:
    patient = PlannerTuning(horizon=dataclasses.replace(HorizonConfig(), walking_stall_generations=10))
    hasty = PlannerTuning(horizon=dataclasses.replace(HorizonConfig(), walking_stall_generations=3))
    # healthy, an analytic seed is the best and nothing improves on it: the search stops after stall_generations
    assert plan_landing(s500, HEADLINE, patient).stats.generations == HorizonConfig().stall_generations
    weak = dataclasses.replace(HEADLINE, motor_limits=(1.0, 0.6, 1.0, 1.0))
    a, b = plan_landing(s500, weak, hasty), plan_landing(s500, weak, patient)
    assert a.stats.generations > HorizonConfig().stall_generations  # it improved
    assert b.stats.generations >= a.stats.generations + 7 and b.cost <= a.cost
