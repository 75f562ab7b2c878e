"""The fake autopilot's parameters: PX4 names, types and defaults, and a store speaking PX4's encoding.

PX4 sends every parameter in PARAM_VALUE's float field *bytewise* (an INT32 parameter's bits are copied into
the float), and MAVSDK decodes it that way for a PX4 autopilot; ``get_param_int`` needs type INT32 and
``get_param_float`` type REAL32. A PARAM_SET whose type differs from the parameter's is refused here (PX4 would
reinterpret the bits); the echoed PARAM_VALUE then carries the old value and MAVSDK reports a failure.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from enum import IntEnum

from companion.errors import InputError

log = logging.getLogger(__name__)


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values PX4 uses."""

    INT32 = 6
    REAL32 = 9


PARAM_ID_LEN = 16  # MAVLink's param_id is char[16]


@dataclass(frozen=True)
class ParamSpec:
    name: str
    type: ParamType
    default: float
    description: str

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= PARAM_ID_LEN:
            raise ValueError(f"parameter name {self.name!r} does not fit MAVLink's {PARAM_ID_LEN} characters")


def _f(name: str, default: float, description: str) -> ParamSpec:
    return ParamSpec(name, ParamType.REAL32, default, description)


def _i(name: str, default: int, description: str) -> ParamSpec:
    return ParamSpec(name, ParamType.INT32, float(default), description)


N_MOTORS = 4

# PX4 v1.16 defaults unless noted; gains are for the fake's cascade (normalized torque per rad/s).
PARAM_SPECS: tuple[ParamSpec, ...] = (
    # commander / failsafes
    _f("COM_OF_LOSS_T", 1.0, "offboard setpoint timeout [s]"),
    _i(
        "COM_OBL_RC_ACT",
        0,
        "offboard loss action: 0 Position 1 Altitude 2 Manual 3 Return 4 Land 5 Hold 6 Term 7 Disarm",
    ),
    _i("COM_ACT_FAIL_ACT", 0, "actuator failure action: 0 warn 1 Hold 2 Land 3 RTL 4 Terminate"),
    _f("COM_DISARM_LAND", 2.0, "auto-disarm after landing [s] (<=0 off)"),
    _f("COM_DISARM_PRFLT", 10.0, "auto-disarm if no takeoff after arming [s] (<=0 off)"),
    _i("SYS_FAILURE_EN", 0, "enable failure injection (MAV_CMD_INJECT_FAILURE)"),
    # position control
    _f("MPC_THR_HOVER", 0.5, "hover thrust guess (normalized)"),
    _f("MPC_THR_MIN", 0.12, "minimum collective thrust in position control"),
    _f("MPC_THR_MAX", 1.0, "maximum collective thrust in position control"),
    _f("MPC_XY_P", 0.95, "horizontal position gain"),
    _f("MPC_Z_P", 1.0, "vertical position gain"),
    _f("MPC_XY_VEL_P_ACC", 1.8, "horizontal velocity P [m/s^2 per m/s]"),
    _f("MPC_XY_VEL_I_ACC", 0.4, "horizontal velocity I"),
    _f("MPC_XY_VEL_D_ACC", 0.2, "horizontal velocity D"),
    _f("MPC_Z_VEL_P_ACC", 4.0, "vertical velocity P"),
    _f("MPC_Z_VEL_I_ACC", 2.0, "vertical velocity I"),
    _f("MPC_Z_VEL_D_ACC", 0.0, "vertical velocity D"),
    _f("MPC_XY_VEL_MAX", 12.0, "maximum horizontal speed [m/s]"),
    _f("MPC_XY_CRUISE", 5.0, "horizontal cruise speed in auto modes [m/s]"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, "maximum climb speed [m/s]"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, "maximum descent speed [m/s]"),
    _f("MPC_Z_V_AUTO_DN", 1.5, "auto descent speed above MPC_LAND_ALT1 [m/s]"),
    _f("MPC_TILTMAX_AIR", 45.0, "maximum tilt [deg]"),
    _f("MPC_TKO_SPEED", 1.5, "takeoff climb speed [m/s]"),
    _f("MPC_LAND_SPEED", 0.7, "landing descent speed below MPC_LAND_ALT2 [m/s]"),
    _f("MPC_LAND_ALT1", 10.0, "altitude where the landing descent starts slowing [m]"),
    _f("MPC_LAND_ALT2", 5.0, "altitude below which the landing descends at MPC_LAND_SPEED [m]"),
    _f("MIS_TAKEOFF_ALT", 2.5, "default takeoff altitude [m]"),
    _f("RTL_RETURN_ALT", 30.0, "return altitude [m]"),
    # attitude control
    _f("MC_ROLL_P", 6.5, "roll angle gain [1/s]"),
    _f("MC_PITCH_P", 6.5, "pitch angle gain [1/s]"),
    _f("MC_YAW_P", 2.8, "yaw angle gain [1/s]"),
    _f("MC_YAW_WEIGHT", 0.4, "yaw weight in the attitude error"),
    _f("MC_ROLLRATE_MAX", 220.0, "maximum roll rate [deg/s]"),
    _f("MC_PITCHRATE_MAX", 220.0, "maximum pitch rate [deg/s]"),
    _f("MC_YAWRATE_MAX", 200.0, "maximum yaw rate [deg/s]"),
    # rate control (PX4 x500 defaults; well damped on the S500 model with its 40 ms motors)
    _f("MC_ROLLRATE_P", 0.15, "roll rate P"),
    _f("MC_ROLLRATE_I", 0.2, "roll rate I"),
    _f("MC_ROLLRATE_D", 0.003, "roll rate D"),
    _f("MC_ROLLRATE_FF", 0.0, "roll rate feedforward"),
    _f("MC_ROLLRATE_K", 1.0, "roll rate gain scale (P, I, D)"),
    _f("MC_RR_INT_LIM", 0.3, "roll rate integrator limit"),
    _f("MC_PITCHRATE_P", 0.15, "pitch rate P"),
    _f("MC_PITCHRATE_I", 0.2, "pitch rate I"),
    _f("MC_PITCHRATE_D", 0.003, "pitch rate D"),
    _f("MC_PITCHRATE_FF", 0.0, "pitch rate feedforward"),
    _f("MC_PITCHRATE_K", 1.0, "pitch rate gain scale (P, I, D)"),
    _f("MC_PR_INT_LIM", 0.3, "pitch rate integrator limit"),
    _f("MC_YAWRATE_P", 0.2, "yaw rate P"),
    _f("MC_YAWRATE_I", 0.1, "yaw rate I"),
    _f("MC_YAWRATE_D", 0.0, "yaw rate D"),
    _f("MC_YAWRATE_FF", 0.0, "yaw rate feedforward (not scaled by MC_YAWRATE_K)"),
    _f("MC_YAWRATE_K", 1.0, "yaw rate gain scale (P, I, D)"),
    _f("MC_YR_INT_LIM", 0.3, "yaw rate integrator limit"),
    # failure detection (read by the service; the fake does not act on them)
    _i("FD_ACT_EN", 0, "actuator failure detection (ESC current), not simulated"),
    # simulation (fake only)
    *(_f(f"SIM_MOT{i}_EFF", 1.0, f"motor {i} effectiveness: fraction of max rotor speed") for i in range(1, 5)),
    *(_i(f"SIM_MOT{i}_LAW", 0, f"motor {i} degradation law: 0 cap, 1 scale") for i in range(1, 5)),
    # the same controls under the names of the project's SIH patch for PX4 SITL (sitl/), so one script drives both
    *(_f(f"SIH_MOT_EFF{i}", 1.0, f"motor {i} rotor-speed efficiency (alias of SIM_MOT{i}_EFF)") for i in range(1, 5)),
    _i("SIH_MOT_MODE", 0, "degradation law of every motor: 0 cap, 1 scale (sets SIM_MOTn_LAW)"),
    _i("SIH_ESC_EN", 1, "1: ESC_STATUS/ESC_INFO telemetry; 0: actuator outputs only, like stock SIH"),
    _f("SIM_MOT_SLOW_EFF", 0.6, "effectiveness applied by MAV_CMD_INJECT_FAILURE motor 'slow'"),
    _i("SIM_OFFB_REJECT", 0, "1: refuse every switch to OFFBOARD (DENIED), to test a companion's fallback"),
)

