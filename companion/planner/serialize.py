"""A plan as JSON (schema ``companion.plan/1``, field names are a contract) and as CSV.

The service writes the same document into its flight record, so keep the names stable; unknown values are
``null`` (JSON has no NaN).
"""

from __future__ import annotations

import csv
import json
import logging
import math
from typing import IO, Any

from companion.planner.plan import Plan
from companion.planner.zones import zone_to_dict

log = logging.getLogger(__name__)

SCHEMA = "companion.plan/1"
TRAJECTORY_FIELDS = (
    "t_s",
    "x_m",
    "y_m",
    "z_m",
    "vx_mps",
    "vy_mps",
    "vz_mps",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "p_radps",
    "q_radps",
    "r_radps",
    "thrust_n",
)
CSV_COLUMNS = (*TRAJECTORY_FIELDS, "rotor1_rpm", "rotor2_rpm", "rotor3_rpm", "rotor4_rpm")


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _columns(plan: Plan) -> dict[str, list[float]]:
    tr = plan.trajectory
    arrays = (
        tr.t_s,
        *tr.position_m.T,
        *tr.velocity_mps.T,
        *tr.euler_rad.T,
        *tr.body_rates_radps.T,
        tr.thrust_n,
    )
    return {name: [float(v) for v in arr] for name, arr in zip(TRAJECTORY_FIELDS, arrays, strict=True)}


def plan_to_dict(plan: Plan) -> dict[str, Any]:
    """The JSON document of a plan (plain Python types)."""
    r = plan.request
    trajectory: dict[str, Any] = _columns(plan)
    trajectory["rotor_rpm"] = [[float(w) for w in row] for row in plan.trajectory.rotor_rpm]
    return {
        "schema": SCHEMA,
        "profile": plan.profile,
        "start_m": list(r.start_m),
        "target_m": list(r.target_m),
        "cost": r.cost,
        "algorithm": r.algorithm,
        "strategy": r.strategy,
        "motor_limits": list(r.motor_limits),
        "feasible": plan.feasible,
        "landing_time_s": _finite(plan.landing_time_s),
        "touchdown_speed_mps": _finite(plan.touchdown_speed_mps),
        "final_position_m": list(plan.final_position_m),
        "yaw_mode": r.yaw_mode,
        "planning_time_s": plan.stats.planning_time_s,
        "evaluations": plan.stats.evaluations,
        "violations": list(plan.report.violations),
        "keep_out": [zone_to_dict(z) for z in r.keep_out],
        "keep_out_clearance_m": [_finite(c) for c in plan.keep_out_clearance_m],
        "trajectory": trajectory,
    }


def plan_to_json(plan: Plan, indent: int | None = None) -> str:
    return json.dumps(plan_to_dict(plan), indent=indent, allow_nan=False)


def write_csv(plan: Plan, out: IO[str]) -> None:
    """One row per sample: the trajectory fields and the four rotor speeds."""
    cols = _columns(plan)
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for k in range(plan.trajectory.n_samples):
        writer.writerow(
            [repr(cols[name][k]) for name in TRAJECTORY_FIELDS] + [repr(float(w)) for w in plan.trajectory.rotor_rpm[k]]
        )
