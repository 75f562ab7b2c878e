"""Synthetic flights for the detector's tests and benchmark: a small closed-loop quad with PX4-like control.

The vehicle is the project's model (:mod:`companion.model`) flown by a PX4-shaped cascade: attitude P ->
body-rate PID -> PX4's sequential desaturation (:func:`companion.model.mixer.desaturate`, normalized quad-X
allocation ``u_i = T + r_i R + p_i P + y_i Y`` with ``r, p, y = +-1``, bounds [0, 1]) -> motors. The allocator
does not know a motor is weak: degradation is physical, in the motor (:func:`degraded_rpm`), after the profile's
output-to-rpm curve, so the loop reacts to a weak motor the way PX4 does (the weak motor is commanded up,
its diagonal partner down, yaw control pulls the other pair down; below ~0.6 the weak motor saturates).

What makes it a hard test rather than a replay of the detector's own assumptions:
- the "real" motors differ from the profile: each has its own gain (a few % off the curve) and spins up faster
  and down slower than the profile's single time constant;
- aggressive attitude steps (up to ``max_tilt_rad``, yaw-rate steps), torque gusts, a centre of gravity off
  the middle, spin-up after takeoff;
- telemetry adds rpm noise, receive jitter and optional garbage rpm readings.

Simplifications (documented, deliberate): no ground contact after takeoff (a sinking vehicle keeps flying),
attitude errors taken on Euler angles, the altitude loop knows the healthy hover thrust.
Time is simulated at ``physics_hz``; several flights of equal length run as one batch (the model is batched).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.detect.replay import Record, samples_from_records
from companion.errors import InputError
from companion.model.integrate import rk4_step
from companion.model.layout import S, U
from companion.model.mixer import (
    allocation_matrix,
    desaturate,
    gyro_speed_radps,
    inputs_from_rotor_speeds,
    mixer_matrix,
)
from companion.model.motor import (
    DegradationLaw,
    command_from_thrust_fraction,
    degraded_rpm,
    pwm_from_command,
    rpm_from_command,
)
from companion.profile import Vehicle

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
RecordDict = dict[str, object]  # one line of the replay record format (companion.detect.replay)

# PX4-like loop shapes, as closed-loop bandwidths so that the same cascade flies any profile:
# MC_ROLL_P = 6.5; MC_ROLLRATE_P/I/D = 0.15/0.2/0.003 on the S500 give ~38 rad/s, I/P = 1.33 /s, D/P = 0.02 s.
_ATT_P = 6.5
_RATE_BW_RADPS = 38.0
_RATE_I_OVER_P = 1.33
_RATE_D_OVER_P = 0.02
_RATE_INT_LIM = 0.3
_YAW_BW_RADPS = 4.4  # MC_YAWRATE_P = 0.2 on the S500
_YAW_I_OVER_P = 0.5
_Z_P, _VZ_P, _VZ_I = 1.0, 4.0, 2.0  # MPC_Z_P, MPC_Z_VEL_P_ACC, MPC_Z_VEL_I_ACC
_CLIMB_MPS = 2.0


@dataclass(frozen=True)
class Fault:
    """Motor ``motor`` (1-based, PX4 order) degrades to ``e`` with ``law`` at ``onset_s``."""

    motor: int
    e: float
    law: DegradationLaw
    onset_s: float


@dataclass(frozen=True)
class FlightSpec:
    """One synthetic flight: ground, arm, spin-up and takeoff, hover, then aggressive manoeuvres."""

    duration_s: float = 20.0
    faults: tuple[Fault, ...] = ()
    arm_s: float = 0.5
    takeoff_s: float = 1.5
    altitude_m: float = 10.0
    manoeuvre_start_s: float = 6.0
    max_tilt_rad: float = 0.45
    step_interval_s: tuple[float, float] = (0.3, 1.5)
    max_yaw_rate_radps: float = 1.5
    gust_torque_nm: float = 0.03
    trim_torque_nm: float = 0.1  # a centre of gravity off the middle: constant moment, random direction
    motor_gain_spread: float = 0.02
    tau_up_factor: float = 0.8
    tau_down_factor: float = 1.25
    physics_hz: float = 250.0


@dataclass(frozen=True, eq=False)
class SimulatedFlight:
    """Ground truth of one flight at the physics rate."""

    spec: FlightSpec
    t_s: FloatArray  # (N,)
    armed: BoolArray  # (N,)
    commands: FloatArray  # (N, 4) normalized outputs the allocator sent
    rotor_rpm: FloatArray  # (N, 4) true rotor speeds
    motor_limits: FloatArray  # (N, 4) true effectiveness e_i(t)
    altitude_m: FloatArray  # (N,)


@dataclass(frozen=True)
class TelemetrySpec:
    """How the flight is observed: stream rates (None = not streamed), noise and timing."""

    actuator_hz: float = 50.0
    esc_hz: float | None = 50.0
    esc_info_hz: float | None = 10.0
    rpm_noise_frac: float = 0.03
    rpm_glitch_prob: float = 0.0  # chance that one ESC rpm reading is garbage (0 rpm)
    jitter_s: float = 0.003  # receive latency, uniform in [0, jitter_s]


def _check(spec: FlightSpec) -> None:
    for f in spec.faults:
        if not 1 <= f.motor <= 4 or not 0.0 <= f.e <= 1.0 or f.law not in ("cap", "scale"):
            raise InputError(f"invalid fault {f}")
    if spec.duration_s <= spec.takeoff_s or spec.physics_hz <= 0.0:
        raise InputError(f"invalid flight spec: duration {spec.duration_s} s, physics {spec.physics_hz} Hz")


def _schedule(spec: FlightSpec, n: int, dt: float, rng: np.random.Generator) -> FloatArray:
    """(n, 3) roll, pitch and yaw-rate setpoints: level until manoeuvres start, then random steps."""
    sp = np.zeros((n, 3))
    k = int(spec.manoeuvre_start_s / dt)
    lo, hi = spec.step_interval_s
    while k < n:
        k_next = min(n, k + max(1, int(rng.uniform(lo, hi) / dt)))
        if rng.random() < 0.3:
            roll = pitch = 0.0  # back to level now and then, as a pilot would
        else:
            r = spec.max_tilt_rad * math.sqrt(rng.random())
            a = rng.uniform(0.0, 2.0 * math.pi)
            roll, pitch = r * math.cos(a), r * math.sin(a)
        sp[k:k_next] = (roll, pitch, rng.uniform(-1.0, 1.0) * spec.max_yaw_rate_radps)
        k = k_next
    return sp


def _authority(vehicle: Vehicle, alloc_norm: FloatArray) -> FloatArray:
    """Angular acceleration (3,) [rad/s^2] per unit normalized roll, pitch and yaw command."""
    span = vehicle.max_rpm**2 - vehicle.idle_rpm**2  # rpm^2 per unit command (linear curve)
    moments = mixer_matrix(vehicle) @ (alloc_norm[:, 1:] * span)
    return np.abs(np.diag(moments[1:, :])) / vehicle.inertia_kgm2


def simulate_flights(vehicle: Vehicle, specs: Sequence[FlightSpec], rng: np.random.Generator) -> list[SimulatedFlight]:
    """Fly several flights of equal duration and physics rate as one batch."""
    if not specs:
        return []
    for s in specs:
        _check(s)
    if len({(s.duration_s, s.physics_hz) for s in specs}) != 1:
        raise InputError("flights in one batch need the same duration_s and physics_hz")
    b = len(specs)
    dt = 1.0 / specs[0].physics_hz
    n = round(specs[0].duration_s / dt)
    t = np.arange(n, dtype=np.float64) * dt

    alloc_norm = np.sign(allocation_matrix(vehicle))
    alloc_norm[:, U.THRUST] = 1.0
    auth = _authority(vehicle, alloc_norm)
    kp = np.array([_RATE_BW_RADPS / auth[0], _RATE_BW_RADPS / auth[1], _YAW_BW_RADPS / auth[2]])
    ki = kp * np.array([_RATE_I_OVER_P, _RATE_I_OVER_P, _YAW_I_OVER_P])
    kd = kp * np.array([_RATE_D_OVER_P, _RATE_D_OVER_P, 0.0])
    max_rates = np.array([vehicle.limits.max_body_rate_radps] * 2 + [vehicle.limits.max_yaw_rate_radps])
    span = vehicle.max_rpm**2 - vehicle.idle_rpm**2
    weight = vehicle.weight_n
    tau = vehicle.motor_time_constant_s

    sp = np.stack([_schedule(s, n, dt, rng) for s in specs], axis=1)  # (n, b, 3)
    gain = 1.0 + np.stack([s.motor_gain_spread * rng.uniform(-1.0, 1.0, 4) for s in specs])  # (b, 4)
    # the real motors' first-order lag, faster up than down (as PX4's Gazebo motors), unlike the profile's
    alpha_up = np.array([1.0 - math.exp(-dt / (tau * s.tau_up_factor)) for s in specs])[:, None]
    alpha_down = np.array([1.0 - math.exp(-dt / (tau * s.tau_down_factor)) for s in specs])[:, None]
    gust_sigma = np.array([s.gust_torque_nm for s in specs])[:, None]
    trim_dir = rng.uniform(0.0, 2.0 * math.pi, b)
    trim = np.array([s.trim_torque_nm for s in specs]) * rng.uniform(0.0, 1.0, b)
    trim_torque = np.stack([trim * np.cos(trim_dir), trim * np.sin(trim_dir), np.zeros(b)], axis=1)

    limits = np.ones((n, b, 4))
    laws = np.full((b, 4), "cap", dtype=object)
    for j, s in enumerate(specs):
        for f in s.faults:
            limits[t >= f.onset_s, j, f.motor - 1] = f.e
            laws[j, f.motor - 1] = f.law
    arm_s = np.array([s.arm_s for s in specs])
    takeoff_s = np.array([s.takeoff_s for s in specs])
    alt_sp = np.array([s.altitude_m for s in specs])

    x = np.zeros((b, 12))
    w = np.zeros((b, 4))
    rate_int = np.zeros((b, 3))
    vz_int = np.zeros(b)
    prev_rates = np.zeros((b, 3))
    gust = np.zeros((b, 3))
    landed = np.ones(b, dtype=bool)
    gust_decay = math.exp(-dt / 0.5)

    out_cmd = np.zeros((n, b, 4))
    out_rpm = np.zeros((n, b, 4))
    out_armed = np.zeros((n, b), dtype=bool)
    out_alt = np.zeros((n, b))
    for k in range(n):
        tk = t[k]
        armed = tk >= arm_s
        euler = x[:, S.ROLL : S.YAW + 1]
        rates = x[:, S.P : S.R + 1]
        rate_sp = np.empty((b, 3))
        rate_sp[:, :2] = np.clip(_ATT_P * (sp[k, :, :2] - euler[:, :2]), -max_rates[:2], max_rates[:2])
        rate_sp[:, 2] = sp[k, :, 2]
        err = rate_sp - rates
        rate_int = np.where(landed[:, None], 0.0, np.clip(rate_int + ki * err * dt, -_RATE_INT_LIM, _RATE_INT_LIM))
        torque = kp * err + rate_int - kd * (rates - prev_rates) / dt
        prev_rates = rates.copy()

        z_sp = np.clip((tk - takeoff_s) * _CLIMB_MPS, 0.0, alt_sp)
        vz_sp = np.clip(_Z_P * (z_sp - x[:, S.Z]), -3.0, 3.0)
        vz_err = vz_sp - x[:, S.VZ]
        flying = tk >= takeoff_s
        vz_int = np.where(flying, np.clip(vz_int + _VZ_I * vz_err * dt, -5.0, 5.0), 0.0)
        acc = _VZ_P * vz_err + vz_int
        tilt = np.maximum(np.cos(euler[:, 0]) * np.cos(euler[:, 1]), 0.5)
        per_motor_n = weight * (1.0 + acc / vehicle.gravity_mps2) / tilt / 4.0
        frac = (per_motor_n / vehicle.thrust_coeff - vehicle.idle_rpm**2) / span
        thrust_cmd = np.where(flying, np.clip(command_from_thrust_fraction(frac, vehicle), 0.05, 1.0), 0.0)

        control = np.concatenate([thrust_cmd[:, None], np.where(landed[:, None], 0.0, torque)], axis=1)
        cmd = desaturate(control, alloc_norm, 0.0, 1.0)
        target = np.where(armed[:, None], rpm_from_command(cmd, vehicle) * gain, 0.0)
        target = degraded_rpm(target, limits[k], laws, vehicle)
        w = w + np.where(target > w, alpha_up, alpha_down) * (target - w)

        gust = gust * gust_decay + gust_sigma * math.sqrt(1.0 - gust_decay**2) * rng.standard_normal((b, 3))
        u = inputs_from_rotor_speeds(w, vehicle)
        u[:, 1:] += np.where(landed[:, None], 0.0, gust + trim_torque)
        x_next = rk4_step(x, u, dt, vehicle, gyro_speed_radps(w, vehicle))
        landed = landed & (u[:, U.THRUST] <= weight)
        x = np.where(landed[:, None], 0.0, x_next)

        out_cmd[k] = np.where(armed[:, None], cmd, 0.0)
        out_rpm[k] = w
        out_armed[k] = armed
        out_alt[k] = x[:, S.Z]

    return [
        SimulatedFlight(
            spec=s,
            t_s=t,
            armed=out_armed[:, j].copy(),
            commands=out_cmd[:, j].copy(),
            rotor_rpm=out_rpm[:, j].copy(),
            motor_limits=limits[:, j].copy(),
            altitude_m=out_alt[:, j].copy(),
        )
        for j, s in enumerate(specs)
    ]


def simulate_flight(vehicle: Vehicle, spec: FlightSpec, rng: np.random.Generator) -> SimulatedFlight:
    return simulate_flights(vehicle, [spec], rng)[0]


def observable_onset_s(flight: SimulatedFlight, vehicle: Vehicle, fault: Fault, margin: float = 0.1) -> float | None:
    """First time at or after the fault's onset when the motor is asked for clearly more than it can give.

    A ``scale`` fault shows at once; a ``cap`` only once the commanded speed exceeds the cap by the fraction
    ``margin`` (a 10 % deficit: less is within rpm noise, and also fits a nearly healthy scaled motor).
    ``None`` if that never happens in the flight.
    """
    after = flight.t_s >= fault.onset_s
    if fault.law == "scale":
        idx = np.flatnonzero(after & flight.armed)
    else:
        wanted = rpm_from_command(flight.commands[:, fault.motor - 1], vehicle) / vehicle.max_rpm
        idx = np.flatnonzero(after & flight.armed & (wanted > fault.e * (1.0 + margin)))
    return float(flight.t_s[idx[0]]) if idx.size else None


def _stream_times(duration_s: float, hz: float, rng: np.random.Generator) -> FloatArray:
    period = 1.0 / hz
    return np.arange(rng.uniform(0.0, period), duration_s, period)


def telemetry_records(
    flight: SimulatedFlight, vehicle: Vehicle, telemetry: TelemetrySpec, rng: np.random.Generator
) -> list[RecordDict]:
    """The flight as the companion would receive it, in the replay record format, sorted by ``t_s``.

    Record shapes are those documented in :mod:`companion.detect.replay` (MAVLink field names, PWM outputs,
    ``active`` = output count as PX4 sends it); ``fault`` records carry the ground truth.
    """
    dt = flight.t_s[1] - flight.t_s[0]
    duration = float(flight.t_s[-1] + dt)
    records: list[RecordDict] = []

    def at(times: FloatArray) -> npt.NDArray[np.intp]:
        idx: npt.NDArray[np.intp] = np.minimum((times / dt).astype(np.intp), flight.t_s.size - 1)
        return idx

    def stamp(times: FloatArray) -> FloatArray:
        return times + rng.uniform(0.0, telemetry.jitter_s, times.size)

    ta = _stream_times(duration, telemetry.actuator_hz, rng)
    ka = at(ta)
    pwm = np.where(flight.armed[ka, None], pwm_from_command(flight.commands[ka], vehicle), vehicle.pwm_disarmed_us)
    for t_rx, tu, row in zip(stamp(ta), ta, pwm, strict=True):
        records.append(
            {
                "type": "actuator_outputs",
                "t_s": round(float(t_rx), 6),
                "time_usec": int(tu * 1e6),
                "active": 4,
                "actuator": [round(float(p), 2) for p in row] + [0.0] * 4,
            }
        )
    if telemetry.esc_hz is not None:
        te = _stream_times(duration, telemetry.esc_hz, rng)
        ke = at(te)
        rpm = flight.rotor_rpm[ke] * (1.0 + telemetry.rpm_noise_frac * rng.standard_normal((ke.size, 4)))
        glitch = rng.random((ke.size, 4)) < telemetry.rpm_glitch_prob
        rpm = np.where(glitch, 0.0, np.maximum(rpm, 0.0))
        current = 20.0 * (flight.rotor_rpm[ke] / vehicle.max_rpm) ** 3
        for t_rx, tu, r, c in zip(stamp(te), te, rpm, current, strict=True):
            records.append(
                {
                    "type": "esc_status",
                    "t_s": round(float(t_rx), 6),
                    "time_usec": int(tu * 1e6),
                    "index": 0,
                    "rpm": [round(float(v)) for v in r],
                    "current": [round(float(v), 3) for v in c],
                    "voltage": [16.0] * 4,
                }
            )
    if telemetry.esc_info_hz is not None:
        ti = _stream_times(duration, telemetry.esc_info_hz, rng)
        for counter, (t_rx, tu) in enumerate(zip(stamp(ti), ti, strict=True)):
            records.append(
                {
                    "type": "esc_info",
                    "t_s": round(float(t_rx), 6),
                    "time_usec": int(tu * 1e6),
                    "index": 0,
                    "counter": counter,
                    "count": 4,
                    "connection_type": 1,
                    "info": 0b1111,
                    "failure_flags": [0, 0, 0, 0],
                    "error_count": [0, 0, 0, 0],
                    "temperature": [3500, 3500, 3500, 3500],
                }
            )
    for f in flight.spec.faults:
        records.append({"type": "fault", "t_s": float(f.onset_s), "motor": f.motor, "e": f.e, "law": f.law})
    return sorted(records, key=_record_time)


def _record_time(record: RecordDict) -> float:
    t = record["t_s"]
    assert isinstance(t, float)
    return t


def observe(flight: SimulatedFlight, vehicle: Vehicle, telemetry: TelemetrySpec, rng: np.random.Generator) -> Record:
    """The flight's telemetry, through the same adapters as live data, as a replayable record."""
    return samples_from_records(telemetry_records(flight, vehicle, telemetry, rng), vehicle, "<synthetic flight>")
