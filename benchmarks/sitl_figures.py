"""PX4-alone figures from real PX4 SITL (SIH set to the profile), for calibrating the fake autopilot.

Scripted on the GCS link, judged on SIH's ground truth (HIL_STATE_QUATERNION, ~100 Hz):
- one weak motor from 20 m in Hold (caps 0.6 / 0.5 / 0.4, scale 0.8): sink rate 1 s and 2 s after the fault,
  time to ground, impact speed, max tilt, spin rate, motor outputs (PWM) and ESC rpm 1 s after the fault,
  PX4's altitude / vertical-speed estimate error during the descent and at contact, land-detector lag;
- the same with PX4's yaw feedback zeroed 1 s before the fault (caps 0.6 / 0.5): spin rate, altitude change;
- an offboard attitude step from level hover (20 deg roll, -10 deg pitch, +45 deg yaw), on PX4's attitude
  estimate: time to 90 % of the roll, the largest error per axis 1-2 s after the step, the yaw overshoot; and
  how far that estimate was off the truth meanwhile;
- a healthy flight: hover PWM and rpm, HEARTBEAT latency of DO_SET_MODE Hold and Land, land detector after a
  normal LAND (contact -> ON_GROUND, -> disarm), ESC_STATUS / ACTUATOR_OUTPUT_STATUS inter-arrival and value
  steps on the onboard link at the default rate and after SET_MESSAGE_INTERVAL 50 Hz; in the hover, the
  accelerometer and gyro noise of HIGHRES_IMU on the onboard link (what a companion's MAVSDK ``Telemetry.imu``
  reads) and the truth's tilt (max and standard deviation of roll and pitch).

Usage: ``COMPANION_PX4_BIN=.../bin/px4 python benchmarks/sitl_figures.py [--instance 1] [--out FILE]``
(about 8 min of real time). Writes JSON (``companion.sitl_figures/1``) with the commands and PX4's version;
``--merge --only NAME`` re-runs one experiment into an existing file.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import math
import random
import shlex
import statistics
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from companion.errors import CompanionError, LinkError
from companion.frames import quat_from_euler
from companion.profile import Vehicle
from companion.sitl import analysis, fidelity
from companion.sitl.bench import add_profile_option, open_lab
from companion.sitl.gcs import GcsLink
from companion.sitl.params import sitl_params
from companion.sitl.process import onboard_listen_port, onboard_remote_port
from companion.sitl.recording import EscSample, OutputsSample, Series, TruthSample, Vec3, between
from companion.sitl.session import (
    MSG_ACTUATOR_OUTPUT_STATUS,
    MSG_ESC_STATUS,
    STOCK_SIH,
    YAW_FEEDBACK_PARAMS,
    Fault,
    FaultLaw,
    Px4Mode,
    SitlSession,
)

log = logging.getLogger("sitl_figures")

SCHEMA = "companion.sitl_figures/1"
ALTITUDE_M = 20.0
WEAK_MOTOR = 2
SETTLE_S = 5.0  # in Hold before anything is measured
HOVER_WINDOW_S = 3.0
AFTER_FAULT_S = 1.0
SAMPLE_HALF_WINDOW_S = 0.1
OBSERVE_S = 15.0  # after a fault without contact
AFTER_CONTACT_S = 8.0  # wait for ON_GROUND / disarm after a crash
YAW_ZERO_LEAD_S = 1.0
STREAM_WINDOW_S = 6.0
STREAM_RATE_HZ = 50.0
MODE_REPEATS = 4
MODE_DWELL_S = 2.5  # plus a random fraction of a second: commands land at a random phase of the 1 Hz heartbeat
LAND_TIMEOUT_S = 60.0
MODE_PHASE_SEED = 1
OFFBOARD_RATE_HZ = 50.0
OFFBOARD_PRESTREAM_S = 1.0
OFFBOARD_VZ_GAIN = 0.08  # normalized thrust per m/s of vertical-speed error
OFFBOARD_DESCENT_MPS = 1.0
OFFBOARD_FINAL_HEIGHT_M = 2.0
OFFBOARD_FINAL_MPS = 0.3
OFFBOARD_GROUND_HOVER_S = 15.0
OFFBOARD_IDLE_WAIT_S = 10.0
FAULTS: dict[str, Fault] = {
    "cap 0.6": Fault(WEAK_MOTOR, 0.6),
    "cap 0.5": Fault(WEAK_MOTOR, 0.5),
    "cap 0.4": Fault(WEAK_MOTOR, 0.4),
    "scale 0.8": Fault(WEAK_MOTOR, 0.8, FaultLaw.SCALE),
}
YAW_ZEROED = ("cap 0.6", "cap 0.5")


def _r(x: float | None, digits: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, digits)


def _mean_outputs(samples: list[OutputsSample], t_s: float, half_s: float = SAMPLE_HALF_WINDOW_S) -> list[float | None]:
    window = between(samples, t_s - half_s, t_s + half_s)
    return [_r(statistics.fmean(s.values[i] for s in window), 1) if window else None for i in range(4)]


def _mean_rpm(samples: list[EscSample], t_s: float, half_s: float = SAMPLE_HALF_WINDOW_S) -> list[float | None]:
    window = between(samples, t_s - half_s, t_s + half_s)
    return [_r(statistics.fmean(s.rpm[i] for s in window), 0) if window else None for i in range(4)]


def _airborne_in_hold(session: SitlSession, vehicle: Vehicle) -> None:
    session.configure(vehicle)
    session.link.set_message_rate(MSG_ESC_STATUS, STREAM_RATE_HZ)
    session.arm()
    session.takeoff(ALTITUDE_M)
    session.set_mode(Px4Mode.HOLD)
    time.sleep(SETTLE_S)


def _vd_at(truth: list[Any], t_s: float) -> float | None:
    s = analysis.at(truth, t_s)
    return None if s is None else _r(s.velocity_ned_mps[2], 2)


def weak_motor(session: SitlSession, vehicle: Vehicle, fault: Fault, zero_yaw: bool) -> dict[str, Any]:
    """PX4 alone (Hold) with one weak motor from 20 m; optionally with yaw feedback zeroed 1 s before."""
    _airborne_in_hold(session, vehicle)
    rec = session.link.recording
    t_hover = time.time()
    hover_out = _mean_outputs(rec.outputs.snapshot(), t_hover - HOVER_WINDOW_S / 2, HOVER_WINDOW_S / 2)
    if zero_yaw:
        session.link.set_params(dict.fromkeys(YAW_FEEDBACK_PARAMS, 0.0))
        time.sleep(YAW_ZERO_LEAD_S)
    t_fault = session.inject(fault)
    deadline = time.time() + OBSERVE_S
    contact = None
    while time.time() < deadline:
        session.px4.check_alive()
        contact = analysis.first_contact(rec.truth.snapshot(), t_fault)
        if contact is not None:
            break
        time.sleep(0.1)
    if contact is not None:
        time.sleep(AFTER_CONTACT_S)
    truth = rec.truth.snapshot()
    end_s = contact.t_s if contact is not None else time.time()
    h0 = analysis.at(truth, t_fault)
    h_end = analysis.at(truth, end_s)
    out: dict[str, Any] = {
        "fault": {"motor": fault.motor, "efficiency": fault.efficiency, "law": fault.law.name.lower()},
        "yaw_feedback_zeroed": zero_yaw,
        "hover_outputs_pwm": hover_out,
        "sink_mps_at_1s": _vd_at(truth, t_fault + 1.0),
        "sink_mps_at_2s": _vd_at(truth, t_fault + 2.0),
        "max_sink_mps": _r(max((s.velocity_ned_mps[2] for s in between(truth, t_fault, end_s)), default=math.nan), 2),
        "time_to_ground_s": None if contact is None else _r(contact.t_s - t_fault, 2),
        "impact_vertical_mps": None if contact is None else _r(contact.vertical_mps, 2),
        "impact_horizontal_mps": None if contact is None else _r(contact.horizontal_mps, 2),
        "altitude_change_m": None if h0 is None or h_end is None
        else _r(analysis.height_m(h_end) - analysis.height_m(h0), 2),
        "observed_s": _r(end_s - t_fault, 2),
        "max_tilt_deg": _r(math.degrees(analysis.max_tilt_rad(truth, t_fault, end_s)), 1),
        "max_spin_dps": _r(math.degrees(analysis.max_yaw_rate_radps(truth, t_fault, end_s)), 0),
        "mean_spin_dps_last_1s": _r(math.degrees(analysis.mean_yaw_rate_radps(truth, end_s - 1.0, end_s)), 0),
        "outputs_pwm_at_1s": _mean_outputs(rec.outputs.snapshot(), t_fault + AFTER_FAULT_S),
        "esc_rpm_at_1s": _mean_rpm(rec.esc.snapshot(), t_fault + AFTER_FAULT_S),
    }
    err = analysis.estimate_error(rec.estimate.snapshot(), truth, t_fault, end_s)
    if err is not None:
        out["px4_max_altitude_error_m"] = _r(err.max_altitude_error_m, 2)
        out["px4_max_vertical_speed_error_mps"] = _r(err.max_vertical_speed_error_mps, 2)
    if contact is not None:
        out["px4_altitude_error_at_contact_m"] = _r(analysis.altitude_error_at(rec, contact.t_s - 0.05), 2)
        landed = analysis.first_landed(rec.landed.snapshot(), contact.t_s)
        disarmed = analysis.first_disarmed(rec.status.snapshot(), contact.t_s)
        out["contact_to_on_ground_s"] = None if landed is None else _r(landed - contact.t_s, 2)
        out["contact_to_disarm_s"] = None if disarmed is None else _r(disarmed - contact.t_s, 2)
    return out


def _stream_stats(times: list[float], values: list[tuple[float, ...]]) -> dict[str, Any]:
    if len(times) < 2:
        return {"samples": len(times)}
    gaps = sorted(b - a for a, b in itertools.pairwise(times))
    steps = sorted({abs(b[i] - a[i]) for a, b in itertools.pairwise(values) for i in range(4)} - {0.0})
    return {
        "samples": len(times),
        "rate_hz": _r((len(times) - 1) / (times[-1] - times[0]), 1),
        "interval_p50_ms": _r(1e3 * gaps[len(gaps) // 2], 1),
        "interval_p90_ms": _r(1e3 * gaps[int(0.9 * (len(gaps) - 1))], 1),
        "interval_max_ms": _r(1e3 * gaps[-1], 1),
        "smallest_value_step": _r(steps[0], 4) if steps else None,
    }


def _streams(onboard: GcsLink, t0_s: float, t1_s: float) -> dict[str, Any]:
    rec = onboard.recording
    esc = between(rec.esc.snapshot(), t0_s, t1_s)
    outs = between(rec.outputs.snapshot(), t0_s, t1_s)
    return {"ESC_STATUS": _stream_stats([s.t_s for s in esc], [s.rpm for s in esc]),
            "ACTUATOR_OUTPUT_STATUS": _stream_stats([s.t_s for s in outs], [s.values for s in outs])}


@dataclass(frozen=True)
class ImuSample:
    """HIGHRES_IMU: specific force [m/s^2] and angular rate [rad/s], body FRD."""

    t_s: float
    accel_mps2: Vec3
    gyro_radps: Vec3


class ImuLink(GcsLink):
    """A GCS link that also keeps PX4's HIGHRES_IMU samples."""

    def __init__(self, port: int, bind_port: int = 0) -> None:
        super().__init__(port, bind_port=bind_port)
        self.imu: Series[ImuSample] = Series()
        self._handlers["HIGHRES_IMU"] = self._on_imu

    def _on_imu(self, msg: Any, t_s: float) -> None:
        self.imu.append(ImuSample(t_s, (msg.xacc, msg.yacc, msg.zacc), (msg.xgyro, msg.ygyro, msg.zgyro)))


