"""Telemetry streams: which message is due when (SET_MESSAGE_INTERVAL changes it), and how each is built.

The default set and rates are PX4 v1.16's onboard MAVLink instance's (``DEFAULT_STREAM_RATES_HZ``). Values are
PX4's estimate in PX4's frames and units; the streams the fake always had add white noise (``NoiseConfig``),
drawn on each stream's noise schedule (``NOISE_RATES_HZ``), from the generator the gusts and the estimator share.
The other streams draw nothing: they report the estimate, the controller's setpoints, or what PX4 reports where
the fake has nothing to say (zeros, "unknown"). ESC_STATUS / ESC_INFO can be switched off altogether (PX4 SIH
publishes no ESC telemetry), and POSITION_TARGET_* are not sent while no position controller runs (offboard
attitude or rates, on the ground): requests for them are then accepted but nothing is sent, as PX4 does for a
stream without data.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np

from companion.profile import Vehicle
from companion.sim.config import DEFAULT_STREAM_RATES_HZ, NOISE_RATES_HZ, NoiseConfig
from companion.sim.controller import NedState, PositionTarget
from companion.sim.draws import NormalDraws
from companion.sim.modes import FlightMode
from companion.sim.vehicle import MotorState

log = logging.getLogger(__name__)

EARTH_RADIUS_M = 6378137.0
INT16_MAX = 32767
UINT16_MAX = 65535

# MAV_SYS_STATUS_SENSOR bits PX4 reports on a healthy multicopter; MAVSDK's health flags read them
SENSOR_GYRO = 0x1
SENSOR_ACCEL = 0x2
SENSOR_MAG = 0x4
SENSOR_BARO = 0x8
SENSOR_GPS = 0x20
SENSOR_RATE_CONTROL = 0x400
SENSOR_ATTITUDE = 0x800
SENSOR_YAW = 0x1000
SENSOR_Z_CONTROL = 0x2000
SENSOR_XY_CONTROL = 0x4000
SENSOR_MOTOR_OUTPUTS = 0x8000
SENSOR_AHRS = 0x200000
SENSOR_BATTERY = 0x2000000
SENSOR_PREARM_CHECK = 0x10000000
SENSORS = (
    SENSOR_GYRO
    | SENSOR_ACCEL
    | SENSOR_MAG
    | SENSOR_BARO
    | SENSOR_GPS
    | SENSOR_RATE_CONTROL
    | SENSOR_ATTITUDE
    | SENSOR_YAW
    | SENSOR_Z_CONTROL
    | SENSOR_XY_CONTROL
    | SENSOR_MOTOR_OUTPUTS
    | SENSOR_AHRS
    | SENSOR_BATTERY
    | SENSOR_PREARM_CHECK
)

# MAV_LANDED_STATE
LANDED_ON_GROUND = 1
LANDED_IN_AIR = 2
LANDED_TAKEOFF = 3
LANDED_LANDING = 4

HIGHRES_IMU_ACCEL_GYRO = 0b111111  # HIGHRES_IMU.fields_updated: x/y/z acc and gyro
ESC_CONNECTION_DSHOT = 5
ESC_FAILURE_GENERIC = 64
ESC_COUNTER_MODULUS = 65536  # ESC_INFO.counter is a uint16
PING_SEQ_MODULUS = 2**32  # PING.seq is a uint32
UINT32_MODULUS = 2**32  # SERVO_OUTPUT_RAW.time_usec is a uint32
SERVO_OUTPUTS = 16  # SERVO_OUTPUT_RAW: servo1_raw .. servo16_raw
MAV_COMP_ID_ALL = 0
NAN = math.nan

# SIH's downward distance sensor (SIH_DISTSNSR_MIN / _MAX) and PX4's reading beyond its range (a LightWare LW20's)
DISTANCE_MIN_CM = 0
DISTANCE_MAX_CM = 10000
DISTANCE_OUT_OF_RANGE_CM = 65535
DISTANCE_SIGNAL_UNKNOWN = 0  # SIH reports -1 (unknown), which PX4's stream sends as 0
ROTATION_DOWNWARD_FACING = 25  # MAV_SENSOR_ROTATION_PITCH_270
# POSITION_TARGET_TYPEMASK: the bits PX4 sets for NaN setpoint components
TYPEMASK_POS = (1, 2, 4)
TYPEMASK_VEL = (8, 16, 32)
TYPEMASK_ACCEL = 64 | 128 | 256  # the fake's position controller has no acceleration setpoint
TYPEMASK_YAW = 1024
TYPEMASK_YAW_RATE = 2048  # nor a yaw-rate one
# ESTIMATOR_STATUS.flags of a healthy EKF2 with GPS and a range finder (ESTIMATOR_STATUS_FLAGS)
ESTIMATOR_HEALTHY = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 256 | 512
# International Standard Atmosphere, for SCALED_PRESSURE (SIH's barometer)
ISA_SEA_LEVEL_HPA = 1013.25
ISA_SEA_LEVEL_C = 15.0
ISA_LAPSE_K_PER_M = 0.0065
ISA_EXPONENT = 5.25588
ISA_TEMPERATURE_K = 288.15
ODID_SPEED_UNKNOWN_CMPS = 25500  # OPEN_DRONE_ID_LOCATION's "unknown", and its limits
ODID_DIRECTION_UNKNOWN_CDEG = 36100
ODID_MAX_SPEED_CMPS = 25425
ODID_MAX_CLIMB_CMPS = 6200
ODID_TIMESTAMP_MODULUS_MS = 3600 * 1000  # seconds past the UTC hour
ODID_EPOCH_S = 1546300800  # OPEN_DRONE_ID_SYSTEM.timestamp: seconds since 2019-01-01 UTC
ODID_UNKNOWN_ALTITUDE_M = -1000.0
ODID_NO_ID = (0,) * 20
NO_ESTIMATE_S = -1  # TIME_ESTIMATE_TO_TARGET: not supported / landed
NO_MISSION = 65535  # MISSION_CURRENT.total without a mission
# PX4's MAV_STANDARD_MODE of the fake's modes (lib/modes/standard_modes.hpp); Hold and Offboard are non-standard
STANDARD_MODES = (
    (FlightMode.POSITION, "POSITION_HOLD"), (FlightMode.ALTITUDE, "ALTITUDE_HOLD"), (FlightMode.RTL, "SAFE_RECOVERY"),
    (FlightMode.LAND, "LAND"), (FlightMode.TAKEOFF, "TAKEOFF"),
)


class Snapshot(NamedTuple):
    """Everything the streams report, taken once per telemetry tick."""

    time_s: float
    pos_ned: tuple[float, float, float]
    vel_ned: tuple[float, float, float]
    euler_ned: tuple[float, float, float]
    q: tuple[float, float, float, float]
    rates_frd: tuple[float, float, float]
    armed: bool
    mode: FlightMode
    landed_state: int
    prearm_ok: bool
    thrust: float
    motors: MotorState
    esc_online: tuple[bool, ...]
    esc_current_a: tuple[float, ...]
    battery_voltage_v: float
    battery_current_a: float
    battery_consumed_mah: float
    battery_remaining: float
    accel_frd: tuple[float, float, float]  # the accelerometer: specific force, body FRD [m/s^2]
    truth: NedState | None = None  # the true state (ground truth for HIL_STATE_QUATERNION); None = the estimate
    att_sp_q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # the attitude setpoint (NED -> FRD)
    rate_sp_frd: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the rate controller's setpoint [rad/s]
    pos_sp: PositionTarget | None = None  # the position controller's target; None: no position controller runs


@dataclass
class _Stream:
    interval_s: float  # <= 0: off
    default_s: float
    next_s: float
    noise_s: float = 0.0  # a noisy stream's fresh noise this often (<= 0: none); the send interval once set
    noise_default_s: float = 0.0
    noise_next_s: float = 0.0


def _after(next_s: float, interval_s: float, now_s: float) -> float:
    """The time after a tick due at ``now_s``: one interval on, or one from now if it fell behind (no burst)."""
    t = next_s + interval_s
    return t if t > now_s else now_s + interval_s


@dataclass(frozen=True)
class Home:
    lat_deg: float
    lon_deg: float
    alt_m: float


class Telemetry:
    """Stream schedule and message builders for one autopilot."""

    def __init__(
        self,
        mavlink: ModuleType,
        vehicle: Vehicle,
        home: Home,
        noise: NoiseConfig,
        rng: np.random.Generator | NormalDraws,
        rates_hz: Mapping[str, float],
        esc_telemetry: bool,
    ) -> None:
        self._m = mavlink
        self._mav: Any = None  # set by bind(): the endpoint's MAVLink instance (for *_encode)
        self.vehicle = vehicle
        self.home = home
        self.noise = noise
        self._draws = NormalDraws.of(rng)
        self.esc_telemetry = esc_telemetry
        self._esc_counter = 0
        self._ping_seq = 0
        self._boot_unix_s = time.time()  # SYSTEM_TIME and Remote ID report UTC: the boot's plus the sim time
        self._standard_modes = {mode: int(getattr(mavlink, f"MAV_STANDARD_MODE_{name}"))
                                for mode, name in STANDARD_MODES}
        # the streams with white noise: built from the noise their schedule drew (or, on request, fresh noise)
        self._noisy: dict[str, Callable[[Snapshot, list[float]], Any | None]] = {
            "ATTITUDE": self._attitude,
            "ATTITUDE_QUATERNION": self._attitude_quaternion,
            "LOCAL_POSITION_NED": self._local_position,
            "GLOBAL_POSITION_INT": self._global_position,
            "GPS_RAW_INT": self._gps_raw,
            "ESC_STATUS": self._esc_status,
            "HIGHRES_IMU": self._highres_imu,
        }
        self._builders: dict[str, Callable[[Snapshot], Any | None]] = {
            "HEARTBEAT": self.heartbeat,
            "SYS_STATUS": self._sys_status,
            "EXTENDED_SYS_STATE": self._extended_sys_state,
            "VFR_HUD": self._vfr_hud,
            "HOME_POSITION": self._home_position_snap,
            "BATTERY_STATUS": self._battery,
            "ACTUATOR_OUTPUT_STATUS": self._actuator_outputs,
            "ESC_INFO": self._esc_info,
            "HIL_STATE_QUATERNION": self._hil_state_quaternion,
            "TIMESYNC": self._timesync,
            "ALTITUDE": self._altitude,
            "DISTANCE_SENSOR": self._distance_sensor,
            "ODOMETRY": self._odometry,
            "ATTITUDE_TARGET": self._attitude_target,
            "POSITION_TARGET_LOCAL_NED": self._position_target_local,
            "POSITION_TARGET_GLOBAL_INT": self._position_target_global,
            "SERVO_OUTPUT_RAW": self._servo_output_raw,
            "MISSION_CURRENT": self._mission_current,
            "ESTIMATOR_STATUS": self._estimator_status,
            "OPEN_DRONE_ID_LOCATION": self._odid_location,
            "OPEN_DRONE_ID_SYSTEM": self._odid_system,
            "PING": self._ping,
            "SCALED_PRESSURE": self._scaled_pressure,
            "SYSTEM_TIME": self._system_time,
            "LINK_NODE_STATUS": self._link_node_status,
            "CURRENT_MODE": self._current_mode,
            "VIBRATION": self._vibration,
            "TIME_ESTIMATE_TO_TARGET": self._time_estimate,
            "CURRENT_EVENT_SEQUENCE": self._current_event_sequence,
        }
        self._ids = {int(getattr(mavlink, f"MAVLINK_MSG_ID_{name}")): name for name in DEFAULT_STREAM_RATES_HZ}
        n_motors = len(vehicle.yaw_sign)
        pos = ((noise.position_m, 2), (noise.altitude_m, 1), (noise.velocity_mps, 3))
        # the white noise of each message, in the order its builder draws it: (sigma, count) per term
        self._terms: dict[str, tuple[tuple[float, int], ...]] = {
            "LOCAL_POSITION_NED": pos, "GLOBAL_POSITION_INT": pos, "GPS_RAW_INT": pos,
            "ATTITUDE": ((noise.attitude_rad, 3), (noise.rate_radps, 3)),
            # applied to the quaternion's vector part: half the angle
            "ATTITUDE_QUATERNION": ((noise.attitude_rad / 2.0, 3), (noise.rate_radps, 3)),
            "HIGHRES_IMU": ((noise.accel_mps2, 3), (noise.rate_radps, 3)),
            "ESC_STATUS": ((noise.rpm_fraction, n_motors), (noise.current_fraction, n_motors)),
        }
        # the same per entry, for the messages whose every term is on (drawn in one go)
        self._sigmas = {name: [sigma for sigma, k in terms for _ in range(k)]
                        for name, terms in self._terms.items() if all(sigma > 0.0 for sigma, _ in terms)}
        # the noise each noisy stream's schedule drew last (what its messages carry until the next draw)
        self._held = {name: [0.0] * sum(k for _, k in self._terms[name]) for name in self._noisy}
        # ODOMETRY's covariances: the variances of the noise the other streams carry, NaN off the diagonal
        pose_var = (noise.position_m**2, noise.position_m**2, noise.altitude_m**2) + (noise.attitude_rad**2,) * 3
        self._pose_cov = _upper_triangle(pose_var)
        self._vel_cov = _upper_triangle((noise.velocity_mps**2,) * 3 + (noise.rate_radps**2,) * 3)
        self._streams: dict[str, _Stream] = {}
        for name, default_hz in DEFAULT_STREAM_RATES_HZ.items():
            hz = float(rates_hz.get(name, default_hz))
            interval = 1.0 / hz if hz > 0.0 else 0.0
            s = self._streams[name] = _Stream(interval, interval, 0.0)
            if name in self._noisy:
                noise_hz = NOISE_RATES_HZ.get(name, hz) if name not in rates_hz else hz
                s.noise_s = s.noise_default_s = 1.0 / noise_hz if noise_hz > 0.0 else 0.0
        self._noisy_streams = [(name, self._streams[name]) for name in DEFAULT_STREAM_RATES_HZ if name in self._noisy]
        self._next_due_s = 0.0  # no stream is due before this (a lower bound: the earliest next_s)

    def bind(self, mav: Any) -> None:
        self._mav = mav

    # -- schedule ------------------------------------------------------------------------------------------

    def name_of(self, msg_id: int) -> str | None:
        return self._ids.get(msg_id)

    def set_interval(self, msg_id: int, interval_us: float, now_s: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 off, 0 default, else the interval; False if not a stream here."""
        name = self._ids.get(msg_id)
        if name is None:
            return False
        s = self._streams[name]
        if interval_us < 0:
            s.interval_s = 0.0
        elif interval_us == 0:
            s.interval_s = s.default_s
        else:
            s.interval_s = max(interval_us * 1e-6, 0.001)
        if name in self._noisy:
            s.noise_s = s.noise_default_s if interval_us == 0 else s.interval_s
            s.noise_next_s = now_s
        s.next_s = now_s
        self._next_due_s = min(self._next_due_s, now_s)
        log.debug("stream %s interval %.4f s", name, s.interval_s)
        return True

    def interval_us(self, msg_id: int) -> int:
        name = self._ids.get(msg_id)
        if name is None:
            return 0
        s = self._streams[name].interval_s
        return round(s * 1e6) if s > 0 else -1

    def due(self, now_s: float) -> list[str]:
        """The streams due at ``now_s``, in their fixed order; each is then scheduled for its next time.

        First the noisy streams whose noise is due draw it (in the streams' order, whether anybody reads them or
        not), so the generator gives every stream, gust and estimator step the very draws it would."""
        out: list[str] = []
        if now_s < self._next_due_s:
            return out
        earliest = math.inf
        for name, s in self._noisy_streams:
            if s.noise_s <= 0.0:
                continue
            if now_s >= s.noise_next_s:
                s.noise_next_s = _after(s.noise_next_s, s.noise_s, now_s)
                self._held[name] = self._noise(name)
            earliest = min(earliest, s.noise_next_s)
        for name, s in self._streams.items():
            if s.interval_s <= 0.0:
                continue
            if now_s >= s.next_s:
                s.next_s = _after(s.next_s, s.interval_s, now_s)
                out.append(name)
            earliest = min(earliest, s.next_s)
        self._next_due_s = earliest
        return out

    def build_due(self, name: str, snap: Snapshot) -> Any | None:
        """The message of a stream :meth:`due` returned, with the noise its schedule drew last."""
        noisy = self._noisy.get(name)
        return self._builders[name](snap) if noisy is None else noisy(snap, self._held[name])

    def build(self, name: str, snap: Snapshot) -> Any | None:
        """A message of stream ``name`` now, off its schedule (a request): with noise of its own, freshly drawn."""
        noisy = self._noisy.get(name)
        return self._builders[name](snap) if noisy is None else noisy(snap, self._noise(name))

    def skip(self, name: str) -> None:
        """Count what building ``name`` would (an ESC_INFO, a PING) and build nothing: for a message nobody reads,
        so that every later message is still the one it would have been (its noise was drawn in :meth:`due`)."""
        if name == "ESC_INFO" and self.esc_telemetry:
            self._esc_counter = (self._esc_counter + 1) % ESC_COUNTER_MODULUS
        elif name == "PING":
            self._ping_seq = (self._ping_seq + 1) % PING_SEQ_MODULUS

    def build_id(self, msg_id: int, snap: Snapshot) -> Any | None:
        name = self._ids.get(msg_id)
        return None if name is None else self.build(name, snap)

    # -- helpers -------------------------------------------------------------------------------------------

    def _n(self, sigma: float, k: int = 1) -> list[float]:
        if sigma <= 0.0:
            return [0.0] * k
        return [v * sigma for v in self._draws.take(k)]

    def _noise_terms(self, name: str) -> tuple[tuple[float, int], ...]:
        """The white noise of message ``name``, in the order its builder draws it: (sigma, count) per term."""
        if name == "ESC_STATUS" and not self.esc_telemetry:
            return ()
        return self._terms.get(name, ())

    def _noise(self, name: str) -> list[float]:
        """Draw the noise of message ``name`` (:meth:`_noise_terms`): all terms' entries in one list."""
        terms = self._noise_terms(name)
        sigmas = self._sigmas.get(name)
        if terms and sigmas is not None:
            return [v * sigma for v, sigma in zip(self._draws.take(len(sigmas)), sigmas, strict=True)]
        out: list[float] = []
        for sigma, k in terms:
            out += self._n(sigma, k)
        return out

    def _latlon(self, north_m: float, east_m: float) -> tuple[int, int]:
        lat0 = math.radians(self.home.lat_deg)
        lat = self.home.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
        lon = self.home.lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(lat0)))
        return round(lat * 1e7), round(lon * 1e7)

    @staticmethod
    def _ms(snap: Snapshot) -> int:
        return int(snap.time_s * 1000.0)

    @staticmethod
    def _us(snap: Snapshot) -> int:
        return int(snap.time_s * 1e6)

    # -- builders ------------------------------------------------------------------------------------------

    def heartbeat(self, snap: Snapshot) -> Any:
        m = self._m
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if snap.armed:
            base |= m.MAV_MODE_FLAG_SAFETY_ARMED
        if snap.mode is FlightMode.OFFBOARD or snap.mode.value[0] == 4:
            base |= m.MAV_MODE_FLAG_AUTO_ENABLED | m.MAV_MODE_FLAG_GUIDED_ENABLED
        base |= m.MAV_MODE_FLAG_STABILIZE_ENABLED
        status = m.MAV_STATE_ACTIVE if snap.armed else m.MAV_STATE_STANDBY
        if not snap.prearm_ok and not snap.armed:
            status = m.MAV_STATE_CRITICAL
        return self._mav.heartbeat_encode(
            m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, base, snap.mode.custom_mode, status, 3
        )

    def _sys_status(self, snap: Snapshot) -> Any:
        health = SENSORS if snap.prearm_ok else SENSORS & ~SENSOR_PREARM_CHECK
        return self._mav.sys_status_encode(
            SENSORS,
            SENSORS,
            health,
            150,
            int(snap.battery_voltage_v * 1000),
            int(snap.battery_current_a * 100),
            round(snap.battery_remaining * 100),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _extended_sys_state(self, snap: Snapshot) -> Any:
        return self._mav.extended_sys_state_encode(self._m.MAV_VTOL_STATE_UNDEFINED, snap.landed_state)

    def _attitude(self, snap: Snapshot, noise: list[float]) -> Any:
        n0, n1, n2, m0, m1, m2 = noise
        roll, pitch, yaw = snap.euler_ned
        p, q, r = snap.rates_frd
        return self._mav.attitude_encode(self._ms(snap), roll + n0, pitch + n1,
                                         (yaw + n2 + math.pi) % (2.0 * math.pi) - math.pi, p + m0, q + m1, r + m2)

    def _attitude_quaternion(self, snap: Snapshot, noise: list[float]) -> Any:
        # small-angle noise applied to the quaternion's vector part, then renormalized
        n0, n1, n2, m0, m1, m2 = noise
        w, x, y, z = snap.q
        x, y, z = x + n0, y + n1, z + n2
        n = math.sqrt(w * w + x * x + y * y + z * z)
        p, q, r = snap.rates_frd
        return self._mav.attitude_quaternion_encode(self._ms(snap), w / n, x / n, y / n, z / n, p + m0, q + m1, r + m2)

    @staticmethod
    def _pos_vel(snap: Snapshot, noise: list[float]) -> tuple[list[float], list[float]]:
        nn, ne, nd, vn, ve, vd = noise
        n, e, d = snap.pos_ned
        vx, vy, vz = snap.vel_ned
        return [n + nn, e + ne, d + nd], [vx + vn, vy + ve, vz + vd]

    def _highres_imu(self, snap: Snapshot, noise: list[float]) -> Any:
        """The accelerometer and gyro (fields_updated: the accelerometer and gyro bits only)."""
        n0, n1, n2, m0, m1, m2 = noise
        ax, ay, az = snap.accel_frd
        p, q, r = snap.rates_frd
        return self._mav.highres_imu_encode(self._us(snap), ax + n0, ay + n1, az + n2, p + m0, q + m1, r + m2, 0.0,
                                            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, HIGHRES_IMU_ACCEL_GYRO)

    def _local_position(self, snap: Snapshot, noise: list[float]) -> Any:
        p, v = self._pos_vel(snap, noise)
        return self._mav.local_position_ned_encode(self._ms(snap), p[0], p[1], p[2], v[0], v[1], v[2])

    def _hil_state_quaternion(self, snap: Snapshot) -> Any:
        """Ground truth as PX4's SIH sends it (v1.16: time_usec 0, altitude AMSL in mm, velocities in cm/s)."""
        t = snap.truth
        pos, vel, q, rates = (snap.pos_ned, snap.vel_ned, snap.q, snap.rates_frd) if t is None else (
            t.pos, t.vel, t.q, t.rates)
        lat, lon = self._latlon(pos[0], pos[1])
        alt_mm = round((self.home.alt_m - pos[2]) * 1000.0)
        cm = [max(-32767, min(32767, round(v * 100.0))) for v in vel]
        return self._mav.hil_state_quaternion_encode(
            0, list(q), rates[0], rates[1], rates[2], lat, lon, alt_mm, cm[0], cm[1], cm[2], 0, 0, 0, 0, 0
        )

    def _global_position(self, snap: Snapshot, noise: list[float]) -> Any:
        p, v = self._pos_vel(snap, noise)
        lat, lon = self._latlon(p[0], p[1])
        hdg = round(math.degrees(snap.euler_ned[2]) % 360.0 * 100) % 36000
        return self._mav.global_position_int_encode(
            self._ms(snap),
            lat,
            lon,
            round((self.home.alt_m - p[2]) * 1000),
            round(-p[2] * 1000),
            round(v[0] * 100),
            round(v[1] * 100),
            round(v[2] * 100),
            hdg,
        )

    def _gps_raw(self, snap: Snapshot, noise: list[float]) -> Any:
        p, v = self._pos_vel(snap, noise)
        lat, lon = self._latlon(p[0], p[1])
        gs = math.hypot(v[0], v[1])
        cog = round(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100) % 36000 if gs > 0.2 else UINT16_MAX
        return self._mav.gps_raw_int_encode(
            self._us(snap),
            self._m.GPS_FIX_TYPE_3D_FIX,
            lat,
            lon,
            round((self.home.alt_m - p[2]) * 1000),
            70,
            100,
            round(gs * 100),
            cog,
            14,
        )

    def _vfr_hud(self, snap: Snapshot) -> Any:
        v = snap.vel_ned
        return self._mav.vfr_hud_encode(
            0.0,
            math.hypot(v[0], v[1]),
            round(math.degrees(snap.euler_ned[2]) % 360.0) % 360,
            round(snap.thrust * 100),
            self.home.alt_m - snap.pos_ned[2],
            -v[2],
        )

    def home_position(self, time_s: float) -> Any:
        lat, lon = self._latlon(0.0, 0.0)
        return self._mav.home_position_encode(
            lat,
            lon,
            round(self.home.alt_m * 1000),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(time_s * 1e6),
        )

    def _home_position_snap(self, snap: Snapshot) -> Any:
        return self.home_position(snap.time_s)

    def _battery(self, snap: Snapshot) -> Any:
        m = self._m
        cells = 4
        cell_mv = int(snap.battery_voltage_v / cells * 1000)
        voltages = [cell_mv] * cells + [UINT16_MAX] * 6
        return self._mav.battery_status_encode(
            0,
            m.MAV_BATTERY_FUNCTION_ALL,
            m.MAV_BATTERY_TYPE_LIPO,
            INT16_MAX,
            voltages,
            int(snap.battery_current_a * 100),
            int(snap.battery_consumed_mah),
            -1,
            round(snap.battery_remaining * 100),
            0,
            m.MAV_BATTERY_CHARGE_STATE_OK,
        )

    def _pwm(self, snap: Snapshot) -> list[float]:
        v = self.vehicle
        if not snap.armed:
            return [v.pwm_disarmed_us] * len(snap.motors.commands)
        span = v.pwm_max_us - v.pwm_min_us
        return [v.pwm_min_us + min(max(c, 0.0), 1.0) * span for c in snap.motors.commands]

    def _actuator_outputs(self, snap: Snapshot) -> Any:
        pwm = self._pwm(snap)
        values = pwm + [0.0] * (32 - len(pwm))
        # PX4 puts the number of outputs into 'active', not a bitmask
        return self._mav.actuator_output_status_encode(self._us(snap), len(pwm), values)

    def _esc_status(self, snap: Snapshot, noise: list[float]) -> Any | None:
        if not self.esc_telemetry:
            return None
        online = snap.esc_online
        nr, nc = noise[:len(online)], noise[len(online):]
        rpm = [round(max(0.0, w * (1.0 + n))) if up else 0
               for w, n, up in zip(snap.motors.rpm, nr, online, strict=True)]
        current = [max(0.0, i * (1.0 + n)) if up else 0.0
                   for i, n, up in zip(snap.esc_current_a, nc, online, strict=True)]
        volts = snap.battery_voltage_v
        return self._mav.esc_status_encode(0, self._us(snap), rpm, [volts if up else 0.0 for up in online], current)

    def _esc_info(self, snap: Snapshot) -> Any | None:
        if not self.esc_telemetry:
            return None
        n = len(snap.motors.rpm)
        self._esc_counter = (self._esc_counter + 1) % ESC_COUNTER_MODULUS
        info = 0
        for i in range(n):
            if snap.esc_online[i]:
                info |= 1 << i
        failure = [0 if snap.esc_online[i] else ESC_FAILURE_GENERIC for i in range(n)]
        temp = [int(3000 + 2000 * min(1.0, snap.esc_current_a[i] / 12.0)) for i in range(n)]
        return self._mav.esc_info_encode(
            0, self._us(snap), self._esc_counter, n, ESC_CONNECTION_DSHOT, info, failure, [0] * n, temp
        )

    # -- builders of the streams without noise (PX4 v1.16's other onboard streams) ------------------------------

    def _unix_s(self, snap: Snapshot) -> float:
        return self._boot_unix_s + snap.time_s

    def _agl_m(self, snap: Snapshot) -> float:
        """Height above the (flat) ground at home's altitude."""
        return max(0.0, -snap.pos_ned[2])

    def _timesync(self, snap: Snapshot) -> Any:
        """A time-sync request (tc1 0), as PX4's stream sends: the client answers it."""
        return self._mav.timesync_encode(0, int(snap.time_s * 1e9))

    def _altitude(self, snap: Snapshot) -> Any:
        local = -snap.pos_ned[2]
        amsl = self.home.alt_m + local
        agl = self._agl_m(snap)
        return self._mav.altitude_encode(self._us(snap), amsl, amsl, local, local, local - agl, agl)

    def _distance_sensor(self, snap: Snapshot) -> Any:
        """SIH's downward range finder: the height over the flat ground along the body's z axis."""
        _, x, y, _ = snap.q
        cos_tilt = 1.0 - 2.0 * (x * x + y * y)
        range_m = self._agl_m(snap) / cos_tilt if cos_tilt > 0.0 else math.inf
        cm = round(range_m * 100.0) if range_m * 100.0 <= DISTANCE_MAX_CM else DISTANCE_OUT_OF_RANGE_CM
        return self._mav.distance_sensor_encode(
            self._ms(snap), DISTANCE_MIN_CM, DISTANCE_MAX_CM, cm, self._m.MAV_DISTANCE_SENSOR_LASER, 0,
            ROTATION_DOWNWARD_FACING, 0, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0), DISTANCE_SIGNAL_UNKNOWN,
        )

    def _odometry(self, snap: Snapshot) -> Any:
        """EKF2's odometry: the estimate (NED position and velocity, FRD rates), its variances on the diagonals."""
        m = self._m
        x, y, z = snap.pos_ned
        vx, vy, vz = snap.vel_ned
        p, q, r = snap.rates_frd
        return self._mav.odometry_encode(
            self._us(snap), m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_LOCAL_NED, x, y, z, snap.q, vx, vy, vz, p, q, r,
            self._pose_cov, self._vel_cov, 0, m.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0,
        )

    def _attitude_target(self, snap: Snapshot) -> Any:
        p, q, r = snap.rate_sp_frd
        return self._mav.attitude_target_encode(self._ms(snap), 0, snap.att_sp_q, p, q, r, snap.thrust)

    def _position_target_local(self, snap: Snapshot) -> Any | None:
        sp = snap.pos_sp
        if sp is None:
            return None
        (x, y, z), (vx, vy, vz) = sp.pos, sp.vel_ff
        return self._mav.position_target_local_ned_encode(
            self._ms(snap), self._m.MAV_FRAME_LOCAL_NED, _type_mask(sp), x, y, z, vx, vy, vz, NAN, NAN, NAN, sp.yaw,
            NAN,
        )

    def _position_target_global(self, snap: Snapshot) -> Any | None:
        """PX4 sends it while a position setpoint with a latitude and longitude is active."""
        sp = snap.pos_sp
        if sp is None or not (math.isfinite(sp.pos[0]) and math.isfinite(sp.pos[1])):
            return None
        lat, lon = self._latlon(sp.pos[0], sp.pos[1])
        vx, vy, vz = sp.vel_ff
        return self._mav.position_target_global_int_encode(
            self._ms(snap), self._m.MAV_FRAME_GLOBAL_INT, 0, lat, lon, self.home.alt_m - sp.pos[2], vx, vy, vz,
            NAN, NAN, NAN, sp.yaw, NAN,
        )

    def _servo_output_raw(self, snap: Snapshot) -> Any:
        pwm = [round(v) for v in self._pwm(snap)]
        raw = pwm + [0] * (SERVO_OUTPUTS - len(pwm))
        return self._mav.servo_output_raw_encode(self._us(snap) % UINT32_MODULUS, 0, *raw)

    def _mission_current(self, snap: Snapshot) -> Any:
        """No mission uploaded: sequence 0 of none, state and mode unknown."""
        return self._mav.mission_current_encode(0, NO_MISSION, 0, 0)

    def _estimator_status(self, snap: Snapshot) -> Any:
        """A healthy EKF2: its solution flags and the noise the fake's streams carry as its accuracies; the
        innovation test ratios (not modelled) 0."""
        n = self.noise
        return self._mav.estimator_status_encode(self._us(snap), ESTIMATOR_HEALTHY, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                 math.sqrt(2.0) * n.position_m, n.altitude_m)

    def _odid_location(self, snap: Snapshot) -> Any:
        """Remote ID location as PX4 builds it from its GPS, baro and home (SIH: a 3D fix, sub-metre accuracy)."""
        m = self._m
        vn, ve, vd = snap.vel_ned
        speed_cmps = min(int(math.hypot(vn, ve) * 100.0), ODID_MAX_SPEED_CMPS)
        course_deg = round(math.degrees(math.atan2(ve, vn)) % 360.0)
        direction = min(100 * course_deg, 35999) if speed_cmps > 0 else ODID_DIRECTION_UNKNOWN_CDEG
        climb_cmps = max(-ODID_MAX_CLIMB_CMPS, min(ODID_MAX_CLIMB_CMPS, round(-vd * 100.0)))
        lat, lon = self._latlon(snap.pos_ned[0], snap.pos_ned[1])
        amsl = self.home.alt_m - snap.pos_ned[2]
        status = m.MAV_ODID_STATUS_GROUND if snap.landed_state == LANDED_ON_GROUND else m.MAV_ODID_STATUS_AIRBORNE
        seconds_past_hour = int(self._unix_s(snap) * 1000.0) % ODID_TIMESTAMP_MODULUS_MS / 1000.0
        return self._mav.open_drone_id_location_encode(
            0, MAV_COMP_ID_ALL, ODID_NO_ID, status, direction, speed_cmps, climb_cmps, lat, lon, amsl,
            float(round(amsl)), m.MAV_ODID_HEIGHT_REF_OVER_TAKEOFF, -snap.pos_ned[2], m.MAV_ODID_HOR_ACC_1_METER,
            m.MAV_ODID_VER_ACC_1_METER, m.MAV_ODID_VER_ACC_UNKNOWN, m.MAV_ODID_SPEED_ACC_0_3_METERS_PER_SECOND,
            seconds_past_hour, m.MAV_ODID_TIME_ACC_0_1_SECOND,
        )

    def _odid_system(self, snap: Snapshot) -> Any:
        """Remote ID system: the operator at the take-off point (home), nothing else declared."""
        m = self._m
        lat, lon = self._latlon(0.0, 0.0)
        return self._mav.open_drone_id_system_encode(
            0, MAV_COMP_ID_ALL, ODID_NO_ID, m.MAV_ODID_OPERATOR_LOCATION_TYPE_TAKEOFF,
            m.MAV_ODID_CLASSIFICATION_TYPE_UNDECLARED, lat, lon, 1, 0, ODID_UNKNOWN_ALTITUDE_M,
            ODID_UNKNOWN_ALTITUDE_M, m.MAV_ODID_CATEGORY_EU_UNDECLARED, m.MAV_ODID_CLASS_EU_UNDECLARED,
            self.home.alt_m, int(self._unix_s(snap)) - ODID_EPOCH_S,
        )

    def _ping(self, snap: Snapshot) -> Any:
        """A ping request (target 0/0): the client answers it."""
        self._ping_seq = (self._ping_seq + 1) % PING_SEQ_MODULUS
        return self._mav.ping_encode(self._us(snap), self._ping_seq, 0, 0)

    def _scaled_pressure(self, snap: Snapshot) -> Any:
        """SIH's barometer: the standard atmosphere at the estimate's altitude."""
        amsl = self.home.alt_m - snap.pos_ned[2]
        hpa = ISA_SEA_LEVEL_HPA * (1.0 - ISA_LAPSE_K_PER_M * amsl / ISA_TEMPERATURE_K) ** ISA_EXPONENT
        cdeg = round((ISA_SEA_LEVEL_C - ISA_LAPSE_K_PER_M * amsl) * 100.0)
        return self._mav.scaled_pressure_encode(self._ms(snap), hpa, 0.0, cdeg, 0)

    def _system_time(self, snap: Snapshot) -> Any:
        return self._mav.system_time_encode(int(self._unix_s(snap) * 1e6), self._ms(snap))

    def _link_node_status(self, snap: Snapshot) -> Any:
        """Buffers, rates and counters of the link: not modelled (PX4 sends the buffers as 0 too)."""
        return self._mav.link_node_status_encode(self._ms(snap), 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)

    def _current_mode(self, snap: Snapshot) -> Any:
        mode = snap.mode
        standard = self._standard_modes.get(mode, self._m.MAV_STANDARD_MODE_NON_STANDARD)
        return self._mav.current_mode_encode(standard, mode.custom_mode, mode.custom_mode)

    def _vibration(self, snap: Snapshot) -> Any:
        """SIH's IMU does not vibrate, nor clip."""
        return self._mav.vibration_encode(self._us(snap), 0.0, 0.0, 0.0, 0, 0, 0)

    def _time_estimate(self, snap: Snapshot) -> Any:
        """PX4 estimates only the safe return (RTL); the fake has no such estimate."""
        return self._mav.time_estimate_to_target_encode(NO_ESTIMATE_S, NO_ESTIMATE_S, NO_ESTIMATE_S, NO_ESTIMATE_S,
                                                        NO_ESTIMATE_S)

    def _current_event_sequence(self, snap: Snapshot) -> Any:
        """The fake sends no events: the latest sequence stays 0."""
        return self._mav.current_event_sequence_encode(0, 0)


def _upper_triangle(diagonal: tuple[float, ...]) -> tuple[float, ...]:
    """A 6x6 covariance's upper right triangle, row by row (MAVLink's layout): ``diagonal`` on it, NaN elsewhere."""
    n = len(diagonal)
    return tuple(diagonal[i] if i == j else NAN for i in range(n) for j in range(i, n))


def _type_mask(sp: PositionTarget) -> int:
    """POSITION_TARGET_TYPEMASK of a setpoint: PX4 sets the ignore bit of each NaN component."""
    mask = TYPEMASK_ACCEL | TYPEMASK_YAW_RATE
    for bit, v in zip(TYPEMASK_POS + TYPEMASK_VEL, sp.pos + sp.vel_ff, strict=True):
        if not math.isfinite(v):
            mask |= bit
    return mask if math.isfinite(sp.yaw) else mask | TYPEMASK_YAW
