"""``companion demo``: the fake PX4 in-process, a motor degrading at a known time, the real service landing it.

The fake autopilot starts airborne at the paper's point (100, 100, 20) m (ENU about home) in Hold; at
``fault_at_s`` one motor loses speed; the service (connected through MAVSDK over loopback UDP, exactly as it
would connect to PX4) detects it, relaxes yaw, plans and flies the landing to home. Ground truth comes from the
fake, the service's view from its result; times are seconds of simulation time since the fake started.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.model import S
from companion.model.motor import DegradationLaw
from companion.profile import Vehicle
from companion.report import MOTOR_LINE_STYLES, FlightLog
from companion.service.config import LandingSite, ServiceConfig, with_overrides
from companion.service.record import FlightRecord
from companion.service.service import CompanionService, ServiceResult, motor_summary
from companion.sim import FakeAutopilot, FakeConfig
from companion.sim.config import faults_from_limits

log = logging.getLogger(__name__)

SCHEMA = "companion.demo/1"
PAPER_START_ENU_M = (100.0, 100.0, 20.0)


@dataclass(frozen=True)
class DemoSpec:
    motor_limits: tuple[float, ...] = (1.0, 0.6, 1.0, 1.0)
    law: DegradationLaw = "cap"
    fault_at_s: float = 5.0
    cost: str = "min-time"
    seed: int = 1
    start_enu_m: tuple[float, float, float] = PAPER_START_ENU_M
    timeout_s: float = 90.0
    record_path: Path | None = None
    esc_telemetry: bool = True  # False: like PX4 SIH, actuator outputs only
    true_vehicle: Vehicle | None = None  # the vehicle the fake flies, if not the profile the service is given
    prop_thrust_scales: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)  # and its propellers, each over the profile's


@dataclass
class Truth:
    """Ground truth sampled from the fake while the demo runs (sim time, ENU)."""

    t_s: list[float] = field(default_factory=list)
    state: list[list[float]] = field(default_factory=list)
    effectiveness: list[list[float]] = field(default_factory=list)


@dataclass(frozen=True)
class DemoOutcome:
    summary: dict[str, Any]
    truth: Truth
    result: ServiceResult
    sim_offset_s: float  # service time + offset = sim time
    weight_n: float


StatusFn = Callable[[str], None]
STATUS_EVERY_S = 0.5


def status_line(fa: FakeAutopilot, service: CompanionService) -> str:
    """One line for an operator: simulation time, the service's state, altitude, sink rate, the estimate."""
    x = fa.state_enu
    estimate = motor_summary(service.result.report)
    return (f"t={fa.sim_time_s:6.1f} s  {service.machine.state.value:<9} alt {x[S.Z]:5.1f} m  "
            f"sink {-x[S.VZ]:5.2f} m/s  motors {estimate}")


async def _sample_truth(
    fa: FakeAutopilot, truth: Truth, stop: asyncio.Event, service: CompanionService, status: StatusFn | None
) -> None:
    next_status = 0.0
    while not stop.is_set():
        truth.t_s.append(fa.sim_time_s)
        truth.state.append(fa.state_enu.tolist())
        truth.effectiveness.append(list(fa.motors.effectiveness))
        if status is not None and fa.sim_time_s >= next_status:
            next_status = fa.sim_time_s + STATUS_EVERY_S
            status(status_line(fa, service))
        try:
            async with asyncio.timeout(0.05):
                await stop.wait()
        except TimeoutError:
            pass


async def run_demo(vehicle: Vehicle, spec: DemoSpec, status: StatusFn | None = None) -> DemoOutcome:
    """Fly the demo; ``status`` gets a live one-line status twice a second (the CLI prints it on a terminal)."""
    faults = faults_from_limits(spec.fault_at_s, spec.motor_limits, spec.law)
    fake_cfg = FakeConfig(
        spawn_enu_m=spec.start_enu_m, faults=faults, seed=spec.seed, esc_telemetry=spec.esc_telemetry,
        prop_thrust_scales=spec.prop_thrust_scales,
        params={"COM_OBL_RC_ACT": 4.0},  # a companion without RC: offboard loss -> Land
    )
    truth = Truth()
    flown = spec.true_vehicle or vehicle
    async with FakeAutopilot(flown, fake_cfg) as fa:
        svc_cfg = with_overrides(
            ServiceConfig(landing_sites=[LandingSite(name="home", north_m=0.0, east_m=0.0)]),
            {"connection.url": fa.url, "planner.cost": spec.cost, "planner.seed": spec.seed},
        )
        stop = asyncio.Event()
        sampler_stop = asyncio.Event()
        with FlightRecord(spec.record_path) as record:
            service = CompanionService(svc_cfg, vehicle, record=record)
            # service clock -> sim clock (the fake runs in real time)
            offset = fa.sim_time_s - service.now()
            sampler = asyncio.create_task(_sample_truth(fa, truth, sampler_stop, service, status))
            task = asyncio.create_task(service.run(stop))
            done, _ = await asyncio.wait({task}, timeout=spec.timeout_s)
            aborted = not done
            if aborted:
                stop.set()
                await task
            result = task.result()
            sampler_stop.set()
            await sampler
        summary = _summary(vehicle, spec, fa, result, truth, offset, aborted)
    return DemoOutcome(summary, truth, result, offset, flown.weight_n)