def _std(values: list[float]) -> float | None:
    return statistics.pstdev(values) if len(values) > 1 else None


def hover_noise(imu: list[ImuSample], truth: list[TruthSample]) -> dict[str, Any]:
    """Per-axis noise of the IMU samples and the truth's tilt over one hover window."""
    out: dict[str, Any] = {"imu_samples": len(imu)}
    if len(imu) > 1:
        out["imu_rate_hz"] = _r((len(imu) - 1) / (imu[-1].t_s - imu[0].t_s), 1)
        out["accel_mean_mps2"] = [_r(statistics.fmean(s.accel_mps2[i] for s in imu), 3) for i in range(3)]
        out["accel_std_mps2"] = [_r(_std([s.accel_mps2[i] for s in imu]), 3) for i in range(3)]
        out["gyro_std_radps"] = [_r(_std([s.gyro_radps[i] for s in imu]), 4) for i in range(3)]
    if len(truth) > 1:
        out["max_tilt_deg"] = _r(math.degrees(max(analysis.tilt_rad(s) for s in truth)), 2)
        out["tilt_std_deg"] = [_r(math.degrees(_std([s.euler_rad[i] for s in truth]) or 0.0), 2) for i in range(2)]
    return out


def _mode_latency(session: SitlSession, mode: Px4Mode) -> dict[str, float | None]:
    t_sent = session.set_mode(mode)
    ack = session.link.ack_time(176)
    seen = session.wait_mode(mode, 5.0)
    return {"ack_s": None if ack is None else _r(ack - t_sent, 3), "heartbeat_s": _r(seen - t_sent, 3)}


