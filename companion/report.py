"""Reading and plotting the service's flight record (``companion report``)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion import frames
from companion.errors import ConfigError


@dataclass
class FlightLog:
    """The service's JSONL flight record, split by record type (times: the service's clock)."""

    states: list[dict[str, Any]] = field(default_factory=list)
    telemetry: list[dict[str, Any]] = field(default_factory=list)
    setpoints: list[dict[str, Any]] = field(default_factory=list)
    reports: list[dict[str, Any]] = field(default_factory=list)
    plans: list[dict[str, Any]] = field(default_factory=list)
    params: list[dict[str, Any]] = field(default_factory=list)
    skipped: int = 0

    def summary(self) -> dict[str, Any]:
        engaged = next((s["t_s"] for s in self.states if s["new"] == "TRACK"), None)
        touchdown = next((s["t_s"] for s in self.states if s["new"] == "TOUCHDOWN"), None)
        last = self.states[-1] if self.states else None
        intervals = np.diff([s["t_s"] for s in self.setpoints]) if len(self.setpoints) > 1 else np.zeros(0)
        final = self.reports[-1]["report"] if self.reports else None
        return {
            "states": [f"{s['t_s']:.2f} {s['old']}->{s['new']}: {s['reason']}" for s in self.states],
            "final_state": last["new"] if last else "MONITOR",
            "detected_s": self.reports[0]["t_s"] if self.reports else None,
            "engaged_s": engaged,
            "touchdown_s": touchdown,
            "setpoints": len(self.setpoints),
            "setpoint_interval_p50_s": float(np.percentile(intervals, 50)) if intervals.size else None,
            "setpoint_interval_p99_s": float(np.percentile(intervals, 99)) if intervals.size else None,
            "motor_limits_estimate": final["motor_limits_estimate"] if final else None,
            "plans": len(self.plans),
            "param_changes": len(self.params),
        }


def read_flight_log(path: Path) -> FlightLog:
    buckets = {"state": "states", "telemetry": "telemetry", "setpoint": "setpoints", "report": "reports",
               "plan": "plans", "param": "params"}
    log = FlightLog()
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as e:
        raise ConfigError(str(path), [f"cannot read: {e.strerror or e}"]) from None
    for line in lines:
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            log.skipped += 1
            continue
        if not isinstance(rec, dict) or not isinstance(rec.get("t_s"), int | float):
            log.skipped += 1
            continue
        name = buckets.get(str(rec.get("type")))
        if name is None:  # the detector's inputs, events ...: not needed for the report
            continue
        getattr(log, name).append(rec)
    return log


def plot_flight_log(log: FlightLog, path: Path) -> None:
    """Planned vs flown trajectory, altitude, thrust, motor effectiveness and the state timeline."""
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
    ax[0, 0].legend()
    ax[0, 1].set(xlabel="t [s]", ylabel="z up [m]", title="altitude")
    ax[0, 1].legend()
    sp_t = [s["t_s"] for s in log.setpoints]
    ax[0, 2].plot(sp_t, [s["position_error_m"] for s in log.setpoints], label="position error [m]")
    ax[0, 2].plot(sp_t, [math.degrees(math.acos(math.cos(s["roll_rad"]) * math.cos(s["pitch_rad"])))/10
                         for s in log.setpoints], label="tilt / 10 [deg]")
    ax[0, 2].set(xlabel="t [s]", title="tracking")
    ax[0, 2].legend()
    ax[1, 0].plot(sp_t, [s["thrust"] for s in log.setpoints], label="thrust (normalized)")
    ax[1, 0].plot(sp_t, [s["yaw_torque"] or 0.0 for s in log.setpoints], label="yaw torque (normalized)")
    ax[1, 0].plot(sp_t, [s["hover_thrust"] for s in log.setpoints], label="hover thrust estimate")
    ax[1, 0].set(xlabel="t [s]", title="setpoints")
    ax[1, 0].legend()
    if log.reports:
        rt = [r["t_s"] for r in log.reports]
        limits = np.array([r["report"]["motor_limits_estimate"] for r in log.reports], dtype=float)
        for i in range(limits.shape[1]):
            ax[1, 1].step(rt, limits[:, i], "o-", where="post", label=f"motor {i + 1}")
    ax[1, 1].set(xlabel="t [s]", ylim=(0, 1.05), title="estimated motor limits")
    ax[1, 1].legend()
    names = [s["new"] for s in log.states]
    ax[1, 2].step([0.0, *[s["t_s"] for s in log.states]], [0, *range(1, len(names) + 1)], where="post")
    ax[1, 2].set_yticks(range(len(names) + 1), ["MONITOR", *names])
    ax[1, 2].set(xlabel="t [s]", title="service state")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