def _summary(
    vehicle: Vehicle, spec: DemoSpec, fa: FakeAutopilot, result: ServiceResult, truth: Truth, offset: float,
    aborted: bool,
) -> dict[str, Any]:
    def sim(t: float | None) -> float | None:
        return None if t is None else round(t + offset, 3)

    touchdowns = fa.events_of("touchdown")
    crashes = fa.events_of("crash")
    faults = fa.events_of("fault")
    onset = faults[0].t_s if faults else None
    first_touch = touchdowns[0] if touchdowns else None
    states = np.array(truth.state) if truth.state else np.zeros((0, 12))
    final = states[-1] if len(states) else np.zeros(12)
    tilt = np.arccos(np.clip(np.cos(states[:, S.ROLL]) * np.cos(states[:, S.PITCH]), -1, 1)) if len(states) else []
    touchdown_speed = float(first_touch.data["speed_mps"]) if first_touch else None
    if aborted:
        outcome = "aborted"
    elif crashes:
        outcome = "crashed"
    elif result.outcome == "landed" and first_touch is not None:
        outcome = "landed"
    else:
        outcome = "fallback"
    engaged = sim(result.engaged_s)
    touchdown = round(first_touch.t_s, 3) if first_touch else None
    limits = list(result.plan.request.motor_limits) if result.plan else None
    flown = spec.true_vehicle or vehicle
    return {
        "schema": SCHEMA,
        "outcome": outcome,
        "reason": result.reason,
        "profile": vehicle.name,
        "cost": spec.cost,
        "seed": spec.seed,
        "motor_limits": list(spec.motor_limits),
        "law": spec.law,
        "start_m": list(spec.start_enu_m),
        "target_m": [0.0, 0.0, 0.0],
        "fault_onset_s": onset,
        "detected_s": sim(result.detected_s),
        "detection_latency_s": None if onset is None or result.detected_s is None
        else round(result.detected_s + offset - onset, 3),
        "estimated_motor_limits": limits,
        "yaw_level": result.yaw_level,
        "planning_time_s": result.planning_time_s,
        "engaged_s": engaged,
        "touchdown_s": touchdown,
        "landing_time_s": None if engaged is None or touchdown is None else round(touchdown - engaged, 3),
        "touchdown_speed_mps": touchdown_speed,
        "landing_error_m": round(math.hypot(final[S.X], final[S.Y]), 3) if len(states) else None,
        "max_tilt_rad": round(float(np.max(tilt)), 4) if len(states) else None,
        "setpoint_interval_p99_s": None if math.isnan(result.setpoint_interval_p99_s)
        else round(result.setpoint_interval_p99_s, 4),
        "setpoints_sent": result.setpoints_sent,
        "replans": result.replans,
        "params_restored": result.params_restored,
        "crash": bool(crashes),
        # what the service itself saw of the contact (it trusts neither PX4's landed state nor its altitude)
        "contact_noticed_s": sim(result.touchdown_s),
        "contact_lag_s": None if result.touchdown_s is None or touchdown is None
        else round(result.touchdown_s + offset - touchdown, 3),
        "contact_cue": result.contact_cue,
        "touchdown_horizontal_speed_mps": float(first_touch.data.get("horizontal_speed_mps", 0.0))
        if first_touch else None,
        "reengaged": result.reengaged,
        # the vehicle as flown against what the service measured before the fault (None: no estimate yet)
        "true_thrust_to_weight": round(flown.max_thrust_n * float(np.mean(spec.prop_thrust_scales)) / flown.weight_n,
                                       4),
        "calibration": None if result.calibration is None else result.calibration.to_dict(),
        "states": [
            {"t_s": round(t.t_s + offset, 3), "state": t.new.value, "reason": t.reason} for t in result.transitions
        ],
    }


