"""How well the fake autopilot predicts PX4 SITL: the same PX4-alone scenarios, metric by metric.

The SITL figures are measured by ``benchmarks/sitl_figures.py`` (stored in ``benchmarks/data/sitl_figures.json``).
The fake flies each scenario in this process: spawned at 20 m in Hold over home, the weak motor set through its
Python API after a settle time (PX4's yaw feedback zeroed 1 s before where the scenario says so), the true state
sampled every 10 ms on the fake's clock. The healthy hover compares the noise of the accelerometer and gyro in
HIGHRES_IMU (what a companion's MAVSDK ``Telemetry.imu`` reads, 50 Hz on PX4's onboard link) and the truth's
tilt over the same window as SITL's. Under :func:`companion.sim.virtual_time.run_virtual` a scenario takes a
few seconds of CPU; ``benchmarks/fake_vs_sitl.py`` prints the table and a default-run test keeps the fake from
drifting away from the stored figures.
"""

from __future__ import annotations

import asyncio
import math
import statistics
from typing import Any

from companion.frames import quat_from_euler
from companion.profile import Vehicle
from companion.sim import FakeAutopilot, FakeConfig, FlightMode
from companion.sim.commander import OffboardSetpoint
from companion.sim.controller import AttitudeTarget
from companion.sim.vehicle import hover_command
from companion.sitl import analysis
from companion.sitl.recording import TruthSample, Vec3
from companion.sitl.session import YAW_FEEDBACK_PARAMS

ALTITUDE_M = 20.0
SETTLE_S = 3.0
YAW_ZERO_LEAD_S = 1.0
SAMPLE_S = 0.01
OBSERVE_S = 15.0
REL_TARGET = 0.2
HOVER_WINDOW_S = 6.0  # benchmarks/sitl_figures.py: STREAM_WINDOW_S, the first window on the onboard link
IMU_RATE_HZ = 50.0  # PX4's HIGHRES_IMU on the onboard link
ABS_TARGET = {"s": 0.2, "mps": 0.2, "m": 0.2, "deg": 2.0, "dps": 10.0, "pwm": 20.0, "rpm": 50.0, "mps2": 0.1,
              "radps": 0.01}
AXES = "xyz"
HOVER_METRICS = (
    *((f"accel_std_{a}_mps2", "mps2") for a in AXES),
    *((f"gyro_std_{a}_radps", "radps") for a in AXES),
    ("max_tilt_deg", "deg"),
)
METRICS = (  # (key in the figures, unit)
    ("sink_mps_at_1s", "mps"),
    ("sink_mps_at_2s", "mps"),
    ("time_to_ground_s", "s"),
    ("impact_vertical_mps", "mps"),
    ("altitude_change_m", "m"),
    ("max_tilt_deg", "deg"),
    ("max_spin_dps", "dps"),
    ("mean_spin_dps_last_1s", "dps"),
    ("weak_motor_pwm_at_1s", "pwm"),
    ("weak_motor_rpm_at_1s", "rpm"),
    ("healthy_motors_pwm_at_1s", "pwm"),
)


def _truth(t_s: float, fake: FakeAutopilot) -> TruthSample:
    s = fake.ned_state()
    return TruthSample(t_s, (s.pos[0], s.pos[1], s.pos[2]), (s.vel[0], s.vel[1], s.vel[2]),
                       (s.euler[0], s.euler[1], s.euler[2]), (s.rates[0], s.rates[1], s.rates[2]))


STEP_DEG = (20.0, -10.0, 45.0)  # offboard attitude step: roll, pitch, yaw change from level hover
STEP_SETTLE_S = 2.0
STEP_OBSERVE_S = 3.0
STEP_RISE_FRACTION = 0.9
STEP_LATE_WINDOW_S = (1.0, 2.0)  # where the errors are judged
SETPOINT_RATE_HZ = 50.0
STEP_METRICS = (
    ("roll_90pct_s", "s"),
    ("max_roll_error_1_2s_deg", "deg"),
    ("max_pitch_error_1_2s_deg", "deg"),
    ("max_yaw_error_1_2s_deg", "deg"),
    ("yaw_overshoot_deg", "deg"),
    ("estimate_max_tilt_error_deg", "deg"),  # the attitude estimate against the truth during the step
    ("estimate_max_yaw_error_deg", "deg"),
)
FAKE_ATTITUDE_ESTIMATE_ERROR_DEG = 0.0  # the fake's attitude estimate is the truth (estimator.py: no attitude error)


