"""Configuration of the fake autopilot (frozen dataclasses; every field has a PX4-like default)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

from companion.errors import InputError
from companion.model.motor import DegradationLaw
from companion.sim.estimator import EstimatorConfig
from companion.sim.vehicle import GustConfig

N_MOTORS = 4
MIN_PROP_SCALE, MAX_PROP_SCALE = 0.5, 1.5  # a propeller outside this is another propeller, not a worn one


@dataclass(frozen=True)
class NoiseConfig:
    """White noise (1 sigma) added to the telemetry, like an EKF output; the controller flies on truth."""

    position_m: float = 0.02
    velocity_mps: float = 0.02
    altitude_m: float = 0.03
    attitude_rad: float = 0.002
    rate_radps: float = 0.003
    rpm_fraction: float = 0.02  # ESC rpm, relative
    current_fraction: float = 0.03
    accel_mps2: float = 0.05  # the IMU's filtered specific force

    @classmethod
    def off(cls) -> NoiseConfig:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ScheduledFault:
    """Degrade ``motor`` (1-based, PX4 order) to ``effectiveness`` under ``law`` at sim time ``at_s``."""

    at_s: float
    motor: int
    effectiveness: float
    law: DegradationLaw = "cap"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.at_s) and self.at_s >= 0.0):
            raise InputError(f"fault time must be >= 0 s, got {self.at_s}")
        if not 1 <= self.motor <= N_MOTORS:
            raise InputError(f"fault motor must be 1..{N_MOTORS}, got {self.motor}")
        if not (math.isfinite(self.effectiveness) and 0.0 <= self.effectiveness <= 1.0):
            raise InputError(f"fault effectiveness must be in [0, 1], got {self.effectiveness}")
        if self.law not in ("cap", "scale"):
            raise InputError(f"fault law must be 'cap' or 'scale', got {self.law!r}")


def faults_from_limits(at_s: float, motor_limits: tuple[float, ...], law: DegradationLaw) -> tuple[ScheduledFault, ...]:
    """One scheduled fault per motor whose limit is below 1 (motor numbers 1-based, PX4 order)."""
    return tuple(ScheduledFault(at_s, i + 1, e, law) for i, e in enumerate(motor_limits) if e < 1.0)


MIN_SYSTEM_ID, MAX_SYSTEM_ID = 1, 254  # MAVLink system ids (0 broadcast, 255 ground stations)
# Default stream rates [Hz]: PX4 v1.16's onboard MAVLink instance (mavlink_main.cpp, MAVLINK_MODE_ONBOARD, as
# measured on SITL with an S500 SIH hovering), plus HEARTBEAT (always 1 Hz), MISSION_CURRENT (the mission
# manager's 1 Hz) and CURRENT_EVENT_SEQUENCE (the events protocol's 3 s). 0 = off until requested, like PX4's
# ACTUATOR_OUTPUT_STATUS. The fake's older streams come first, in their old order: the streams with noise draw it
# in this order.
DEFAULT_STREAM_RATES_HZ: Mapping[str, float] = MappingProxyType(
    {
        "HEARTBEAT": 1.0,
        "SYS_STATUS": 5.0,
        "EXTENDED_SYS_STATE": 5.0,
        "ATTITUDE": 100.0,
        "ATTITUDE_QUATERNION": 50.0,
        "LOCAL_POSITION_NED": 30.0,
        "GLOBAL_POSITION_INT": 50.0,
        "GPS_RAW_INT": 8.0,  # PX4: every GPS fix (SIH's GPS)
        "VFR_HUD": 10.0,
        "HOME_POSITION": 0.5,
        "BATTERY_STATUS": 0.5,
        "ACTUATOR_OUTPUT_STATUS": 0.0,
        "ESC_STATUS": 10.0,
        "ESC_INFO": 10.0,
        "HIL_STATE_QUATERNION": 0.0,  # ground truth, on request (like PX4's SIH)
        "HIGHRES_IMU": 50.0,
        "TIMESYNC": 10.0,
        "ALTITUDE": 10.0,
        "DISTANCE_SENSOR": 10.0,
        "ODOMETRY": 30.0,
        "ATTITUDE_TARGET": 10.0,
        "POSITION_TARGET_LOCAL_NED": 10.0,
        "POSITION_TARGET_GLOBAL_INT": 10.0,
        "SERVO_OUTPUT_RAW": 10.0,
        "MISSION_CURRENT": 1.0,
        "ESTIMATOR_STATUS": 1.0,
        "OPEN_DRONE_ID_LOCATION": 1.0,
        "OPEN_DRONE_ID_SYSTEM": 1.0,
        "PING": 1.0,
        "SCALED_PRESSURE": 1.0,
        "SYSTEM_TIME": 1.0,
        "LINK_NODE_STATUS": 1.0,
        "CURRENT_MODE": 0.5,
        "VIBRATION": 0.5,
        "TIME_ESTIMATE_TO_TARGET": 0.5,
        "CURRENT_EVENT_SEQUENCE": 1.0 / 3.0,
    }
)
# At their default rate these streams draw fresh noise at the fake's rates from before it took PX4's onboard
# table, and repeat the last draw in between: the generator is shared with the gusts and the estimator, so a
# seed flies the flight it flew before (a rate a client sets draws at that rate, as always).
NOISE_RATES_HZ: Mapping[str, float] = MappingProxyType(
    {"ATTITUDE": 50.0, "GLOBAL_POSITION_INT": 30.0, "GPS_RAW_INT": 5.0}
)


def _frozen(m: Mapping[str, float]) -> Mapping[str, float]:
    return MappingProxyType(dict(m))


@dataclass(frozen=True)
class FakeConfig:
    """How to run one fake autopilot. Positions are in the paper's ENU frame about home, metres."""

    host: str = "127.0.0.1"
    port: int = 0  # 0: pick a free port (see FakeAutopilot.port)
    remote: str | None = None  # also send to HOST:PORT (PX4's API link sends to 127.0.0.1:14540)
    physics_rate_hz: float = 250.0
    position_rate_hz: float = 50.0
    spawn_enu_m: tuple[float, float, float] | None = None  # None: on the ground at home, disarmed
    spawn_heading_deg: float = 0.0  # NED heading (0 = north)
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    motor_limits: tuple[float, ...] = (1.0,) * N_MOTORS
    motor_laws: tuple[DegradationLaw, ...] = ("cap", "cap", "cap", "cap")
    # worn or mismatched propellers: each rotor's thrust (and drag) over the profile's, at the same rotor speed
    prop_thrust_scales: tuple[float, ...] = (1.0,) * N_MOTORS
    faults: tuple[ScheduledFault, ...] = ()
    esc_telemetry: bool = True  # False: like PX4 SIH, actuator outputs only
    # PX4 v1.16 sends no extra HEARTBEAT on a mode or arming change: it shows on the next 1 Hz beat (SITL:
    # 0.04-1.0 s after the ACK). True restores the old, kinder behaviour of this fake.
    heartbeat_on_change: bool = False
    stream_rates_hz: Mapping[str, float] = field(default_factory=lambda: _frozen({}))
    params: Mapping[str, float] = field(default_factory=lambda: _frozen({}))
    seed: int = 0
    system_id: int = 1  # MAV_SYS_ID; PX4 SITL instance N is system N + 1
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    gust: GustConfig = field(default_factory=GustConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)  # PX4's estimate errors (SITL-measured)
    crash_speed_mps: float = 1.0
    crash_tilt_deg: float = 60.0
    record_path: Path | None = None
    record_rate_hz: float = 50.0
    max_catchup_s: float = 0.25  # beyond this the sim drops time instead of running faster than real time

    def __post_init__(self) -> None:
        if not 50.0 <= self.physics_rate_hz <= 2000.0:
            raise InputError(f"physics rate must be in 50..2000 Hz, got {self.physics_rate_hz}")
        if not 1.0 <= self.position_rate_hz <= self.physics_rate_hz:
            raise InputError(f"position rate must be in 1..{self.physics_rate_hz} Hz, got {self.position_rate_hz}")
        if not 0 <= self.port <= 65535:
            raise InputError(f"port must be 0..65535, got {self.port}")
        if len(self.motor_limits) != N_MOTORS or len(self.motor_laws) != N_MOTORS:
            raise InputError(f"motor_limits and motor_laws need {N_MOTORS} entries")
        for e in self.motor_limits:
            if not (math.isfinite(e) and 0.0 <= e <= 1.0):
                raise InputError(f"motor limits must be fractions in [0, 1], got {self.motor_limits}")
        if len(self.prop_thrust_scales) != N_MOTORS or not all(
            math.isfinite(k) and MIN_PROP_SCALE <= k <= MAX_PROP_SCALE for k in self.prop_thrust_scales
        ):
            raise InputError(f"prop thrust scales need {N_MOTORS} factors in [{MIN_PROP_SCALE}, {MAX_PROP_SCALE}], "
                             f"got {self.prop_thrust_scales}")
        for law in self.motor_laws:
            if law not in ("cap", "scale"):
                raise InputError(f"motor laws must be 'cap' or 'scale', got {self.motor_laws}")
        if self.spawn_enu_m is not None and not all(math.isfinite(v) for v in self.spawn_enu_m):
            raise InputError(f"spawn position must be finite, got {self.spawn_enu_m}")
        if self.spawn_enu_m is not None and self.spawn_enu_m[2] < 0.0:
            raise InputError(f"spawn altitude must be >= 0 m, got {self.spawn_enu_m[2]}")
        unknown = set(self.stream_rates_hz) - set(DEFAULT_STREAM_RATES_HZ)
        if unknown:
            raise InputError(f"unknown streams {sorted(unknown)}; known: {sorted(DEFAULT_STREAM_RATES_HZ)}")
        if self.crash_speed_mps <= 0.0 or self.record_rate_hz <= 0.0:
            raise InputError("crash_speed_mps and record_rate_hz must be positive")
        if self.remote is not None:
            parse_hostport(self.remote)
        if not MIN_SYSTEM_ID <= self.system_id <= MAX_SYSTEM_ID:
            raise InputError(f"system_id must be {MIN_SYSTEM_ID}..{MAX_SYSTEM_ID}, got {self.system_id}")

    @property
    def dt_s(self) -> float:
        return 1.0 / self.physics_rate_hz


def parse_hostport(text: str) -> tuple[str, int]:
    """``"127.0.0.1:14540"`` or ``"udpout://127.0.0.1:14540"`` -> (host, port)."""
    t = text.strip()
    for prefix in ("udpout://", "udp://", "udpin://"):
        if t.startswith(prefix):
            t = t[len(prefix) :]
    host, sep, port = t.rpartition(":")
    if not sep or not host:
        raise InputError(f"remote {text!r}: expected HOST:PORT, e.g. 127.0.0.1:14540")
    try:
        p = int(port)
    except ValueError:
        raise InputError(f"remote {text!r}: port {port!r} is not a number") from None
    if not 1 <= p <= 65535:
        raise InputError(f"remote {text!r}: port must be 1..65535")
    return host, p
