"""Telemetry streams: which message is due when (SET_MESSAGE_INTERVAL changes it), and how each is built.

Values are the truth plus white noise (``NoiseConfig``), in PX4's frames and units. ESC_STATUS / ESC_INFO can
be switched off altogether (PX4 SIH publishes no ESC telemetry); requests for them are then accepted but
nothing is sent, as PX4 does for a stream without data.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np

from companion.profile import Vehicle
from companion.sim.config import DEFAULT_STREAM_RATES_HZ, NoiseConfig
from companion.sim.controller import NedState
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


@dataclass
class _Stream:
    interval_s: float  # <= 0: off
    default_s: float
    next_s: float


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
        self._builders = {
            "HEARTBEAT": self.heartbeat,
            "SYS_STATUS": self._sys_status,
            "EXTENDED_SYS_STATE": self._extended_sys_state,
            "ATTITUDE": self._attitude,
            "ATTITUDE_QUATERNION": self._attitude_quaternion,
            "LOCAL_POSITION_NED": self._local_position,
            "GLOBAL_POSITION_INT": self._global_position,
            "GPS_RAW_INT": self._gps_raw,
            "VFR_HUD": self._vfr_hud,
            "HOME_POSITION": self._home_position_snap,
            "BATTERY_STATUS": self._battery,
            "ACTUATOR_OUTPUT_STATUS": self._actuator_outputs,
            "ESC_STATUS": self._esc_status,
            "ESC_INFO": self._esc_info,
            "HIL_STATE_QUATERNION": self._hil_state_quaternion,
            "HIGHRES_IMU": self._highres_imu,
        }
        self._ids = {int(getattr(mavlink, f"MAVLINK_MSG_ID_{name}")): name for name in self._builders}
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
        self._streams: dict[str, _Stream] = {}
        for name, default_hz in DEFAULT_STREAM_RATES_HZ.items():
            hz = float(rates_hz.get(name, default_hz))
            interval = 1.0 / hz if hz > 0.0 else 0.0
            self._streams[name] = _Stream(interval, interval, 0.0)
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
        """The streams due at ``now_s``, in their fixed order; each is then scheduled for its next time."""
        out: list[str] = []
        if now_s < self._next_due_s:
            return out
        earliest = math.inf
        for name, s in self._streams.items():
            if s.interval_s <= 0.0:
                continue
            if now_s >= s.next_s:
                s.next_s += s.interval_s
                if s.next_s <= now_s:  # fell behind (or just enabled): do not burst
                    s.next_s = now_s + s.interval_s
                out.append(name)
            earliest = min(earliest, s.next_s)
        self._next_due_s = earliest
        return out

    def build(self, name: str, snap: Snapshot) -> Any | None:
        return self._builders[name](snap)

    def skip(self, name: str) -> None:
        """Draw the noise that building ``name`` would (and count an ESC_INFO), and build nothing: for a message
        nobody reads, so that every later message is still the one it would have been."""
        for sigma, k in self._noise_terms(name):
            if sigma > 0.0:
                self._draws.take(k)
        if name == "ESC_INFO" and self.esc_telemetry:
            self._esc_counter = (self._esc_counter + 1) % ESC_COUNTER_MODULUS

    def build_id(self, msg_id: int, snap: Snapshot) -> Any | None:
        name = self._ids.get(msg_id)
        return None if name is None else self._builders[name](snap)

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

    def _attitude_noisy(self, snap: Snapshot) -> tuple[list[float], list[float]]:
        n0, n1, n2, m0, m1, m2 = self._noise("ATTITUDE")
        roll, pitch, yaw = snap.euler_ned
        p, q, r = snap.rates_frd
        return [roll + n0, pitch + n1, (yaw + n2 + math.pi) % (2.0 * math.pi) - math.pi], [p + m0, q + m1, r + m2]

    def _attitude(self, snap: Snapshot) -> Any:
        e, r = self._attitude_noisy(snap)
        return self._mav.attitude_encode(self._ms(snap), e[0], e[1], e[2], r[0], r[1], r[2])

    def _attitude_quaternion(self, snap: Snapshot) -> Any:
        # small-angle noise applied to the quaternion's vector part, then renormalized
        n0, n1, n2, m0, m1, m2 = self._noise("ATTITUDE_QUATERNION")
        w, x, y, z = snap.q
        x, y, z = x + n0, y + n1, z + n2
        n = math.sqrt(w * w + x * x + y * y + z * z)
        p, q, r = snap.rates_frd
        return self._mav.attitude_quaternion_encode(self._ms(snap), w / n, x / n, y / n, z / n, p + m0, q + m1, r + m2)

    def _pos_vel(self, snap: Snapshot, name: str) -> tuple[list[float], list[float]]:
        nn, ne, nd, vn, ve, vd = self._noise(name)
        n, e, d = snap.pos_ned
        vx, vy, vz = snap.vel_ned
        return [n + nn, e + ne, d + nd], [vx + vn, vy + ve, vz + vd]

    def _highres_imu(self, snap: Snapshot) -> Any:
        """The accelerometer and gyro (fields_updated: the accelerometer and gyro bits only)."""
        n0, n1, n2, m0, m1, m2 = self._noise("HIGHRES_IMU")
        ax, ay, az = snap.accel_frd
        p, q, r = snap.rates_frd
        return self._mav.highres_imu_encode(self._us(snap), ax + n0, ay + n1, az + n2, p + m0, q + m1, r + m2, 0.0,
                                            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, HIGHRES_IMU_ACCEL_GYRO)

    def _local_position(self, snap: Snapshot) -> Any:
        p, v = self._pos_vel(snap, "LOCAL_POSITION_NED")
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

    def _global_position(self, snap: Snapshot) -> Any:
        p, v = self._pos_vel(snap, "GLOBAL_POSITION_INT")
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

    def _gps_raw(self, snap: Snapshot) -> Any:
        p, v = self._pos_vel(snap, "GPS_RAW_INT")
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

    def _esc_status(self, snap: Snapshot) -> Any | None:
        if not self.esc_telemetry:
            return None
        online = snap.esc_online
        noise = self._noise("ESC_STATUS")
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