def healthy(session: SitlSession, vehicle: Vehicle, instance: int) -> dict[str, Any]:
    _airborne_in_hold(session, vehicle)
    rec = session.link.recording
    t = time.time()
    out: dict[str, Any] = {
        "hover_outputs_pwm": _mean_outputs(rec.outputs.snapshot(), t - HOVER_WINDOW_S / 2, HOVER_WINDOW_S / 2),
        "hover_rpm": _mean_rpm(rec.esc.snapshot(), t - HOVER_WINDOW_S / 2, HOVER_WINDOW_S / 2),
    }
    onboard = ImuLink(onboard_listen_port(instance), bind_port=onboard_remote_port(instance))
    with onboard:
        onboard.connect(10.0)
        t0 = time.time()
        time.sleep(STREAM_WINDOW_S)
        t1 = time.time()
        out["onboard_default"] = _streams(onboard, t0, t1)
        out["hover_noise"] = hover_noise(between(onboard.imu.snapshot(), t0, t1), between(rec.truth.snapshot(), t0, t1))
        onboard.set_message_rate(MSG_ESC_STATUS, STREAM_RATE_HZ)
        onboard.set_message_rate(MSG_ACTUATOR_OUTPUT_STATUS, STREAM_RATE_HZ)
        time.sleep(1.0)
        t0 = time.time()
        time.sleep(STREAM_WINDOW_S)
        out["onboard_50hz"] = _streams(onboard, t0, time.time())
    latencies: dict[str, list[dict[str, float | None]]] = {"land_default_hb": [], "hold_default_hb": []}
    rng = random.Random(MODE_PHASE_SEED)
    for _ in range(MODE_REPEATS):
        latencies["land_default_hb"].append(_mode_latency(session, Px4Mode.LAND))
        time.sleep(MODE_DWELL_S + rng.random())
        latencies["hold_default_hb"].append(_mode_latency(session, Px4Mode.HOLD))
        time.sleep(MODE_DWELL_S + rng.random())
    out["mode_switch"] = latencies
    t_land = session.set_mode(Px4Mode.LAND)
    session.wait_truth(lambda s: analysis.height_m(s) <= analysis.CONTACT_HEIGHT_M, LAND_TIMEOUT_S, "LAND")
    disarmed = session.wait_disarmed(t_land, LAND_TIMEOUT_S)
    contact = analysis.first_contact(rec.truth.snapshot(), t_land)
    if contact is not None:
        landed = analysis.first_landed(rec.landed.snapshot(), contact.t_s)
        out["land_mode"] = {
            "touchdown_vertical_mps": _r(contact.vertical_mps, 2),
            "contact_to_on_ground_s": None if landed is None else _r(landed - contact.t_s, 2),
            "contact_to_disarm_s": None if disarmed is None else _r(disarmed - contact.t_s, 2),
            "px4_altitude_error_at_contact_m": _r(analysis.altitude_error_at(rec, contact.t_s - 0.05), 2),
        }
    return out


