"""The constraints of eqs. (23)-(25) plus the product's terminal requirements, checked one way for everyone.

The horizon search turns them into a penalty over a whole population, the stepwise search uses them to rank
the candidates of one time step, and the finished plan is reported with them (violations and active bounds).
Every check is ``value <= bound``; a lower bound is checked on the negated value.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.envelope import Envelope
from companion.planner.plan import Feasibility, Trajectory
from companion.planner.request import PlannerTuning, PlanRequest
from companion.planner.zones import KeepOutZone, clearance_m
from companion.profile import Vehicle

FloatArray = npt.NDArray[np.float64]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlanBounds:
    thrust_min_n: float
    thrust_max_n: float
    tilt_max_rad: float
    body_rate_max_radps: float
    yaw_rate_max_radps: float | None  # None with yaw relaxed: the spin is physics, not a command
    horizontal_speed_max_mps: float
    climb_speed_max_mps: float
    descent_speed_max_mps: float
    floor_z_m: float
    target_m: tuple[float, float, float]
    position_tolerance_m: float
    touchdown_speed_max_mps: float
    touchdown_tilt_max_rad: float
    rotor_cap_rpm: tuple[float, float, float, float]
    keep_out: tuple[KeepOutZone, ...] = ()
    keep_out_clearance_m: tuple[float, ...] = ()  # the clearance each zone needs (its margin, or less: see below)

    @classmethod
    def for_problem(
        cls,
        vehicle: Vehicle,
        envelope: Envelope,
        request: PlanRequest,
        tuning: PlannerTuning,
        margin: float = 1.0,
        rate_margin: float = 1.0,
        speed_margin: float = 1.0,
    ) -> PlanBounds:
        """The plan's bounds; ``margin``, ``rate_margin`` and ``speed_margin`` < 1 tighten them for a search that
        must leave room for resampling."""
        lim = vehicle.limits
        vx, vy, vz = request.start_velocity_mps
        # A start faster than a limit (a replan after a gust) cannot be undone instantly: the plan may not
        # exceed the start speed, but it is not infeasible for having started there. Likewise a start closer
        # to a zone than its margin (drift, a gust): the plan may not go closer than it starts.
        start = np.asarray(request.start_m, dtype=np.float64)
        need = tuple(
            min(z.margin_m, float(clearance_m(z, start))) for z in request.keep_out
        )
        return cls(
            thrust_min_n=envelope.min_thrust_n / margin,
            thrust_max_n=envelope.max_thrust_n * tuning.thrust_margin * margin,
            tilt_max_rad=envelope.max_tilt_rad * margin,
            body_rate_max_radps=lim.max_body_rate_radps * rate_margin,
            yaw_rate_max_radps=lim.max_yaw_rate_radps * rate_margin if request.yaw_mode == "held" else None,
            horizontal_speed_max_mps=max(lim.max_horizontal_speed_mps * speed_margin, math.hypot(vx, vy)),
            climb_speed_max_mps=max(lim.max_climb_speed_mps * speed_margin, vz),
            descent_speed_max_mps=max(lim.max_descent_speed_mps * speed_margin, -vz),
            floor_z_m=request.target_m[2],
            target_m=request.target_m,
            position_tolerance_m=tuning.position_tolerance_m,
            touchdown_speed_max_mps=lim.touchdown_speed_mps,
            touchdown_tilt_max_rad=tuning.touchdown_tilt_rad,
            rotor_cap_rpm=(
                request.motor_limits[0] * vehicle.max_rpm,
                request.motor_limits[1] * vehicle.max_rpm,
                request.motor_limits[2] * vehicle.max_rpm,
                request.motor_limits[3] * vehicle.max_rpm,
            ),
            keep_out=request.keep_out,
            keep_out_clearance_m=need,
        )


@dataclass(frozen=True)
class Check:
    name: str
    unit: str
    bound: float
    scale: float  # normalizes the excess for the penalty
    per_sample: bool = True  # False: one terminal value
    lower: bool = False  # a lower bound, measured negated: reported as ``value < bound``


@dataclass(frozen=True, eq=False)
class Measure:
    check: Check
    values: FloatArray  # (..., T): checked as values <= check.bound


def measure(
    bounds: PlanBounds,
    *,
    thrust_n: FloatArray,
    tilt_rad: FloatArray,
    body_rate_radps: FloatArray,
    yaw_rate_radps: FloatArray | None,
    position_m: FloatArray,
    velocity_mps: FloatArray,
    terminal: bool = True,
    keep_out_slack_m: FloatArray | None = None,
    keep_out_position_m: FloatArray | None = None,
) -> list[Measure]:
    """Every constraint's values over a batch of trajectories.

    Inputs per interval (..., N): thrust, tilt; per interval or finer: the body-rate magnitude ``max(|p|, |q|)``
    (or a bound on it) and |r|. States per sample (..., N + 1, 3). The last sample is the touchdown: it is
    checked by the terminal constraints (unless ``terminal`` is False: one step of the stepwise search), not by
    the ground constraint (the stepwise plan ends on the first sample at or below the ground). Every sample,
    the last included, keeps each zone's clearance, plus ``keep_out_slack_m`` (...,) when given; zones are checked
    on ``keep_out_position_m`` (..., M, 3) instead of the states when given (a grid of their own).
    """
    b = bounds
    vh = np.hypot(velocity_mps[..., 0], velocity_mps[..., 1])
    vz = velocity_mps[..., 2]
    target = np.asarray(b.target_m)
    out = [
        Measure(Check("thrust_max", "N", b.thrust_max_n, b.thrust_max_n), thrust_n),
        Measure(Check("thrust_min", "N", -b.thrust_min_n, b.thrust_max_n, lower=True), -thrust_n),
        Measure(Check("tilt", "rad", b.tilt_max_rad, b.tilt_max_rad), tilt_rad),
        Measure(Check("body_rate", "rad/s", b.body_rate_max_radps, b.body_rate_max_radps), body_rate_radps),
        Measure(Check("horizontal_speed", "m/s", b.horizontal_speed_max_mps, b.horizontal_speed_max_mps), vh),
        Measure(Check("climb_speed", "m/s", b.climb_speed_max_mps, b.climb_speed_max_mps), vz),
        Measure(Check("descent_speed", "m/s", b.descent_speed_max_mps, b.descent_speed_max_mps), -vz),
        Measure(Check("ground", "m below", 0.0, 1.0), b.floor_z_m - position_m[..., :-1, 2]),
    ]
    for zone, need in zip(b.keep_out, b.keep_out_clearance_m, strict=True):
        check = Check(f"keep_out({zone.name})", "m clearance", -need, max(zone.margin_m, 1.0), lower=True)
        clear = clearance_m(zone, position_m if keep_out_position_m is None else keep_out_position_m)
        if keep_out_slack_m is not None:
            clear = clear - keep_out_slack_m[..., None]
        out.append(Measure(check, -clear))
    if terminal:
        out += [
            Measure(
                Check("final_position", "m", b.position_tolerance_m, b.position_tolerance_m, per_sample=False),
                np.linalg.norm(position_m[..., -1:, :] - target, axis=-1),
            ),
            Measure(
                Check("touchdown_speed", "m/s", b.touchdown_speed_max_mps, b.touchdown_speed_max_mps, per_sample=False),
                np.linalg.norm(velocity_mps[..., -1:, :], axis=-1),
            ),
            Measure(
                Check("touchdown_tilt", "rad", b.touchdown_tilt_max_rad, b.touchdown_tilt_max_rad, per_sample=False),
                tilt_rad[..., -1:],
            ),
        ]
    if yaw_rate_radps is not None and b.yaw_rate_max_radps is not None:
        out.append(Measure(Check("yaw_rate", "rad/s", b.yaw_rate_max_radps, b.yaw_rate_max_radps), yaw_rate_radps))
    return out


def penalty(measures: list[Measure]) -> FloatArray:
    """Sum over constraints of the largest normalized excess (...,); 0 exactly when all hold."""
    kept = [m for m in measures if m.values.shape[-1]]
    assert kept
    worst = np.stack([m.values.max(axis=-1) for m in kept], axis=-1)
    bound = np.array([m.check.bound for m in kept])
    scale = np.array([m.check.scale for m in kept])
    total: FloatArray = np.sum(np.maximum(worst - bound, 0.0) / scale, axis=-1)
    return total


def feasibility(measures: list[Measure], t_s: FloatArray, active_fraction: float) -> Feasibility:
    """Violations (with the worst value and when) and the active bounds of one trajectory."""
    violations: list[str] = []
    active: list[str] = []
    for m in measures:
        if m.values.shape[-1] == 0:
            continue
        k = int(np.argmax(m.values))
        worst = float(m.values[k])
        c = m.check
        t = float(t_s[k]) if c.per_sample else float(t_s[-1])
        if worst > c.bound + 1e-9 * max(1.0, abs(c.bound)):
            shown, bound = (-worst, -c.bound) if c.lower else (worst, c.bound)
            relation = "<" if c.lower else ">"
            violations.append(f"{c.name}: {shown:.4g} {c.unit} {relation} {bound:.4g} at t={t:.2f} s")
        elif c.per_sample and c.bound > 0.0 and worst >= active_fraction * c.bound:
            active.append(c.name)
    return Feasibility(violations=tuple(violations), active=tuple(active))


def trajectory_measures(bounds: PlanBounds, traj: Trajectory) -> list[Measure]:
    """The measures of a finished trajectory, with its exact body rates."""
    rates = traj.body_rates_radps[:-1]
    return measure(
        bounds,
        thrust_n=traj.thrust_n[:-1],
        tilt_rad=traj.tilt_rad[:-1],
        body_rate_radps=np.max(np.abs(rates[:, :2]), axis=-1),
        yaw_rate_radps=np.abs(rates[:, 2]),
        position_m=traj.position_m,
        velocity_mps=traj.velocity_mps,
    )


def check_trajectory(bounds: PlanBounds, traj: Trajectory, active_fraction: float) -> Feasibility:
    """Violations and active bounds of a finished trajectory; rotors at their cap are reported as active."""
    report = feasibility(trajectory_measures(bounds, traj), traj.t_s, active_fraction)
    at_cap = traj.rotor_rpm >= np.asarray(bounds.rotor_cap_rpm) * (1.0 - 1e-6)
    if np.any(at_cap):
        motors = ",".join(str(i + 1) for i in np.flatnonzero(np.any(at_cap, axis=0)))
        report = Feasibility(report.violations, (*report.active, f"rotor_cap(motor {motors})"))
    return report