def landed_safely(summary: dict[str, Any], touchdown_limit_mps: float) -> bool:
    speed, error = summary["touchdown_speed_mps"], summary["landing_error_m"]
    return (
        summary["outcome"] == "landed" and speed is not None and speed <= touchdown_limit_mps
        and error is not None and error <= 1.0
    )


def plot_demo(outcome: DemoOutcome, path: Path, flight: FlightLog | None = None) -> None:
    """Planned vs flown path, altitude, thrust (planned and flown), per-motor effectiveness and the state
    timeline; ``flight`` (the service's flight record) adds the flown setpoints."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s, truth, res = outcome.summary, outcome.truth, outcome.result
    t = np.array(truth.t_s)
    x = np.array(truth.state)
    fig, ax = plt.subplots(2, 3, figsize=(15, 8))
    ax_xy, ax_z, ax_v = ax[0]
    ax_thr, ax_eff, ax_st = ax[1]
    ax_xy.plot(x[:, S.X], x[:, S.Y], label="flown (truth)")
    if res.plan is not None:
        p = res.plan.trajectory.position_m
        ax_xy.plot(p[:, 0], p[:, 1], "--", label="planned")
        tp = res.plan.trajectory.t_s + (res.plan_start_s or 0.0) + outcome.sim_offset_s
        ax_z.plot(tp, p[:, 2], "--", label="planned")
        ax_thr.plot(tp, res.plan.trajectory.thrust_n, "--", label="planned u_z [N]")
    ax_xy.plot([0], [0], "kx", label="landing site")
    ax_xy.set(xlabel="x east [m]", ylabel="y north [m]", title="path")
    ax_xy.axis("equal")
    ax_xy.legend()
    ax_z.plot(t, x[:, S.Z], label="flown")
    ax_z.set(xlabel="t [s]", ylabel="z up [m]", title="altitude")
    ax_z.legend()
    ax_v.plot(t, np.linalg.norm(x[:, S.VX : S.VZ + 1], axis=1), label="speed")
    ax_v.plot(t, x[:, S.VZ], label="vz")
    ax_v.plot(t, np.degrees(x[:, S.R]) / 100.0, label="yaw rate / 100 [deg/s]")
    ax_v.set(xlabel="t [s]", title=f"velocity (touchdown {s['touchdown_speed_mps'] or float('nan'):.2f} m/s)")
    ax_v.legend()
    ax_thr.axhline(outcome.weight_n, color="grey", lw=0.5, label="weight [N]")
    ax_thr.set(xlabel="t [s]", ylabel="N", title="collective thrust")
    handles, labels = ax_thr.get_legend_handles_labels()
    if flight is not None and flight.setpoints:
        ax_sp = ax_thr.twinx()
        sp_t = np.array([r["t_s"] for r in flight.setpoints]) + outcome.sim_offset_s
        flown = ax_sp.plot(sp_t, [r["thrust"] for r in flight.setpoints], color="C3", lw=0.8,
                           label="flown setpoint (normalized, right axis)")
        ax_sp.set(ylabel="normalized thrust", ylim=(0.0, 1.0))
        handles, labels = [*handles, *flown], [*labels, flown[0].get_label()]
    ax_thr.legend(handles, labels, fontsize="small")
    eff = np.array(truth.effectiveness)
    for i in range(eff.shape[1]):
        ax_eff.plot(t, eff[:, i], color=f"C{i}", ls=MOTOR_LINE_STYLES[i % len(MOTOR_LINE_STYLES)], lw=2.0,
                    label=f"motor {i + 1} (truth)")
    if s["estimated_motor_limits"] and s["detected_s"] is not None:
        for i, e in enumerate(s["estimated_motor_limits"]):  # nothing was estimated before the detection
            if e < 1.0:
                ax_eff.hlines(e, s["detected_s"], t[-1], ls=":", color=f"C{i}", label=f"motor {i + 1} planned with")
    ax_eff.set(xlabel="t [s]", ylim=(0, 1.05), title="motor effectiveness")
    ax_eff.legend(fontsize="small")
    names = [st["state"] for st in s["states"]]
    times = [st["t_s"] for st in s["states"]]
    ax_st.step([0.0, *times], [0, *range(1, len(names) + 1)], where="post")
    ax_st.set_yticks(range(len(names) + 1), ["MONITOR", *names])
    ax_st.set(xlabel="t [s]", title="service state")
    fig.suptitle(f"companion demo: {s['profile']} motor limits {s['motor_limits']} -> {s['outcome']}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
