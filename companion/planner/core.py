"""``plan_landing``: the planner's one entry point, pure and synchronous (the service runs it in a worker thread)."""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from companion.envelope import compute_envelope
from companion.planner import costs, horizon, stepwise
from companion.planner.constraints import PlanBounds, check_trajectory
from companion.planner.plan import Feasibility, Plan, PlanStats, Trajectory
from companion.planner.problem import Clock, Deadline, Problem, Progress
from companion.planner.request import PlannerTuning, PlanRequest
from companion.planner.zones import clearance_m
from companion.profile import Vehicle

log = logging.getLogger(__name__)

DEFAULT_TUNING = PlannerTuning()


def plan_cost(request: PlanRequest, traj: Trajectory) -> float:
    """Min-time: the landing time (eq. 24); min-distance: eq. (23)'s integral. NaN without a descent."""
    if traj.n_samples < 2:
        return math.nan
    if request.cost == "min-time":
        return float(traj.t_s[-1])
    dt = float(traj.t_s[1] - traj.t_s[0])
    return float(costs.distance_integral(traj.position_m, np.asarray(request.target_m), np.asarray(dt)))


def _start_only(request: PlanRequest) -> Trajectory:
    one = np.zeros((1, 3))
    return Trajectory(
        t_s=np.zeros(1),
        position_m=np.asarray([request.start_m], dtype=np.float64),
        velocity_mps=np.asarray([request.start_velocity_mps], dtype=np.float64),
        euler_rad=np.array([[0.0, 0.0, request.start_yaw_rad]]),
        body_rates_radps=one,
        thrust_n=np.zeros(1),
        rotor_rpm=np.zeros((1, 4)),
    )


def _unreachable_target(request: PlanRequest) -> str | None:
    """Why no plan can end at the target: it lies inside a zone or within its margin (None: it does not)."""
    target = np.asarray(request.target_m, dtype=np.float64)
    for zone in request.keep_out:
        clear = float(clearance_m(zone, target))
        if clear < zone.margin_m:
            return (
                f"keep_out({zone.name}): the target {list(request.target_m)} is {clear:.3g} m from the zone, "
                f"it needs {zone.margin_m:g} m; choose another landing site"
            )
    return None


def _no_plan(request: PlanRequest, vehicle: Vehicle, why: str, deadline: Deadline) -> Plan:
    log.info("no plan: %s", why)
    return Plan(
        request=request,
        profile=vehicle.name,
        trajectory=_start_only(request),
        cost=math.nan,
        report=Feasibility(violations=(why,), active=()),
        stats=PlanStats(evaluations=0, generations=0, planning_time_s=deadline.elapsed_s(), stopped_by_deadline=False),
    )


def plan_landing(
    vehicle: Vehicle,
    request: PlanRequest,
    tuning: PlannerTuning = DEFAULT_TUNING,
    *,
    clock: Clock = time.perf_counter,
    progress: Progress | None = None,
) -> Plan:
    """Plan an emergency landing; never raises for physics, only for bad input (:class:`InputError`).

    The result is feasible, or says why not in ``plan.report.violations``: the motors cannot hover, the target is
    inside a keep-out zone, or no plan met every constraint before the deadline (then the best attempt is
    returned, clearly marked).
    ``clock`` times the deadline and ``planning_time_s``; ``progress`` receives fractions in [0, 1].
    """
    request.validate()
    deadline = Deadline.starting_now(clock, request.deadline_s)
    envelope = compute_envelope(vehicle, request.motor_limits, request.yaw_mode)
    bounds = PlanBounds.for_problem(vehicle, envelope, request, tuning)
    if bounds.thrust_max_n <= envelope.weight_n:
        why = (
            f"hover: usable thrust {bounds.thrust_max_n:.4g} N ({tuning.thrust_margin:.0%} of the envelope's "
            f"{envelope.max_thrust_n:.4g} N) <= weight {envelope.weight_n:.4g} N with motor limits "
            f"{list(request.motor_limits)} and yaw {request.yaw_mode}"
        )
        return _no_plan(request, vehicle, why, deadline)
    blocked = _unreachable_target(request)
    if blocked is not None:
        return _no_plan(request, vehicle, blocked, deadline)
    problem = Problem(vehicle=vehicle, request=request, tuning=tuning, envelope=envelope, bounds=bounds)
    rng = np.random.default_rng(request.seed)
    strategy = horizon.search if request.strategy == "horizon" else stepwise.search
    result = strategy(problem, deadline, rng, progress)
    report = check_trajectory(bounds, result.trajectory, tuning.active_fraction)
    notes = result.notes
    said = any(n.startswith("deadline") for n in notes)
    if result.stopped_by_deadline and not said and (notes or not report.feasible):
        notes = (*notes, f"deadline: no feasible plan within {request.deadline_s:g} s")
    report = Feasibility(violations=(*notes, *report.violations), active=report.active)
    plan = Plan(
        request=request,
        profile=vehicle.name,
        trajectory=result.trajectory,
        cost=plan_cost(request, result.trajectory),
        report=report,
        stats=PlanStats(
            evaluations=result.evaluations,
            generations=result.generations,
            planning_time_s=result.search_time_s,
            stopped_by_deadline=result.stopped_by_deadline,
        ),
    )
    log.info(
        "plan %s/%s/%s: feasible=%s landing %.2f s, %d evaluations in %.3f s",
        request.strategy,
        request.algorithm,
        request.cost,
        plan.feasible,
        plan.landing_time_s or math.nan,
        result.evaluations,
        result.search_time_s,
    )
    return plan
