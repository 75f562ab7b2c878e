"""The horizon encoding optimized by PyGAD and pyswarms instead of the planner's M-GA / M-PSO.

Same objective (the planner's own evaluator: batched rollouts, penalized cost, best feasible member kept),
same initial population (the planner's seeds and uniform random members), same evaluation budget; the result
goes through the planner's fine resample and feasibility check. Library settings are their documented
defaults, with the box bounds of the encoding.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from companion.envelope import compute_envelope
from companion.planner import PlannerTuning, PlanRequest, horizon
from companion.planner.constraints import PlanBounds, check_trajectory
from companion.planner.problem import Problem
from companion.profile import Vehicle


@dataclass(frozen=True)
class LibraryResult:
    feasible: bool
    landing_time_s: float
    touchdown_speed_mps: float
    planning_time_s: float
    evaluations: int


def _setup(
    vehicle: Vehicle, request: PlanRequest, tuning: PlannerTuning
) -> tuple[Problem, horizon.Encoding, horizon.Evaluator]:
    env = compute_envelope(vehicle, request.motor_limits, request.yaw_mode)
    problem = Problem(vehicle, request, tuning, env, PlanBounds.for_problem(vehicle, env, request, tuning))
    enc, evaluate = horizon.prepare(problem)
    return problem, enc, evaluate


def _initial(enc: horizon.Encoding, size: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.uniform(enc.lo, enc.hi, size=(size, enc.lo.shape[0]))
    rows = enc.seeds[:size]
    x[: rows.shape[0]] = rows
    return x


def _finish(problem: Problem, enc: horizon.Encoding, ev: horizon.Evaluator, elapsed: float) -> LibraryResult:
    if ev.best_x is None:
        return LibraryResult(False, math.nan, math.nan, elapsed, ev.evaluations)
    traj = horizon.finalize(problem, enc, ev.best_x)
    ok = check_trajectory(problem.bounds, traj, 1.0).feasible
    return LibraryResult(ok, float(traj.t_s[-1]), float(np.linalg.norm(traj.velocity_mps[-1])), elapsed, ev.evaluations)


def run_pygad(
    vehicle: Vehicle, request: PlanRequest, tuning: PlannerTuning, budget: int, population: int
) -> LibraryResult:
    import pygad

    problem, enc, ev = _setup(vehicle, request, tuning)

    def fitness(_ga: object, solutions: np.ndarray, _idx: object) -> list[float]:
        return list(-ev(np.atleast_2d(np.asarray(solutions, dtype=np.float64))))

    def on_generation(_ga: object) -> str | None:
        return "stop" if ev.evaluations + population > budget else None

    start = time.perf_counter()
    ga = pygad.GA(
        num_generations=budget // population,
        num_parents_mating=population // 2,
        fitness_func=fitness,
        fitness_batch_size=population,
        initial_population=_initial(enc, population, request.seed),
        gene_space=[{"low": float(lo), "high": float(hi)} for lo, hi in zip(enc.lo, enc.hi, strict=True)],
        on_generation=on_generation,
        random_seed=request.seed,
        suppress_warnings=True,
    )
    ga.run()
    return _finish(problem, enc, ev, time.perf_counter() - start)


def run_pyswarms(
    vehicle: Vehicle, request: PlanRequest, tuning: PlannerTuning, budget: int, population: int
) -> LibraryResult:
    import logging

    import pyswarms

    logging.getLogger("pyswarms").setLevel(logging.ERROR)
    problem, enc, ev = _setup(vehicle, request, tuning)
    # pyswarms' bound handler divides by each range: the genes switched off (a range of zero) stay out of its box
    free = enc.hi > enc.lo
    fixed = np.broadcast_to(enc.lo, (population, enc.lo.shape[0]))

    def objective(x: np.ndarray) -> np.ndarray:
        full = fixed.copy()
        full[:, free] = x
        return ev(full)

    np.random.seed(request.seed)  # noqa: NPY002 - pyswarms draws from numpy's global generator
    start = time.perf_counter()
    opt = pyswarms.single.GlobalBestPSO(
        n_particles=population,
        dimensions=int(np.count_nonzero(free)),
        options={"c1": 0.5, "c2": 0.3, "w": 0.9},
        bounds=(enc.lo[free], enc.hi[free]),
        init_pos=_initial(enc, population, request.seed)[:, free],
    )
    opt.optimize(objective, iters=max(1, budget // population), verbose=False)
    return _finish(problem, enc, ev, time.perf_counter() - start)
