"""Telemetry samples as small frozen values (PX4 frames: NED world, FRD body), free of MAVSDK types."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Kinematics:
    position_ned_m: tuple[float, float, float]
    velocity_ned_mps: tuple[float, float, float]


@dataclass(frozen=True)
class AttitudeState:
    euler_ned_rad: tuple[float, float, float]  # roll, pitch, yaw (FRD body in NED)


@dataclass(frozen=True)
class Imu:
    accel_frd_mps2: tuple[float, float, float]  # specific force (acceleration minus gravity), body FRD


@dataclass(frozen=True)
class FlightStatus:
    armed: bool
    in_air: bool
    landed_state: str  # MAVSDK LandedState name: ON_GROUND, IN_AIR, TAKING_OFF, LANDING, UNKNOWN
    flight_mode: str  # MAVSDK FlightMode name: OFFBOARD, HOLD, LAND, POSCTL, ...


@dataclass(frozen=True)
class ActuatorOutputs:
    active: int  # PX4 puts the output count here
    actuator: tuple[float, ...]  # raw outputs (PWM microseconds on PX4)


@dataclass(frozen=True)
class RawMessage:
    fields_json: str  # a MavlinkDirect message's fields, parsed by the detector's adapters


@dataclass(frozen=True)
class HomePosition:
    lat_deg: float
    lon_deg: float
    alt_m: float