class _AttitudeStream(threading.Thread):
    """Attitude setpoints at 50 Hz (level at ``yaw_rad`` until :meth:`set_attitude`) with a thrust from
    ``thrust_fn`` (re-read every cycle)."""

    def __init__(self, link: GcsLink, yaw_rad: float, thrust_fn: Callable[[], float]) -> None:
        super().__init__(name="offboard-setpoints", daemon=True)
        self.set_attitude((0.0, 0.0, yaw_rad))
        self._link = link
        self.thrust_fn = thrust_fn
        self._halt = threading.Event()

    def set_attitude(self, euler_rad: tuple[float, float, float]) -> None:
        q = quat_from_euler(list(euler_rad))
        self._q = (float(q[0]), float(q[1]), float(q[2]), float(q[3]))

    def run(self) -> None:
        while not self._halt.wait(1.0 / OFFBOARD_RATE_HZ):
            self._link.send_attitude_target(self._q, min(max(self.thrust_fn(), 0.0), 1.0))

    def stop(self) -> None:
        self._halt.set()
        self.join(2.0)


def offboard(session: SitlSession, vehicle: Vehicle) -> dict[str, Any]:
    """Offboard attitude setpoints from a GCS-link script: engage latency, a slow descent on the truth, and what
    PX4's land detector does on the ground with hover thrust, then with zero thrust."""
    _airborne_in_hold(session, vehicle)
    rec = session.link.recording
    hover = session.link.get_param("MPC_THR_HOVER")
    target = {"vd": 0.0}

    def thrust() -> float:  # vertical-speed P loop on the truth (lab only: the service flies on PX4's estimate)
        s = rec.truth.latest()
        return hover if s is None else hover + OFFBOARD_VZ_GAIN * (s.velocity_ned_mps[2] - target["vd"])

    stream = _AttitudeStream(session.link, session.truth().euler_rad[2], thrust)
    stream.start()
    out: dict[str, Any] = {}
    try:
        time.sleep(OFFBOARD_PRESTREAM_S)
        t_sent = session.set_mode(Px4Mode.OFFBOARD)
        ack = session.link.ack_time(176)
        seen = session.wait_mode(Px4Mode.OFFBOARD, 5.0)
        out["engage_ack_s"] = None if ack is None else _r(ack - t_sent, 3)
        out["engage_heartbeat_s"] = _r(seen - t_sent, 3)
        t_descent = time.time()
        target["vd"] = OFFBOARD_DESCENT_MPS
        session.wait_truth(lambda s: analysis.height_m(s) < OFFBOARD_FINAL_HEIGHT_M, LAND_TIMEOUT_S, "descent")
        target["vd"] = OFFBOARD_FINAL_MPS
        session.wait_truth(lambda s: analysis.height_m(s) <= analysis.CONTACT_HEIGHT_M, LAND_TIMEOUT_S, "contact")
        contact = analysis.first_contact(rec.truth.snapshot(), t_descent)
        assert contact is not None
        out["touchdown_vertical_mps"] = _r(contact.vertical_mps, 2)
        out["px4_altitude_error_at_contact_m"] = _r(analysis.altitude_error_at(rec, contact.t_s - 0.05), 2)
        stream.thrust_fn = lambda: hover
        time.sleep(OFFBOARD_GROUND_HOVER_S)
        landed = analysis.first_landed(rec.landed.snapshot(), contact.t_s)
        out["hover_thrust_on_ground_s"] = OFFBOARD_GROUND_HOVER_S
        out["hover_thrust_on_ground_to_on_ground_s"] = None if landed is None else _r(landed - contact.t_s, 2)
        t_idle = time.time()
        stream.thrust_fn = lambda: 0.0
        deadline = time.time() + OFFBOARD_IDLE_WAIT_S
        while time.time() < deadline and analysis.first_landed(rec.landed.snapshot(), t_idle) is None:
            time.sleep(0.05)
        landed = analysis.first_landed(rec.landed.snapshot(), t_idle)
        out["zero_thrust_to_on_ground_s"] = None if landed is None else _r(landed - t_idle, 2)
        disarmed = analysis.first_disarmed(rec.status.snapshot(), t_idle)
        out["zero_thrust_to_disarm_s"] = None if disarmed is None else _r(disarmed - t_idle, 2)
    finally:
        stream.stop()
    return out


