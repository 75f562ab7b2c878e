"""Strategy ``stepwise``: the paper's Algorithms 1 (M-PSO) and 2 (M-GA), the reproduction baseline.

At every time step the optimizer picks the Euler angles for the next step from a population (the paper's
"search length"), seeded with the previous step's best ("initialize optimization with the global best"); the
thrust is bang-bang (eq. 29) and the candidate's cost is eq. (23) or eq. (25) at the state it reaches. The path
is feed-forward: nothing plans the braking, so the paper's hard touchdown is expected and reported. Choices
where the paper is silent are documented in ``docs/planner.md``.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import numpy.typing as npt

from companion.model import translational_acceleration
from companion.planner import costs
from companion.planner.constraints import measure, penalty
from companion.planner.optimizers import make_optimizer
from companion.planner.problem import Deadline, Problem, Progress, SearchResult
from companion.planner.trajectory import body_rates_between, build
from companion.planner.zoh import decay_rates, rollout

FloatArray = npt.NDArray[np.float64]

log = logging.getLogger(__name__)

_INFEASIBLE = 1e6  # a candidate that breaks a constraint ranks behind every one that keeps them all


def bang_bang_thrust(problem: Problem, z_m: float, vz_mps: float) -> float:
    """Eq. (29), ``u_z = sign(K p)`` mapped onto [u_min, u_max] and applied as the constraint of step 5.

    The paper does not give ``K``; here ``K p = (z - z_d) + tau (vz + v_td)``: full thrust when the vehicle is
    below the line that descends at the descent limit from the start height and reaches the ground at the
    touchdown speed, idle above it (a sliding-mode descent).
    """
    b = problem.bounds
    v_td = -float(problem.touchdown_velocity_mps[2])
    height0 = max(problem.request.start_m[2] - b.floor_z_m, 1e-3)
    tau = height0 / max(b.descent_speed_max_mps - v_td, 1e-3)
    s = (z_m - b.floor_z_m) + tau * (vz_mps + v_td)
    return b.thrust_max_n if s < 0.0 else b.thrust_min_n


def _euler_box(problem: Problem) -> tuple[FloatArray, FloatArray]:
    tilt = problem.bounds.tilt_max_rad
    yaw0 = problem.request.start_yaw_rad
    yaw_span = 0.0 if problem.request.yaw_mode == "held" else math.pi
    return np.array([-tilt, -tilt, yaw0 - yaw_span]), np.array([tilt, tilt, yaw0 + yaw_span])


def _candidate_cost(
    problem: Problem, p: FloatArray, v: FloatArray, prev: FloatArray, thrust: float, cand: FloatArray
) -> FloatArray:
    """Eq. (23) or (25) at the state each candidate attitude (P, 3) reaches in one step, constraints applied."""
    n = cand.shape[0]
    dt = problem.tuning.sample_period_s
    u = translational_acceleration(np.zeros((n, 3)), cand, np.full(n, thrust), problem.vehicle)
    pos, vel = rollout(
        np.broadcast_to(p, (n, 3)), np.broadcast_to(v, (n, 3)), u[:, None], np.full(n, dt), decay_rates(problem.vehicle)
    )
    rates = body_rates_between(np.broadcast_to(prev, cand.shape).copy(), cand, dt)
    tilt = np.arccos(np.clip(np.cos(cand[:, 0]) * np.cos(cand[:, 1]), -1.0, 1.0))
    pen = penalty(
        measure(
            problem.bounds,
            thrust_n=np.full((n, 1), thrust),
            tilt_rad=tilt[:, None],
            body_rate_radps=np.max(np.abs(rates[:, :2]), axis=-1, keepdims=True),
            yaw_rate_radps=np.abs(rates[:, 2:3]),
            position_m=pos,
            velocity_mps=vel,
            terminal=False,
        )
    )
    if problem.request.cost == "min-time":
        cost = costs.time_to_target(pos[:, -1], vel[:, -1], problem.target)
    else:
        cost = costs.distance_to_target(pos[:, -1], problem.target)
    return np.asarray(cost + _INFEASIBLE * pen, dtype=np.float64)


def search(problem: Problem, deadline: Deadline, rng: np.random.Generator, progress: Progress | None) -> SearchResult:
    cfg = problem.tuning.stepwise
    dt = problem.tuning.sample_period_s
    lo, hi = _euler_box(problem)
    decay = decay_rates(problem.vehicle)
    p, v = problem.p0, problem.v0
    euler = np.array([0.0, 0.0, problem.request.start_yaw_rad])
    height0 = max(float(p[2]) - problem.bounds.floor_z_m, 1e-9)
    eulers: list[FloatArray] = []
    thrusts: list[float] = []
    evaluations = generations = 0
    notes: tuple[str, ...] = ()
    stopped = False
    max_steps = math.ceil(cfg.max_duration_s / dt)
    for _ in range(max_steps):
        thrust = bang_bang_thrust(problem, float(p[2]), float(v[2]))
        prev = euler

        opt = make_optimizer(problem.request.algorithm, lo, hi, cfg.population, cfg.ga, cfg.pso, rng, prev)
        for _ in range(cfg.iterations + 1):
            opt.tell(_candidate_cost(problem, p, v, prev, thrust, opt.ask()))
        evaluations += opt.evaluations
        generations += opt.generations
        euler = opt.best_x.copy()
        u = translational_acceleration(np.zeros(3), euler, np.asarray(thrust), problem.vehicle)
        pos, vel = rollout(p, v, u[None], np.asarray(dt), decay)
        p, v = pos[-1], vel[-1]
        eulers.append(euler)
        thrusts.append(thrust)
        if progress is not None:
            progress(min(1.0, max(0.0, 1.0 - (float(p[2]) - problem.bounds.floor_z_m) / height0)))
        if p[2] <= problem.bounds.floor_z_m:
            break
        if deadline.expired():
            stopped = True
            notes = (f"deadline: stopped at t={len(thrusts) * dt:.2f} s before reaching the ground",)
            break
    else:
        notes = (f"ground: not reached within {cfg.max_duration_s:g} s",)
    search_time = deadline.elapsed_s()
    trajectory = build(problem.vehicle, problem.request, np.array(eulers), np.array(thrusts), dt)
    return SearchResult(
        trajectory=trajectory,
        evaluations=evaluations,
        generations=generations,
        search_time_s=search_time,
        stopped_by_deadline=stopped,
        notes=notes,
    )
