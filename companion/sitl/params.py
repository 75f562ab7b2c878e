"""PX4 parameters that make PX4's SIH simulator (``sihsim_quadx``) fly a vehicle profile.

SIH models a quad-X with one number per effect: every rotor gives ``SIH_T_MAX * u`` of thrust and
``SIH_Q_MAX * u`` of torque for a command ``u`` in [0, 1] (after a first-order lag ``SIH_T_TAU``), the roll and
pitch moments use the arms ``SIH_L_ROLL`` / ``SIH_L_PITCH``, and drag is linear: ``-SIH_KDV * v`` (world
frame, the same on every axis) and ``-SIH_KDW * w`` (body rates, the same on every axis). Everything here is
derived from the profile; where SIH has one number for what the profile describes per axis, the comment
beside it says which value is used and why.

``SIH_ESC_MAXRPM`` belongs to the project's SIH patch (``sitl/sih-degradation.patch``): the patched SIH
reports ``rpm = SIH_ESC_MAXRPM * sqrt(thrust fraction)`` in ``esc_status``.
"""

from __future__ import annotations

import json
import logging
from typing import Literal

from companion.errors import ConfigError, InputError
from companion.profile import Vehicle

log = logging.getLogger(__name__)

ParamValue = int | float
ParamFormat = Literal["shell", "mavlink", "json"]
PARAM_FORMATS: tuple[ParamFormat, ...] = ("shell", "mavlink", "json")
JSON_SCHEMA = "companion.px4-params/1"
# QGroundControl parameter files: one "vehicle-id component-id name value type" line per parameter, the type
# being MAVLink's MAV_PARAM_TYPE (INT32 6, REAL32 9); PX4's autopilot is component 1 of vehicle 1.
QGC_VEHICLE_ID = 1
QGC_COMPONENT_ID = 1
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9

# SIH's quad-X layout, PX4 motor order: sign of (x forward, y right) of each rotor and its spin seen from
# above. SIH hard-codes this mixing (sih.cpp, generate_force_and_torques); a profile that differs cannot be
# flown by SIH with a parameter change.
SIH_QUADX_SIGNS: tuple[tuple[int, int], ...] = ((1, 1), (-1, -1), (1, -1), (-1, 1))
SIH_QUADX_SPINS: tuple[str, ...] = ("ccw", "ccw", "cw", "cw")
# Arms of the four rotors may differ by this much before the profile is refused (SIH has one arm per axis).
ARM_TOLERANCE_M = 1e-3

# Fixed settings of a SITL session driven by the companion (Python int = PX4 INT32, float = REAL32).
COM_OBL_RC_ACT_LAND = 4  # offboard lost, no RC: Land (what the service's safety model expects)
SYS_FAILURE_EN_ON = 1  # allow `failure ...` injection from the shell / MAVLink
MIS_TAKEOFF_ALT_M = 20.0  # `commander takeoff` climbs to the paper's 20 m start altitude


def _arm_m(vehicle: Vehicle, axis: int, field: str) -> float:
    """Common |offset| of the four rotors along one body axis, checked against SIH's quad-X layout."""
    motors = vehicle.model.motors
    offsets = [(m.x_m, m.y_m)[axis] for m in motors]
    for i, (offset, signs) in enumerate(zip(offsets, SIH_QUADX_SIGNS, strict=True), start=1):
        if offset * signs[axis] <= 0.0:
            raise ConfigError(vehicle.source, [f"motors[{i}].{field}: {offset} is not on SIH's quad-X side"])
    arm_m = sum(abs(o) for o in offsets) / len(offsets)
    for i, offset in enumerate(offsets, start=1):
        if abs(abs(offset) - arm_m) > ARM_TOLERANCE_M:
            raise ConfigError(
                vehicle.source,
                [f"motors[{i}].{field}: |{offset}| differs from the mean arm {arm_m:.6f} m (SIH: one arm per axis)"],
            )
    return arm_m


