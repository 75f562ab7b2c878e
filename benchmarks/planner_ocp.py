"""The true optimum for the planner benchmark: a direct optimal-control solve (CasADi + IPOPT).

Same model as the planner (eqs. 1-4 with the thrust vector held over each interval, solved exactly, i.e.
multiple shooting with the exact zero-order-hold step) and the same hard constraints as the plan's feasibility
check: thrust in [u_min, u_max] of the envelope, tilt, thrust-axis turn rate <= body-rate limit, horizontal /
climb / descent speeds, z >= ground, and at touchdown: on the ground and horizontally within the position
tolerance of the target, speed <= the profile's touchdown speed, tilt <= the touchdown tilt. Free final time;
minimum time. (The tolerance is a horizontal one: a 3-D tolerance let the optimum "touch down" 1 m above the
ground at 0.5 m/s, 0.3 s sooner on a steep descent, which is no landing.) A start at rest is a hover: the thrust
axis starts level and its first turn is bounded like the others (without it the optimum started at full tilt,
0.05 s sooner on the paper's scenario).

Keep-out cylinders (the only zone shape here) are kept at their radius plus margin on every node, whatever the
height (a zone taller than the flight); the initial guess then passes beside them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.envelope import compute_envelope
from companion.planner.constraints import PlanBounds
from companion.planner.request import PlannerTuning, PlanRequest
from companion.planner.zoh import decay_rates
from companion.planner.zones import CylinderZone
from companion.profile import Vehicle


@dataclass(frozen=True)
class Optimum:
    landing_time_s: float
    touchdown_speed_mps: float
    status: str


def solve_min_time(
    vehicle: Vehicle,
    request: PlanRequest,
    tuning: PlannerTuning,
    guess_time_s: float,
    intervals: int = 120,
) -> Optimum:
    import casadi as ca  # the benchmark's optional dependency, imported only when the column is computed

    env = compute_envelope(vehicle, request.motor_limits, request.yaw_mode)
    b = PlanBounds.for_problem(vehicle, env, request, tuning)
    m, g = vehicle.mass_kg, vehicle.gravity_mps2
    c = decay_rates(vehicle)
    n = intervals
    opti = ca.Opti()
    t_f = opti.variable()
    p = opti.variable(3, n + 1)
    v = opti.variable(3, n + 1)
    f = opti.variable(3, n)
    dt = t_f / n
    p0 = np.asarray(request.start_m, dtype=float)
    v0 = np.asarray(request.start_velocity_mps, dtype=float)
    target = np.asarray(request.target_m, dtype=float)
    opti.subject_to(p[:, 0] == p0)
    opti.subject_to(v[:, 0] == v0)
    cos_tilt = math.cos(b.tilt_max_rad)
    max_turn = 2.0 * ca.sin(0.5 * b.body_rate_max_radps * dt)
    for k in range(n):
        u = f[:, k] / m - ca.DM([0.0, 0.0, g])
        for j in range(3):
            a = ca.exp(-c[j] * dt)
            beta = dt if c[j] == 0.0 else (1 - a) / c[j]
            delta = dt * dt / 2 if c[j] == 0.0 else (dt - beta) / c[j]
            opti.subject_to(v[j, k + 1] == a * v[j, k] + beta * u[j])
            opti.subject_to(p[j, k + 1] == p[j, k] + beta * v[j, k] + delta * u[j])
        thrust2 = ca.sumsqr(f[:, k])
        opti.subject_to(thrust2 <= b.thrust_max_n**2)
        opti.subject_to(thrust2 >= b.thrust_min_n**2)
        opti.subject_to(f[2, k] >= cos_tilt * ca.sqrt(thrust2 + 1e-9))
        n2 = f[:, k] / ca.sqrt(thrust2 + 1e-9)
        if k > 0:
            n1 = f[:, k - 1] / ca.sqrt(ca.sumsqr(f[:, k - 1]) + 1e-9)
            opti.subject_to(ca.sumsqr(n2 - n1) <= max_turn**2)
        elif not np.any(v0):  # from hover the thrust axis starts level, and turns no faster than elsewhere
            opti.subject_to(ca.sumsqr(n2 - ca.DM([0.0, 0.0, 1.0])) <= max_turn**2)
    for k in range(1, n + 1):
        opti.subject_to(v[0, k] ** 2 + v[1, k] ** 2 <= b.horizontal_speed_max_mps**2)
        opti.subject_to(opti.bounded(-b.descent_speed_max_mps, v[2, k], b.climb_speed_max_mps))
        opti.subject_to(p[2, k] >= b.floor_z_m)
    for zone in request.keep_out:
        if not isinstance(zone, CylinderZone):
            raise ValueError(f"the optimum handles keep-out cylinders only, not {zone.name!r}")
        cx, cy = zone.center_m
        for k in range(n + 1):
            opti.subject_to((p[0, k] - cx) ** 2 + (p[1, k] - cy) ** 2 >= (zone.radius_m + zone.margin_m) ** 2)
    opti.subject_to(p[2, n] == b.floor_z_m)
    opti.subject_to(ca.sumsqr(p[:2, n] - target[:2]) <= b.position_tolerance_m**2)
    opti.subject_to(ca.sumsqr(v[:, n]) <= b.touchdown_speed_max_mps**2)
    last = f[:, n - 1]
    opti.subject_to(last[2] >= math.cos(b.touchdown_tilt_max_rad) * ca.sqrt(ca.sumsqr(last) + 1e-9))
    opti.subject_to(opti.bounded(0.2 * guess_time_s, t_f, 5.0 * guess_time_s))
    opti.minimize(t_f)
    # initial guess: straight line at constant speed (beside the zones), hover thrust
    s = np.linspace(0.0, 1.0, n + 1)
    line = np.outer(p0, 1 - s) + np.outer(target, s)
    for zone in request.keep_out:
        assert isinstance(zone, CylinderZone)
        rel = line[:2].T - np.asarray(zone.center_m)  # (N + 1, 2) from the zone's centre
        along = (target - p0)[:2] / max(float(np.linalg.norm((target - p0)[:2])), 1e-9)
        side = np.array([-along[1], along[0]])
        room = zone.radius_m + zone.margin_m + 5.0
        offset, ahead = rel @ side, rel @ along
        taper = np.clip(1.0 - np.abs(ahead) / (2.0 * room), 0.0, 1.0)
        push = taper * np.maximum(room - np.abs(offset), 0.0) * np.where(offset >= 0.0, 1.0, -1.0)
        line[:2] += np.outer(side, push)
    opti.set_initial(t_f, guess_time_s)
    opti.set_initial(p, line)
    opti.set_initial(v, np.gradient(line, axis=1) * n / guess_time_s)
    opti.set_initial(f, np.tile(np.array([0.0, 0.0, m * g])[:, None], (1, n)))
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "max_iter": 3000, "tol": 1e-8})
    try:
        sol = opti.solve()
        status = "optimal"
    except RuntimeError:
        sol = opti.debug
        status = str(opti.stats().get("return_status", "failed"))
    vel_end = np.asarray(sol.value(v[:, n])).ravel()
    return Optimum(float(sol.value(t_f)), float(np.linalg.norm(vel_end)), status)