def attitude_step(session: SitlSession, vehicle: Vehicle) -> dict[str, Any]:
    """Offboard attitude step from level hover (:data:`companion.sitl.fidelity.STEP_DEG` about the hover's yaw,
    thrust raised by 1 / (cos roll cos pitch)): how fast and how well PX4's attitude loop follows, judged on PX4's
    own attitude estimate (ATTITUDE; what the loop tracks), and how far that estimate was off the truth."""
    _airborne_in_hold(session, vehicle)
    rec = session.link.recording
    hover = session.link.get_param("MPC_THR_HOVER")
    estimate = rec.attitude.latest()
    if estimate is None:
        raise LinkError("no ATTITUDE received")
    yaw0 = estimate.euler_rad[2]
    thrust = {"value": hover}
    stream = _AttitudeStream(session.link, yaw0, lambda: thrust["value"])
    stream.start()
    try:
        time.sleep(OFFBOARD_PRESTREAM_S)
        session.set_mode(Px4Mode.OFFBOARD)
        session.wait_mode(Px4Mode.OFFBOARD, 5.0)
        time.sleep(fidelity.STEP_SETTLE_S)
        target = fidelity.step_target_rad(yaw0)
        thrust["value"] = fidelity.step_thrust(hover)
        stream.set_attitude(target)
        t_step = time.time()
        time.sleep(fidelity.STEP_OBSERVE_S)
        stream.set_attitude((0.0, 0.0, yaw0))
        thrust["value"] = hover
        time.sleep(fidelity.STEP_SETTLE_S)
    finally:
        stream.stop()
    attitude = between(rec.attitude.snapshot(), t_step, t_step + fidelity.STEP_OBSERVE_S)
    out = fidelity.step_response([(s.t_s - t_step, s.euler_rad) for s in attitude], target)
    truth = rec.truth.snapshot()
    errors = [(s, analysis.at(truth, s.t_s)) for s in attitude]
    tilt = [max(abs(s.euler_rad[i] - g.euler_rad[i]) for i in range(2)) for s, g in errors if g]
    yaw = [abs(math.remainder(s.euler_rad[2] - g.euler_rad[2], math.tau)) for s, g in errors if g]
    out["estimate_max_tilt_error_deg"] = math.degrees(max(tilt)) if tilt else None
    out["estimate_max_yaw_error_deg"] = math.degrees(max(yaw)) if yaw else None
    return {k: _r(v) for k, v in out.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--instance", type=int, default=1)
    add_profile_option(parser)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "data" / "sitl_figures.json")
    parser.add_argument("--merge", action="store_true", help="update the experiments of an existing --out file")
    names = ["healthy", "offboard", "attitude step", *FAULTS, *(f"{k} yaw zeroed" for k in YAW_ZEROED)]
    parser.add_argument("--only", choices=names, action="append", help="run only these experiments")
    args = parser.parse_args()
    lab = open_lab(args)
    if lab is None:
        return 2
    build, vehicle = lab
    command = "COMPANION_PX4_BIN=<build>/bin/px4 python " + shlex.join(["benchmarks/sitl_figures.py", *sys.argv[1:]])
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "commands": [command],
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "profile": vehicle.name,
        "px4_params": {k: _r(float(v), 6) for k, v in sitl_params(vehicle).items()},
        "start": {"altitude_m": ALTITUDE_M, "mode": "Hold", "weak_motor": WEAK_MOTOR},
        "experiments": {},
    }
    if args.merge and args.out.exists():
        old = json.loads(args.out.read_text())
        old["commands"] = [*old.get("commands", []), command]
        old["created_utc"] = doc["created_utc"]
        old.pop("px4_version", None)
        doc = old
    experiments: list[tuple[str, Any]] = [("healthy", lambda s: healthy(s, vehicle, args.instance))]
    experiments += [(name, lambda s, f=f: weak_motor(s, vehicle, f, False)) for name, f in FAULTS.items()]
    experiments += [("offboard", lambda s: offboard(s, vehicle))]
    experiments += [("attitude step", lambda s: attitude_step(s, vehicle))]
    experiments += [(f"{name} yaw zeroed", lambda s, f=FAULTS[name]: weak_motor(s, vehicle, f, True))
                    for name in YAW_ZEROED]
    for name, run in experiments:
        if args.only and name not in args.only:
            continue
        print(f"{name} ...", file=sys.stderr, flush=True)
        try:
            with SitlSession(build, args.instance) as session:
                if "px4_version" not in doc:
                    session.link.request_message(148)  # AUTOPILOT_VERSION
                    session.link.wait_for(lambda: session.link.version is not None, 5.0, "AUTOPILOT_VERSION")
                    major, minor, patch, git = session.link.version or (0, 0, 0, "")
                    doc["px4_version"] = f"v{major}.{minor}.{patch} (git {git[:10]})"
                if not session.can_degrade_motors():
                    doc["experiments"][name] = {"skipped": STOCK_SIH}
                    continue
                doc["experiments"][name] = run(session)
        except CompanionError as e:
            doc["experiments"][name] = {"error": str(e)}
        print(json.dumps(doc["experiments"][name]), file=sys.stderr, flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
