"""Independent checks of a plan, written from the arrays alone (not with the planner's own constraint code)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pytest

from companion.envelope import compute_envelope
from companion.model import translational_acceleration
from companion.planner import Plan, PlannerTuning
from companion.profile import Vehicle

FloatArray = npt.NDArray[np.float64]
TOL = 1e-6


def broken_constraints(plan: Plan, vehicle: Vehicle, tuning: PlannerTuning | None = None) -> list[str]:
    """Every constraint of the issue, checked on the plan's arrays; returns the names of those broken."""
    tuning = tuning or PlannerTuning()
    r = plan.request
    env = compute_envelope(vehicle, r.motor_limits, r.yaw_mode)
    lim = vehicle.limits
    tr = plan.trajectory
    thrust = tr.thrust_n[:-1]
    tilt = tr.tilt_rad
    rates = tr.body_rates_radps[:-1]
    v = tr.velocity_mps
    v0 = np.asarray(r.start_velocity_mps)
    broken = []
    if np.any(thrust > env.max_thrust_n * tuning.thrust_margin * (1 + TOL)):
        broken.append("thrust_max")
    if np.any(thrust < env.min_thrust_n * (1 - TOL)):
        broken.append("thrust_min")
    if np.any(tilt > env.max_tilt_rad + TOL):
        broken.append("tilt")
    if np.any(np.abs(rates[:, :2]) > lim.max_body_rate_radps + TOL):
        broken.append("body_rate")
    if r.yaw_mode == "held" and np.any(np.abs(rates[:, 2]) > lim.max_yaw_rate_radps + TOL):
        broken.append("yaw_rate")
    if np.any(np.hypot(v[:, 0], v[:, 1]) > max(lim.max_horizontal_speed_mps, float(np.hypot(*v0[:2]))) + TOL):
        broken.append("horizontal_speed")
    if np.any(v[:, 2] > max(lim.max_climb_speed_mps, float(v0[2])) + TOL):
        broken.append("climb_speed")
    if np.any(-v[:, 2] > max(lim.max_descent_speed_mps, -float(v0[2])) + TOL):
        broken.append("descent_speed")
    if np.any(tr.position_m[:-1, 2] < r.target_m[2] - TOL):
        broken.append("ground")
    if np.linalg.norm(tr.position_m[-1] - np.asarray(r.target_m)) > tuning.position_tolerance_m:
        broken.append("final_position")
    if np.linalg.norm(v[-1]) > lim.touchdown_speed_mps + TOL:
        broken.append("touchdown_speed")
    if tilt[-1] > tuning.touchdown_tilt_rad + TOL:
        broken.append("touchdown_tilt")
    return broken


def resimulate(plan: Plan, vehicle: Vehicle, substeps: int = 4) -> FloatArray:
    """Eqs. (1)-(4) integrated by RK4 from the start state, the plan's Euler angles and thrust held per sample."""
    tr = plan.trajectory
    dt = float(tr.t_s[1] - tr.t_s[0]) / substeps
    p = tr.position_m[0].copy()
    v = tr.velocity_mps[0].copy()
    out = [p.copy()]
    for k in range(tr.n_samples - 1):
        euler, thrust = tr.euler_rad[k], np.asarray(tr.thrust_n[k])
        for _ in range(substeps):
            a1 = translational_acceleration(v, euler, thrust, vehicle)
            a2 = translational_acceleration(v + 0.5 * dt * a1, euler, thrust, vehicle)
            a3 = translational_acceleration(v + 0.5 * dt * a2, euler, thrust, vehicle)
            a4 = translational_acceleration(v + dt * a3, euler, thrust, vehicle)
            p = p + dt * v + dt * dt / 6.0 * (a1 + a2 + a3)
            v = v + dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        out.append(p.copy())
    return np.array(out)


@pytest.fixture
def check_constraints() -> Callable[..., list[str]]:
    return broken_constraints


@pytest.fixture
def rk4_positions() -> Callable[..., FloatArray]:
    return resimulate