ParamListener = Callable[[str, float], None]


def encode_value(value: float, ptype: ParamType) -> float:
    """The float to put on the wire (PX4's bytewise encoding)."""
    if ptype is ParamType.INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_value(wire: float, ptype: int) -> float:
    """Inverse of :func:`encode_value`; raises InputError for types PX4 does not use."""
    if ptype == ParamType.INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    if ptype == ParamType.REAL32:
        return float(wire)
    raise InputError(f"unsupported parameter type {ptype}")


class ParamStore:
    """Name -> value, with PX4's ordering (index = position in :data:`PARAM_SPECS`) and change listeners."""

    def __init__(self, overrides: Mapping[str, float] | None = None) -> None:
        self._specs = {s.name: s for s in PARAM_SPECS}
        self._order = [s.name for s in PARAM_SPECS]
        self._values = {s.name: s.default for s in PARAM_SPECS}
        self._listeners: list[ParamListener] = []
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __len__(self) -> int:
        return len(self._order)

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)

    def spec(self, name: str) -> ParamSpec:
        try:
            return self._specs[name]
        except KeyError:
            raise InputError(f"unknown parameter {name!r}") from None

    def index(self, name: str) -> int:
        return self._order.index(name)

    def name_at(self, index: int) -> str | None:
        return self._order[index] if 0 <= index < len(self._order) else None

    def get(self, name: str) -> float:
        return self._values[self.spec(name).name]

    def get_int(self, name: str) -> int:
        return int(self.get(name))

    def set(self, name: str, value: float) -> float:
        """Set a value (rounded for INT32; PX4 does not range-check) and notify listeners; returns it."""
        spec = self.spec(name)
        v = float(value)
        if not math.isfinite(v):
            raise InputError(f"parameter {name}: value must be finite, got {value}")
        if spec.type is ParamType.INT32:
            v = float(round(v))
        if self._values[name] != v:
            self._values[name] = v
            log.debug("param %s = %s", name, v)
            for cb in self._listeners:
                cb(name, v)
        return v

    def subscribe(self, listener: ParamListener) -> None:
        self._listeners.append(listener)

    def snapshot(self) -> dict[str, float]:
        return dict(self._values)
