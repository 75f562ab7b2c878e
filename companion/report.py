"""Reading, summarizing and plotting the service's flight record (``companion report``).

The record is read line by line (never whole into memory); a line whose fields are missing, not finite or
implausibly large is counted as skipped, so a damaged record still reports what it can. A file without a
single line of the service's record types is not a flight record and is refused (:class:`InputError`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion import frames
from companion.errors import InputError
from companion.fileformats import iter_jsonl, record_time

# Every line type the service writes; the report uses some of them, the rest only mark the file as a record.
RECORD_TYPES = (
    "state", "telemetry", "setpoint", "report", "plan", "param", "event", "actuator_outputs", "esc_status",
    "esc_info", "calibration",
)
# What the report shows of the in-flight calibration (the vehicle's strength measured before the fault)
CALIBRATION_FIELDS = ("thrust_to_weight", "thrust_to_weight_sigma", "profile_thrust_to_weight", "hover_command")
# Values in a record beyond this magnitude are corrupt (metres, seconds, radians or fractions, none is near).
MAX_RECORD_VALUE = 1e7
# A touchdown faster than this is a crash (the fake autopilot's own threshold, PX4 landing gear's order).
CRASH_SPEED_MPS = 1.0
# Touchdown: the first sample this close to the lowest altitude of the record ...
GROUND_BAND_M = 0.15
# ... and its speed: the fastest descent over this window before it.
TOUCHDOWN_WINDOW_S = 0.3
# Transition reasons the service writes for a dry run's plan and for a pilot's mode change.
DRY_RUN_REASON = "dry run"
STAND_DOWN_REASON = "pilot or PX4 switched"
# Flying states: a record that ends in one of them was cut off (service stopped or killed).
FLYING_STATES = ("DEGRADED", "PLAN", "ENGAGE", "TRACK", "TOUCHDOWN", "FALLBACK")
# One line style per motor: healthy motors sit on the same value, so each needs its own style to stay visible.
MOTOR_LINE_STYLES = ("-", "--", ":", "-.")


def _number(value: object) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    x = float(value)
    return x if math.isfinite(x) and abs(x) <= MAX_RECORD_VALUE else None


def _vector(value: object, n: int) -> list[float] | None:
    if not isinstance(value, list) or len(value) != n:
        return None
    out = [_number(v) for v in value]
    return None if any(v is None for v in out) else [v for v in out if v is not None]


def _valid_state(rec: dict[str, Any]) -> bool:
    return all(isinstance(rec.get(k), str) for k in ("old", "new", "reason"))


def _valid_telemetry(rec: dict[str, Any]) -> bool:
    return _vector(rec.get("position_ned_m"), 3) is not None and _vector(rec.get("velocity_ned_mps"), 3) is not None


def _valid_setpoint(rec: dict[str, Any]) -> bool:
    numbers = ("roll_rad", "pitch_rad", "thrust", "position_error_m", "hover_thrust")
    torque = rec.get("yaw_torque")
    return all(_number(rec.get(k)) is not None for k in numbers) and (torque is None or _number(torque) is not None)


def _valid_report(rec: dict[str, Any]) -> bool:
    report = rec.get("report")
    if not isinstance(report, dict):
        return False
    limits = report.get("motor_limits_estimate")
    return isinstance(limits, list) and len(limits) > 0 and _vector(limits, len(limits)) is not None


def _valid_plan(rec: dict[str, Any]) -> bool:
    plan = rec.get("plan")
    if not isinstance(plan, dict) or _number(plan.get("planning_time_s")) is None:
        return False
    tr = plan.get("trajectory")
    if not isinstance(tr, dict) or not isinstance(tr.get("t_s"), list):
        return False
    n = len(tr["t_s"])
    columns_ok = all(_vector(tr.get(k), n) is not None for k in ("t_s", "x_m", "y_m", "z_m"))
    limits = plan.get("motor_limits")
    limits_ok = isinstance(limits, list) and _vector(limits, len(limits)) is not None
    return n > 0 and columns_ok and limits_ok and _vector(plan.get("target_m"), 3) is not None


def _valid_param(rec: dict[str, Any]) -> bool:
    return isinstance(rec.get("name"), str)


def _valid_calibration(rec: dict[str, Any]) -> bool:
    cal = rec.get("calibration")
    return isinstance(cal, dict) and all(_number(cal.get(k)) is not None for k in CALIBRATION_FIELDS)


_BUCKETS = {
    "state": ("states", _valid_state),
    "telemetry": ("telemetry", _valid_telemetry),
    "setpoint": ("setpoints", _valid_setpoint),
    "report": ("reports", _valid_report),
    "plan": ("plans", _valid_plan),
    "param": ("params", _valid_param),
    "calibration": ("calibrations", _valid_calibration),
}


def _round(x: float | None, digits: int = 3) -> float | None:
    return None if x is None else round(x, digits)


@dataclass
class FlightLog:
    """The service's JSONL flight record, split by record type (times: the service's clock)."""

    source: str = "<memory>"
    states: list[dict[str, Any]] = field(default_factory=list)
    telemetry: list[dict[str, Any]] = field(default_factory=list)
    setpoints: list[dict[str, Any]] = field(default_factory=list)
    reports: list[dict[str, Any]] = field(default_factory=list)
    plans: list[dict[str, Any]] = field(default_factory=list)
    params: list[dict[str, Any]] = field(default_factory=list)
    calibrations: list[dict[str, Any]] = field(default_factory=list)
    records: int = 0  # usable lines of a known record type
    skipped: int = 0  # lines that are not JSON objects, or whose time or fields are unusable

    def _state_time(self, name: str) -> float | None:
        return next((s["t_s"] for s in self.states if s["new"] == name), None)

    def outcome(self) -> tuple[str, str]:
        """(outcome, reason): landed, crashed, fallback, stood down, dry run, aborted (record cut off), or
        no fault (the service only monitored)."""
        fallback = next((s for s in self.states if s["new"] == "FALLBACK"), None)
        speed = self.touchdown_speed_mps()
        if fallback is not None and fallback["reason"].startswith(STAND_DOWN_REASON):
            return "stood down", fallback["reason"]
        if speed is not None and speed > CRASH_SPEED_MPS:
            return "crashed", f"touchdown at {speed:.2f} m/s" + (f" after a fallback: {fallback['reason']}"
                                                                   if fallback is not None else "")
        if self.states and self.states[-1]["new"] in FLYING_STATES:
            return "aborted", f"the record ends in {self.states[-1]['new']} (service stopped before the end)"
        if fallback is not None:
            return "fallback", fallback["reason"]
        if self._state_time("TOUCHDOWN") is not None:
            return "landed", self.states[-1]["reason"]
        dry = next((s for s in self.states if s["reason"].startswith(DRY_RUN_REASON)), None)
        if dry is not None:
            return "dry run", dry["reason"]
        return "no fault", "no degraded motor detected"

    def _touchdown_index(self) -> int | None:
        """First telemetry sample on the ground (near the record's lowest altitude) after the fault."""
        detected = self.reports[0]["t_s"] if self.reports else None
        if detected is None or not self.telemetry:
            return None
        after = [k for k, r in enumerate(self.telemetry) if r["t_s"] >= detected]
        if not after:
            return None
        heights = [-self.telemetry[k]["position_ned_m"][2] for k in after]
        ground = min(heights)
        if max(heights) - ground < GROUND_BAND_M:  # never descended: still airborne or already down
            return None
        return next(k for k, h in zip(after, heights, strict=True) if h <= ground + GROUND_BAND_M)

    def touchdown_speed_mps(self) -> float | None:
        k = self._touchdown_index()
        if k is None:
            return None
        t_k = self.telemetry[k]["t_s"]
        window = [r for r in self.telemetry[: k + 1] if r["t_s"] >= t_k - TOUCHDOWN_WINDOW_S]
        return float(max(0.0, *(r["velocity_ned_mps"][2] for r in window)))

    def landing_error_m(self) -> float | None:
        """Horizontal distance from where the vehicle stopped to the last plan's landing site."""
        if not self.plans or self._touchdown_index() is None:
            return None
        target = self.plans[-1]["plan"]["target_m"]
        final = frames.ned_to_enu(self.telemetry[-1]["position_ned_m"])
        return math.hypot(final[0] - target[0], final[1] - target[1])

    def calibration(self) -> dict[str, Any] | None:
        """The vehicle as measured in flight before the fault (the latest estimate then; None: none)."""
        fault = self.reports[0]["t_s"] if self.reports else math.inf
        before = [c for c in self.calibrations if c["t_s"] <= fault]
        if not before:
            return None
        cal = before[-1]["calibration"]
        return {"t_s": _round(before[-1]["t_s"]), "source": cal.get("source"),
                **{k: _round(float(cal[k]), 4) for k in CALIBRATION_FIELDS}}

    def summary(self) -> dict[str, Any]:
        outcome, reason = self.outcome()
        intervals = np.diff([s["t_s"] for s in self.setpoints]) if len(self.setpoints) > 1 else np.zeros(0)
        final = self.reports[-1]["report"] if self.reports else None
        planned = self.plans[-1]["plan"]["motor_limits"] if self.plans else None
        return {
            "outcome": outcome,
            "reason": reason,
            "states": [f"{s['t_s']:.2f} {s['old']}->{s['new']}: {s['reason']}" for s in self.states],
            "final_state": self.states[-1]["new"] if self.states else "MONITOR",
            "detected_s": _round(self.reports[0]["t_s"]) if self.reports else None,
            "engaged_s": _round(self._state_time("TRACK")),
            "touchdown_s": _round(self._state_time("TOUCHDOWN")),
            "touchdown_speed_mps": _round(self.touchdown_speed_mps(), 2),
            "landing_error_m": _round(self.landing_error_m(), 2),
            "setpoints": len(self.setpoints),
            "setpoint_interval_p50_s": _round(float(np.percentile(intervals, 50)), 4) if intervals.size else None,
            "setpoint_interval_p99_s": _round(float(np.percentile(intervals, 99)), 4) if intervals.size else None,
            "motor_limits_estimate": [_round(e) for e in final["motor_limits_estimate"]] if final else None,
            "motor_limits_planned": [_round(e) for e in planned] if planned else None,
            "plans": len(self.plans),
            "calibration": self.calibration(),
            "param_changes": len(self.params),
            "skipped_lines": self.skipped,
        }


def read_flight_log(path: Path) -> FlightLog:
    """Read a flight record; :class:`InputError` when the file cannot be read or is not a flight record."""
    log = FlightLog(source=str(path))
    for rec in iter_jsonl(path):
        if rec is None:
            log.skipped += 1
            continue
        kind = rec.get("type")
        if kind not in RECORD_TYPES:
            continue
        t = record_time(rec.get("t_s"))
        bucket = _BUCKETS.get(str(kind))
        if t is None or (bucket is not None and not bucket[1](rec)):
            log.skipped += 1
            continue
        log.records += 1
        if bucket is not None:  # the detector's inputs, events ...: not needed for the report
            getattr(log, bucket[0]).append({**rec, "t_s": t})
    if log.records == 0:
        raise InputError(
            f"{path}: not a flight record of companion run/demo (no usable state, telemetry, setpoint ... line; "
            f"{log.skipped} lines unusable)"
        )
    for name in ("states", "telemetry", "setpoints", "reports", "plans", "params", "calibrations"):
        getattr(log, name).sort(key=lambda r: r["t_s"])
    return log


def plot_flight_log(log: FlightLog, path: Path) -> None:
    """Planned vs flown trajectory, altitude, tracking, thrust, estimated motor limits and the state timeline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 3, figsize=(15, 8))
    tel_t = np.array([r["t_s"] for r in log.telemetry])
    pos = np.array([frames.ned_to_enu(r["position_ned_m"]) for r in log.telemetry]).reshape(-1, 3)
    if len(pos):
        ax[0, 0].plot(pos[:, 0], pos[:, 1], label="flown")
        ax[0, 1].plot(tel_t, pos[:, 2], label="flown")
    for i, plan in enumerate(log.plans):
        tr = plan["plan"]["trajectory"]
        label = "planned" if i == 0 else f"replan {i}"
        ax[0, 0].plot(tr["x_m"], tr["y_m"], "--", label=label)
        t0 = plan["t_s"] - plan["plan"]["planning_time_s"]
        ax[0, 1].plot(np.array(tr["t_s"]) + t0, tr["z_m"], "--", label=label)
    ax[0, 0].set(xlabel="x east [m]", ylabel="y north [m]", title="path")
    ax[0, 0].axis("equal")
    ax[0, 1].set(xlabel="t [s]", ylabel="z up [m]", title="altitude")
    sp_t = [s["t_s"] for s in log.setpoints]
    ax[0, 2].plot(sp_t, [s["position_error_m"] for s in log.setpoints], label="position error [m]")
    ax[0, 2].plot(sp_t, [math.degrees(math.acos(math.cos(s["roll_rad"]) * math.cos(s["pitch_rad"]))) / 10
                         for s in log.setpoints], label="tilt / 10 [deg]")
    ax[0, 2].set(xlabel="t [s]", title="tracking")
    ax[1, 0].plot(sp_t, [s["thrust"] for s in log.setpoints], label="thrust (normalized)")
    ax[1, 0].plot(sp_t, [s["yaw_torque"] or 0.0 for s in log.setpoints], label="yaw torque (normalized)")
    ax[1, 0].plot(sp_t, [s["hover_thrust"] for s in log.setpoints], label="hover thrust estimate")
    ax[1, 0].set(xlabel="t [s]", title="setpoints")
    _plot_limits(ax[1, 1], log)
    names = [s["new"] for s in log.states]
    ax[1, 2].step([0.0, *[s["t_s"] for s in log.states]], [0, *range(1, len(names) + 1)], where="post")
    ax[1, 2].set_yticks(range(len(names) + 1), ["MONITOR", *names])
    ax[1, 2].set(xlabel="t [s]", title="service state")
    for a in (ax[0, 0], ax[0, 1], ax[0, 2], ax[1, 0], ax[1, 1]):
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize="small")
    summary = log.summary()
    outcome = summary["outcome"] + (f": {summary['reason']}" if summary["reason"] else "")
    speed = summary["touchdown_speed_mps"]
    fig.suptitle(f"companion flight record {Path(log.source).name}: {outcome}"
                 + (f" (touchdown {speed:.2f} m/s)" if speed is not None else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_limits(ax: Any, log: FlightLog) -> None:
    """Each motor's point estimate (solid steps, held to the end of the record) and the limits the service
    planned with: the conservative end of each weak motor's interval (dashed, from each plan on)."""
    end_t = max((r["t_s"] for r in (*log.telemetry, *log.states, *log.reports, *log.plans)), default=0.0)
    if log.reports:
        rt = [r["t_s"] for r in log.reports] + [end_t]
        n = min(len(r["report"]["motor_limits_estimate"]) for r in log.reports)
        limits = np.array([r["report"]["motor_limits_estimate"][:n] for r in log.reports], dtype=float)
        limits = np.vstack([limits, limits[-1]])
        for i in range(n):
            style = MOTOR_LINE_STYLES[i % len(MOTOR_LINE_STYLES)]
            ax.step(rt, limits[:, i], where="post", color=f"C{i}", ls=style, lw=2.0,
                    label=f"motor {i + 1} point estimate")
    for k, plan in enumerate(log.plans):
        t_next = log.plans[k + 1]["t_s"] if k + 1 < len(log.plans) else end_t
        for i, e in enumerate(plan["plan"]["motor_limits"]):
            ax.plot([plan["t_s"], t_next], [e, e], color=f"C{i}", lw=1.0, marker="v", markevery=[0],
                    label=f"motor {i + 1} planned with (conservative end)" if k == 0 else None)
    ax.set(xlabel="t [s]", ylabel="fraction of max rotor speed", ylim=(0, 1.05), title="estimated motor limits")