def px4_params(vehicle: Vehicle) -> dict[str, float]:
    """SIH and MPC parameters for ``vehicle``; raise :class:`ConfigError` if SIH cannot represent it."""
    spins = tuple(m.spin for m in vehicle.model.motors)
    if spins != SIH_QUADX_SPINS:
        raise ConfigError(vehicle.source, [f"motors.spin: {list(spins)}, SIH flies {list(SIH_QUADX_SPINS)}"])
    max_rpm2 = vehicle.max_rpm**2
    t_max_n = vehicle.thrust_coeff * max_rpm2
    return {
        "SIH_MASS": vehicle.mass_kg,
        "SIH_IXX": float(vehicle.inertia_kgm2[0]),
        "SIH_IYY": float(vehicle.inertia_kgm2[1]),
        "SIH_IZZ": float(vehicle.inertia_kgm2[2]),
        "SIH_T_MAX": t_max_n,
        "SIH_Q_MAX": vehicle.drag_coeff * max_rpm2,
        # SIH_L_ROLL multiplies the rotors' thrust into the roll moment: the lateral (y) offset; pitch: x.
        "SIH_L_ROLL": _arm_m(vehicle, 1, "y_m"),
        "SIH_L_PITCH": _arm_m(vehicle, 0, "x_m"),
        # One isotropic linear drag (world frame): the mean of the profile's three axes.
        "SIH_KDV": float(vehicle.drag_lin_ns_per_m.mean()),
        # One linear damping for all three body rates: the profile's yaw damping, the one that sets the spin
        # rate with a weak motor and yaw relaxed. Roll/pitch damping are left to PX4's rate loop (the
        # profiles have none, and SIH cannot give them a different value); the paper's quadratic rotational
        # drag (eq. 13) has no SIH counterpart.
        "SIH_KDW": float(vehicle.rot_damping_lin[2]),
        "SIH_T_TAU": vehicle.motor_time_constant_s,
        "SIH_ESC_MAXRPM": vehicle.max_rpm,
        # SIH's thrust is linear in the command from zero (no idle thrust, no THR_MDL_FAC curve), so the hover
        # command is weight / healthy max thrust; companion.sim's hover_command is lower because the fake
        # autopilot's motors give idle-rpm thrust at command 0.
        "MPC_THR_HOVER": vehicle.weight_n / (len(vehicle.yaw_sign) * t_max_n),
    }


def session_params() -> dict[str, ParamValue]:
    """Fixed settings a SITL session with the companion needs, independent of the vehicle."""
    return {
        "COM_OBL_RC_ACT": COM_OBL_RC_ACT_LAND,
        "SYS_FAILURE_EN": SYS_FAILURE_EN_ON,
        "MIS_TAKEOFF_ALT": MIS_TAKEOFF_ALT_M,
    }


def sitl_params(vehicle: Vehicle, *, session: bool = True) -> dict[str, ParamValue]:
    """Everything a SITL session sets: the vehicle's SIH/MPC parameters, then (``session``) the session settings."""
    params: dict[str, ParamValue] = dict(px4_params(vehicle))
    if session:
        params.update(session_params())
    log.debug("SITL parameters for %s: %s", vehicle.name, params)
    return params


def is_int_param(value: ParamValue) -> bool:
    """PX4 type of a value from :func:`sitl_params`: int parameters are Python ints, the rest REAL32."""
    return isinstance(value, int) and not isinstance(value, bool)


def format_value(value: ParamValue) -> str:
    """A parameter value as the pxh shell's ``param set`` takes it (ints without a decimal point)."""
    if is_int_param(value):
        return str(value)
    return f"{value:.7g}"


def parse_format(text: str) -> ParamFormat:
    """``--format`` value; an unknown one is an :class:`InputError` naming the option."""
    for fmt in PARAM_FORMATS:
        if text == fmt:
            return fmt
    raise InputError(f"--format: {text!r} is not one of {', '.join(PARAM_FORMATS)}")


def render_params(params: dict[str, ParamValue], fmt: ParamFormat, profile: str) -> str:
    """Parameters as text: ``param set`` lines for the pxh shell, a QGroundControl parameter file, or JSON."""
    if fmt == "json":
        return json.dumps({"schema": JSON_SCHEMA, "profile": profile, "params": params}, indent=2)
    if fmt == "shell":
        return "\n".join(f"param set {name} {format_value(value)}" for name, value in params.items())
    rows = [f"# PX4 parameters for profile {profile}", "# Vehicle-Id Component-Id Name Value Type"]
    for name, value in params.items():
        kind = MAV_PARAM_TYPE_INT32 if is_int_param(value) else MAV_PARAM_TYPE_REAL32
        rows.append(f"{QGC_VEHICLE_ID}\t{QGC_COMPONENT_ID}\t{name}\t{format_value(value)}\t{kind}")
    return "\n".join(rows)