def step_target_rad(yaw0_rad: float) -> Vec3:
    r, p, y = (math.radians(v) for v in STEP_DEG)
    return (r, p, yaw0_rad + y)


def step_thrust(hover: float) -> float:
    """The step's collective thrust: PX4's attitude setpoint thrust is not tilt compensated."""
    r, p, _ = (math.radians(v) for v in STEP_DEG)
    return hover / (math.cos(r) * math.cos(p))


def _wrap_rad(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def step_response(attitude: list[tuple[float, Vec3]], target_rad: Vec3) -> dict[str, Any]:
    """Metrics of an attitude step from (time after the step, roll/pitch/yaw) samples of the autopilot's own
    attitude estimate: what its attitude loop tracks (PX4's EKF in SIH is off the truth by ~1 deg of tilt and
    up to ~5 deg of yaw, which is not the loop's doing)."""
    def error_deg(euler: Vec3, i: int) -> float:
        return math.degrees(_wrap_rad(euler[i] - target_rad[i]))

    rise = next((t for t, e in attitude if e[0] >= STEP_RISE_FRACTION * target_rad[0]), None)
    late = [e for t, e in attitude if STEP_LATE_WINDOW_S[0] <= t <= STEP_LATE_WINDOW_S[1]]
    yaw_sign = math.copysign(1.0, STEP_DEG[2])
    return {
        "roll_90pct_s": rise,
        "max_roll_error_1_2s_deg": max((abs(error_deg(e, 0)) for e in late), default=None),
        "max_pitch_error_1_2s_deg": max((abs(error_deg(e, 1)) for e in late), default=None),
        "max_yaw_error_1_2s_deg": max((abs(error_deg(e, 2)) for e in late), default=None),
        "yaw_overshoot_deg": max((max(0.0, yaw_sign * error_deg(e, 2)) for _, e in attitude), default=None),
    }


def _pwm(vehicle: Vehicle, command: float) -> float:
    return vehicle.pwm_min_us + min(max(command, 0.0), 1.0) * (vehicle.pwm_max_us - vehicle.pwm_min_us)


async def fake_scenario(vehicle: Vehicle, motor: int, efficiency: float, law: str, zero_yaw: bool) -> dict[str, Any]:
    cfg = FakeConfig(spawn_enu_m=(0.0, 0.0, ALTITUDE_M))
    async with FakeAutopilot(vehicle, cfg) as fake:
        await asyncio.sleep(SETTLE_S)
        if zero_yaw:
            for name in YAW_FEEDBACK_PARAMS:
                fake.set_param(name, 0.0)
            await asyncio.sleep(YAW_ZERO_LEAD_S)
        t0 = fake.sim_time_s
        fake.set_motor_limit(motor, efficiency, "scale" if law == "scale" else "cap")
        truth: list[TruthSample] = []
        motors_at_1s = None
        while fake.sim_time_s - t0 < OBSERVE_S:
            t = fake.sim_time_s - t0
            truth.append(_truth(t, fake))
            if motors_at_1s is None and t >= 1.0:
                motors_at_1s = fake.motors
            if len(truth) > 1 and analysis.height_m(truth[-1]) <= analysis.CONTACT_HEIGHT_M:
                break
            await asyncio.sleep(SAMPLE_S)
    contact = analysis.first_contact(truth, 0.0)
    end = contact.t_s if contact is not None else truth[-1].t_s
    at1, at2 = analysis.at(truth, 1.0), analysis.at(truth, 2.0)
    out: dict[str, Any] = {
        "sink_mps_at_1s": None if at1 is None else at1.velocity_ned_mps[2],
        "sink_mps_at_2s": None if at2 is None else at2.velocity_ned_mps[2],
        "time_to_ground_s": None if contact is None else contact.t_s,
        "impact_vertical_mps": None if contact is None else contact.vertical_mps,
        "altitude_change_m": analysis.height_m(analysis.at(truth, end) or truth[-1]) - analysis.height_m(truth[0]),
        "max_tilt_deg": math.degrees(analysis.max_tilt_rad(truth, 0.0, end)),
        "max_spin_dps": math.degrees(analysis.max_yaw_rate_radps(truth, 0.0, end)),
        "mean_spin_dps_last_1s": math.degrees(analysis.mean_yaw_rate_radps(truth, end - 1.0, end)),
    }
    if motors_at_1s is not None:
        i = motor - 1
        out["weak_motor_pwm_at_1s"] = _pwm(vehicle, motors_at_1s.commands[i])
        out["weak_motor_rpm_at_1s"] = motors_at_1s.rpm[i]
        others = [_pwm(vehicle, c) for k, c in enumerate(motors_at_1s.commands) if k != i]
        out["healthy_motors_pwm_at_1s"] = sum(others) / len(others)
    return out


def _std(values: list[float]) -> float:
    return statistics.pstdev(values)


async def fake_hover(vehicle: Vehicle) -> dict[str, Any]:
    """The fake hovering in Hold: its HIGHRES_IMU samples at PX4's onboard rate and its true tilt."""
    cfg = FakeConfig(spawn_enu_m=(0.0, 0.0, ALTITUDE_M))
    accel: list[tuple[float, float, float]] = []
    gyro: list[tuple[float, float, float]] = []
    tilt_rad = 0.0
    async with FakeAutopilot(vehicle, cfg) as fake:
        await asyncio.sleep(SETTLE_S)
        t0 = fake.sim_time_s
        while fake.sim_time_s - t0 < HOVER_WINDOW_S:
            msg = fake.telemetry.build("HIGHRES_IMU", fake.snapshot(fake.sim_time_s))
            assert msg is not None  # the fake always has an IMU sample
            accel.append((msg.xacc, msg.yacc, msg.zacc))
            gyro.append((msg.xgyro, msg.ygyro, msg.zgyro))
            tilt_rad = max(tilt_rad, analysis.tilt_rad(_truth(0.0, fake)))
            await asyncio.sleep(1.0 / IMU_RATE_HZ)
    out: dict[str, Any] = {"max_tilt_deg": math.degrees(tilt_rad)}
    for i, a in enumerate(AXES):
        out[f"accel_std_{a}_mps2"] = _std([s[i] for s in accel])
        out[f"gyro_std_{a}_radps"] = _std([s[i] for s in gyro])
    return out


async def fake_attitude_step(vehicle: Vehicle) -> dict[str, Any]:
    """The fake in OFFBOARD from level hover, given the attitude step at PX4's onboard setpoint rate."""
    cfg = FakeConfig(spawn_enu_m=(0.0, 0.0, ALTITUDE_M))
    hover = hover_command(vehicle)
    async with FakeAutopilot(vehicle, cfg) as fake:
        commander = fake.commander
        yaw0 = fake.ned_state().yaw

        def send(euler_rad: Vec3, thrust: float) -> None:
            q = quat_from_euler(list(euler_rad))
            target = AttitudeTarget((float(q[0]), float(q[1]), float(q[2]), float(q[3])), thrust)
            commander.set_offboard(OffboardSetpoint("attitude", fake.sim_time_s, attitude=target))

        async def stream(euler_rad: Vec3, thrust: float, duration_s: float,
                         attitude: list[tuple[float, Vec3]] | None = None) -> None:
            t0 = fake.sim_time_s
            while fake.sim_time_s - t0 < duration_s:
                send(euler_rad, thrust)
                if attitude is not None:  # the fake's attitude estimate is the truth
                    attitude.append((fake.sim_time_s - t0, fake.ned_state().euler))
                await asyncio.sleep(1.0 / SETPOINT_RATE_HZ)

        send((0.0, 0.0, yaw0), hover)
        commander.request_mode(FlightMode.OFFBOARD, fake.sim_time_s)
        await stream((0.0, 0.0, yaw0), hover, STEP_SETTLE_S)
        target = step_target_rad(yaw0)
        attitude: list[tuple[float, Vec3]] = []
        await stream(target, step_thrust(hover), STEP_OBSERVE_S, attitude)
    return {**step_response(attitude, target), "estimate_max_tilt_error_deg": FAKE_ATTITUDE_ESTIMATE_ERROR_DEG,
            "estimate_max_yaw_error_deg": FAKE_ATTITUDE_ESTIMATE_ERROR_DEG}


def sitl_hover_metrics(noise: dict[str, Any]) -> dict[str, Any]:
    """``healthy.hover_noise`` of the figures under the metric names of :data:`HOVER_METRICS`."""
    out: dict[str, Any] = {"max_tilt_deg": noise.get("max_tilt_deg")}
    for i, a in enumerate(AXES):
        for kind, unit in (("accel", "mps2"), ("gyro", "radps")):
            values = noise.get(f"{kind}_std_{unit}")
            out[f"{kind}_std_{a}_{unit}"] = None if values is None else values[i]
    return out


def sitl_metrics(exp: dict[str, Any]) -> dict[str, Any]:
    out = dict(exp)
    i = exp["fault"]["motor"] - 1
    pwm, rpm = exp.get("outputs_pwm_at_1s"), exp.get("esc_rpm_at_1s")
    if pwm and pwm[i] is not None:
        out["weak_motor_pwm_at_1s"] = pwm[i]
        others = [p for k, p in enumerate(pwm) if k != i and p is not None]
        out["healthy_motors_pwm_at_1s"] = sum(others) / len(others) if others else None
    if rpm and rpm[i] is not None:
        out["weak_motor_rpm_at_1s"] = rpm[i]
    return out
# Why the fake misses a figure, where it does (a row outside target without an entry here is a new drift)
_QUIET_IMU = ("the fake's IMU is 5-40x quieter than SIH's (accelerometer 0.05 against 0.4-1.2 m/s^2, gyro 0.003 "
              "against 0.03-0.13 rad/s): the in-process link (simulated time) reads the IMU at 50 Hz, and there "
              "SIH's noise made the contact cues notice touchdowns 0.7-19 s late; the MAVSDK link's 250 Hz copes "
              "on SITL")
_NO_ATTITUDE_ERROR = "the fake's attitude estimate is the truth (its estimator models position, velocity, altitude)"
GAPS: dict[tuple[str, str], str] = {
    **{("healthy", f"{sensor}_std_{a}_{unit}"): _QUIET_IMU
       for sensor, unit in (("accel", "mps2"), ("gyro", "radps")) for a in AXES},
    ("healthy", "max_tilt_deg"): "SIH jitters with the gyro noise its rate loop flies on; the fake's IMU is quiet",
    ("attitude step", "estimate_max_tilt_error_deg"): _NO_ATTITUDE_ERROR,
    ("attitude step", "estimate_max_yaw_error_deg"): _NO_ATTITUDE_ERROR,
    ("scale 0.8", "altitude_change_m"): ("one run each, and PX4 holds its estimate: the truth moves with the "
                                         "estimate's altitude bias (fake: 0.35 m, 15 s), here +0.4 m against "
                                         "SIH's -0.15 m"),
    ("cap 0.6 yaw zeroed", "max_tilt_deg"): ("the fake tilts 10.8 deg against SIH's 8.5 (a second SITL run: "
                                             "10.0); cause not found"),
}


def within(sitl: float, fake: float, unit: str) -> bool:
    return abs(fake - sitl) <= max(REL_TARGET * abs(sitl), ABS_TARGET[unit])


def compare(name: str, sitl: dict[str, Any], fake: dict[str, Any],
            metrics: tuple[tuple[str, str], ...] = METRICS) -> list[dict[str, Any]]:
    rows = []
    for key, unit in metrics:
        s, f = sitl.get(key), fake.get(key)
        if s is None and f is None:
            continue
        ok = s is not None and f is not None and within(s, f, unit)
        ratio = f / s if s not in (None, 0) and f is not None else None
        why_not = None if ok else GAPS.get((name, key), "unexplained")
        rows.append({"scenario": name, "metric": key, "sitl": s, "fake": f, "ratio": ratio, "within": ok,
                     "why_not": why_not})
    return rows


async def compare_all(vehicle: Vehicle, figures: dict[str, Any], only: list[str] | None = None) -> list[dict[str, Any]]:
    """Every fault experiment of the stored figures, flown on the fake and compared metric by metric, and the
    healthy hover's sensor noise and tilt where the figures have them."""
    rows: list[dict[str, Any]] = []
    noise = figures["experiments"].get("healthy", {}).get("hover_noise")
    if noise is not None and (not only or "healthy" in only):
        rows += compare("healthy", sitl_hover_metrics(noise), await fake_hover(vehicle), HOVER_METRICS)
    step = figures["experiments"].get("attitude step")
    if step is not None and "error" not in step and (not only or "attitude step" in only):
        rows += compare("attitude step", step, await fake_attitude_step(vehicle), STEP_METRICS)
    for name, exp in figures["experiments"].items():
        if "fault" not in exp or (only and name not in only):
            continue
        f = exp["fault"]
        fake = await fake_scenario(vehicle, f["motor"], f["efficiency"], f["law"], exp["yaw_feedback_zeroed"])
        rows += compare(name, sitl_metrics(exp), fake)
    return rows
