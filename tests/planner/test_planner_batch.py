"""The horizon search's batched evaluation: a population scores as its members one by one, and every flight ends
where the terminal conditions say."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.envelope import compute_envelope
from companion.planner import PlannerTuning, PlanRequest, horizon
from companion.planner.constraints import PlanBounds
from companion.planner.problem import Problem
from companion.planner.zones import CylinderZone
from companion.profile import Vehicle

HEADLINE = PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0))
CASES = {
    "healthy": HEADLINE,
    "m2 0.6": dataclasses.replace(HEADLINE, motor_limits=(1.0, 0.6, 1.0, 1.0)),
    "moving start, steep": PlanRequest(
        start_m=(20.0, -10.0, 35.0), target_m=(3.0, 2.0, 0.0), start_velocity_mps=(2.0, -1.0, 0.5),
        motor_limits=(1.0, 1.0, 0.7, 1.0),
    ),
    "building": dataclasses.replace(HEADLINE, keep_out=(CylinderZone("b", (50.0, 50.0), 10.0, 0.0, 40.0),)),
    "min-distance": dataclasses.replace(HEADLINE, cost="min-distance"),
    # the thrust cannot hold level flight at the tilt bound: the sink genes (and the flare ending early) searched
    "thrust-limited": dataclasses.replace(HEADLINE, motor_limits=(1.0, 0.55, 1.0, 1.0)),
}


def _problem(vehicle: Vehicle, request: PlanRequest) -> Problem:
    tuning = PlannerTuning()
    envelope = compute_envelope(vehicle, request.motor_limits, request.yaw_mode)
    bounds = PlanBounds.for_problem(vehicle, envelope, request, tuning)
    return Problem(vehicle=vehicle, request=request, tuning=tuning, envelope=envelope, bounds=bounds)


def _population(enc: horizon.Encoding, extra: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.concatenate([enc.seeds, rng.uniform(enc.lo, enc.hi, size=(extra, enc.lo.shape[0]))])


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_population_scores_as_its_members_one_by_one(s500: Vehicle, case: str) -> None:
    problem = _problem(s500, CASES[case])
    enc, evaluate = horizon.prepare(problem)
    genes = _population(enc, 12, 1)
    flight = horizon.fly(problem, enc, genes, evaluate.n_grid, evaluate.n_zone)
    cost, pen = horizon.score(problem, flight, evaluate.bounds)
    assert np.any(pen > 0.0) and (case == "building" or np.any(pen == 0.0))  # the seeds go around no zone
    for i in range(genes.shape[0]):
        one = horizon.fly(problem, enc, genes[i : i + 1], evaluate.n_grid, evaluate.n_zone)
        cost_i, pen_i = horizon.score(problem, one, evaluate.bounds)
        np.testing.assert_allclose(cost_i[0], cost[i], rtol=1e-9)
        np.testing.assert_allclose(pen_i[0], pen[i], rtol=1e-7, atol=1e-9)
        for name in ("force_n", "turn_rate_radps", "position_m", "velocity_mps", "zone_position_m"):
            batch, alone = getattr(flight, name), getattr(one, name)
            if batch is None:
                assert alone is None
                continue
            np.testing.assert_allclose(alone[0], batch[i], rtol=1e-9, atol=1e-7, err_msg=name)


@pytest.mark.parametrize("case", sorted(CASES))
def test_every_flight_ends_at_the_target_at_touchdown_velocity_and_matches_its_resample(
    s500: Vehicle, case: str
) -> None:
    problem = _problem(s500, CASES[case])
    enc, evaluate = horizon.prepare(problem)
    genes = _population(enc, 12, 2)
    flight = horizon.fly(problem, enc, genes, evaluate.n_grid, evaluate.n_zone)
    target = np.broadcast_to(problem.target, (genes.shape[0], 3))
    np.testing.assert_allclose(flight.position_m[:, -1], target, atol=1e-6)
    touchdown = np.broadcast_to(problem.touchdown_velocity_mps, (genes.shape[0], 3))
    np.testing.assert_allclose(flight.velocity_mps[:, -1], touchdown, atol=1e-6)
    # the plan flown from the best seed, resampled at the sample period, follows the searched flight (its final
    # time is rounded up to a whole sample, so positions at the same fraction of the flight differ a little)
    x = enc.seeds[0]
    traj = horizon.finalize(problem, enc, x, horizon.samples(problem, enc, x[None])[1][0])
    fraction = np.linspace(0.0, 1.0, evaluate.n_grid + 1)
    resampled = np.stack([np.interp(fraction, traj.t_s / traj.t_s[-1], traj.position_m[:, j]) for j in range(3)], -1)
    assert np.max(np.abs(resampled - flight.position_m[0])) < 1.0


def test_the_across_knot_is_searched_only_with_an_across_speed_to_take_off(s500: Vehicle) -> None:
    # at rest (no zone) the across pulses' solved levels are zero whatever their widths: the knot is not searched
    problem = _problem(s500, HEADLINE)
    enc, evaluate = horizon.prepare(problem)
    assert enc.lo[horizon._ACROSS] == enc.hi[horizon._ACROSS]
    genes = np.repeat(enc.seeds[:1], 2, axis=0)
    genes[1, horizon._ACROSS] = 0.3
    a, b = (horizon.fly(problem, enc, genes[i : i + 1], evaluate.n_grid) for i in range(2))
    np.testing.assert_allclose(a.position_m, b.position_m, atol=1e-9)
    np.testing.assert_allclose(a.velocity_mps, b.velocity_mps, atol=1e-9)
    # the force is sampled at other times (the pulses' corners), the cost and the penalty are the same
    (cost_a, pen_a), (cost_b, pen_b) = (horizon.score(problem, f, evaluate.bounds) for f in (a, b))
    np.testing.assert_allclose([cost_a, pen_a], [cost_b, pen_b], rtol=1e-9)
    moving = horizon.prepare(_problem(s500, CASES["moving start, steep"]))[0]
    assert moving.lo[horizon._ACROSS] < moving.hi[horizon._ACROSS]


def test_sinking_is_searched_only_for_a_thrust_limited_vehicle(s500: Vehicle) -> None:
    sink = [horizon._EARLY, horizon._CLIMB, horizon._LIFT]
    for case, limited in (("m2 0.6", False), ("thrust-limited", True)):
        enc = horizon.prepare(_problem(s500, CASES[case]))[0]
        assert bool(np.all(enc.lo[sink] < 0.0)) is limited, case
        assert bool(np.any(enc.seeds[:, sink] < 0.0)) is limited, case
