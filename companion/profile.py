"""Vehicle profiles: TOML files validated by pydantic, turned into a frozen :class:`Vehicle` for the hot loop.

A profile describes one airframe with SI units in every field name. Motor geometry is given the way PX4
configures it (``CA_ROTORn_PX/PY``: body FRD, x forward, y right, metres) and in PX4's motor order; the model
converts it to the paper's body frame (x forward, y left, z up) when it builds the mixer.

Rotor speed is in rpm throughout, as in the paper's Table 1 (thrust ``b * rpm**2``).

The output-to-rpm curve (used by the fake autopilot and the detector) follows PX4's thrust model:
normalized command ``c`` in [0, 1] (PWM ``pwm_min_us + c * (pwm_max_us - pwm_min_us)``) gives the normalized
thrust ``t = (1 - k) c + k c**2`` with ``k = thrust_model_factor`` (PX4's ``THR_MDL_FAC``), and the rotor speed
is ``rpm = sqrt(idle_rpm**2 + t * (max_rpm**2 - idle_rpm**2))``, so that thrust ~ rpm**2 holds exactly.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from companion.errors import ConfigError
from companion.fileformats import parse_toml_model, read_text

FloatArray = npt.NDArray[np.float64]

BUNDLED_PROFILES = ("s500", "x500")
# Two rotors closer than this fraction of the longest arm are one rotor counted twice (a copy-paste slip).
MIN_ROTOR_SPACING_FRACTION = 0.1
# Condition number of the normalized allocation (thrust, roll, pitch, yaw per rotor) above which the layout
# cannot command roll, pitch and yaw independently (a regular quad-X is 1).
MAX_ALLOCATION_CONDITION = 20.0

Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class VehicleSection(_Strict):
    name: str = Field(min_length=1)
    description: str = ""
    mass_kg: Positive
    gravity_mps2: Positive = 9.81


class InertiaSection(_Strict):
    ixx_kgm2: Positive
    iyy_kgm2: Positive
    izz_kgm2: Positive
    rotor_total_inertia_kgm2: NonNegative  # J_T of eq. (14)


class AeroSection(_Strict):
    # eq. (4): translational drag, force = -k * velocity
    drag_x_ns_per_m: NonNegative
    drag_y_ns_per_m: NonNegative
    drag_z_ns_per_m: NonNegative
    # eq. (13): rotational drag, torque = -k * rate * |rate|
    rot_drag_roll_nms2_per_rad2: NonNegative
    rot_drag_pitch_nms2_per_rad2: NonNegative
    rot_drag_yaw_nms2_per_rad2: NonNegative
    # Linear rotational damping (not in the paper; rotor inflow damping dominates a real airframe's yaw).
    rot_damping_roll_nms_per_rad: NonNegative = 0.0
    rot_damping_pitch_nms_per_rad: NonNegative = 0.0
    rot_damping_yaw_nms_per_rad: NonNegative = 0.0


class RotorSection(_Strict):
    thrust_coeff_n_per_rpm2: Positive  # b
    drag_coeff_nm_per_rpm2: Positive  # d
    max_rpm: Positive
    idle_rpm: NonNegative
    time_constant_s: Positive
    thrust_model_factor: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 0.0

    @model_validator(mode="after")
    def _idle_below_max(self) -> RotorSection:
        if self.idle_rpm >= self.max_rpm:
            raise ValueError(f"idle_rpm ({self.idle_rpm}) must be below max_rpm ({self.max_rpm})")
        return self


class ActuatorSection(_Strict):
    pwm_min_us: Positive
    pwm_max_us: Positive
    pwm_disarmed_us: NonNegative

    @model_validator(mode="after")
    def _ordered(self) -> ActuatorSection:
        if not self.pwm_min_us < self.pwm_max_us:
            raise ValueError(f"pwm_min_us ({self.pwm_min_us}) must be below pwm_max_us ({self.pwm_max_us})")
        return self


class MotorSection(_Strict):
    x_m: Finite  # forward (FRD), PX4 CA_ROTORn_PX
    y_m: Finite  # right (FRD), PX4 CA_ROTORn_PY
    spin: Literal["ccw", "cw"]  # seen from above


class LimitsSection(_Strict):
    max_tilt_rad: Annotated[float, Field(gt=0.0, lt=math.pi / 2, allow_inf_nan=False)]
    max_body_rate_radps: Positive
    max_yaw_rate_radps: Positive
    max_horizontal_speed_mps: Positive
    max_climb_speed_mps: Positive
    max_descent_speed_mps: Positive
    touchdown_speed_mps: Annotated[float, Field(gt=0.0, le=0.5, allow_inf_nan=False)] = 0.5


class ProfileModel(_Strict):
    """The TOML document, section by section."""

    vehicle: VehicleSection
    inertia: InertiaSection
    aero: AeroSection
    rotor: RotorSection
    actuator: ActuatorSection
    motors: list[MotorSection] = Field(min_length=4, max_length=4)
    limits: LimitsSection

    @model_validator(mode="after")
    def _geometry(self) -> ProfileModel:
        for i, m in enumerate(self.motors, start=1):
            if math.hypot(m.x_m, m.y_m) < 1e-3:
                raise ValueError(f"motors[{i}] sits on the centre of mass (x_m = y_m = 0)")
        spins = [m.spin for m in self.motors]
        if spins.count("ccw") != 2:
            raise ValueError(f"motors: a quadrotor needs two ccw and two cw motors, got {spins}")
        max_thrust_n = len(self.motors) * self.rotor.thrust_coeff_n_per_rpm2 * self.rotor.max_rpm**2
        weight_n = self.vehicle.mass_kg * self.vehicle.gravity_mps2
        if not max_thrust_n > weight_n:
            raise ValueError(
                f"rotor: all motors at max_rpm give {max_thrust_n:.3g} N, not more than the weight {weight_n:.3g} N "
                "(vehicle.mass_kg): this vehicle cannot fly even healthy"
            )
        arm_m = max(math.hypot(m.x_m, m.y_m) for m in self.motors)
        for j, b in enumerate(self.motors, start=1):
            for i, a in enumerate(self.motors[: j - 1], start=1):
                if math.hypot(a.x_m - b.x_m, a.y_m - b.y_m) < MIN_ROTOR_SPACING_FRACTION * arm_m:
                    raise ValueError(
                        f"motors[{j}] is at the position of motors[{i}] "
                        f"(x_m = {b.x_m}, y_m = {b.y_m}): each rotor needs its own place"
                    )
        allocation = np.array(
            [[1.0, m.y_m / arm_m, m.x_m / arm_m, 1.0 if m.spin == "cw" else -1.0] for m in self.motors]
        ).T
        if np.linalg.cond(allocation) > MAX_ALLOCATION_CONDITION:
            raise ValueError(
                "motors: with these positions and spins the rotors cannot produce roll, pitch and yaw "
                "independently (check x_m, y_m and spin against PX4's CA_ROTORn_PX/PY and the quad-X order)"
            )
        return self


@dataclass(frozen=True)
class Limits:
    max_tilt_rad: float
    max_body_rate_radps: float
    max_yaw_rate_radps: float
    max_horizontal_speed_mps: float
    max_climb_speed_mps: float
    max_descent_speed_mps: float
    touchdown_speed_mps: float


@dataclass(frozen=True, eq=False)
class Vehicle:
    """Everything the model needs, as floats and read-only arrays.

    Arrays are in the paper's body frame (x forward, y left, z up) and PX4 motor order.
    """

    name: str
    source: str
    mass_kg: float
    gravity_mps2: float
    inertia_kgm2: FloatArray  # (3,) Ix, Iy, Iz
    rotor_inertia_kgm2: float
    drag_lin_ns_per_m: FloatArray  # (3,) kx, ky, kz
    rot_drag_quad: FloatArray  # (3,) k_phi, k_theta, k_psi  [N m s^2/rad^2]
    rot_damping_lin: FloatArray  # (3,) [N m s/rad]
    thrust_coeff: float  # b [N/rpm^2]
    drag_coeff: float  # d [N m/rpm^2]
    max_rpm: float
    idle_rpm: float
    motor_time_constant_s: float
    thrust_model_factor: float
    pwm_min_us: float
    pwm_max_us: float
    pwm_disarmed_us: float
    motor_xy_flu_m: FloatArray  # (4, 2) body x forward, y left
    yaw_sign: FloatArray  # (4,) +1 for cw rotors (reaction torque about +z up), -1 for ccw
    limits: Limits
    model: ProfileModel = field(repr=False)

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_mps2

    @property
    def max_motor_thrust_n(self) -> float:
        return self.thrust_coeff * self.max_rpm**2

    @property
    def max_thrust_n(self) -> float:
        """Healthy maximum collective thrust, all motors at max_rpm."""
        return 4.0 * self.max_motor_thrust_n


def _readonly(a: npt.ArrayLike) -> FloatArray:
    arr = np.array(a, dtype=np.float64)
    arr.setflags(write=False)
    return arr


def vehicle_from_model(m: ProfileModel, source: str = "<memory>") -> Vehicle:
    return Vehicle(
        name=m.vehicle.name,
        source=source,
        mass_kg=m.vehicle.mass_kg,
        gravity_mps2=m.vehicle.gravity_mps2,
        inertia_kgm2=_readonly([m.inertia.ixx_kgm2, m.inertia.iyy_kgm2, m.inertia.izz_kgm2]),
        rotor_inertia_kgm2=m.inertia.rotor_total_inertia_kgm2,
        drag_lin_ns_per_m=_readonly([m.aero.drag_x_ns_per_m, m.aero.drag_y_ns_per_m, m.aero.drag_z_ns_per_m]),
        rot_drag_quad=_readonly(
            [
                m.aero.rot_drag_roll_nms2_per_rad2,
                m.aero.rot_drag_pitch_nms2_per_rad2,
                m.aero.rot_drag_yaw_nms2_per_rad2,
            ]
        ),
        rot_damping_lin=_readonly(
            [
                m.aero.rot_damping_roll_nms_per_rad,
                m.aero.rot_damping_pitch_nms_per_rad,
                m.aero.rot_damping_yaw_nms_per_rad,
            ]
        ),
        thrust_coeff=m.rotor.thrust_coeff_n_per_rpm2,
        drag_coeff=m.rotor.drag_coeff_nm_per_rpm2,
        max_rpm=m.rotor.max_rpm,
        idle_rpm=m.rotor.idle_rpm,
        motor_time_constant_s=m.rotor.time_constant_s,
        thrust_model_factor=m.rotor.thrust_model_factor,
        pwm_min_us=m.actuator.pwm_min_us,
        pwm_max_us=m.actuator.pwm_max_us,
        pwm_disarmed_us=m.actuator.pwm_disarmed_us,
        # FRD (y right) -> the paper's FLU (y left)
        motor_xy_flu_m=_readonly([[mot.x_m, -mot.y_m] for mot in m.motors]),
        yaw_sign=_readonly([1.0 if mot.spin == "cw" else -1.0 for mot in m.motors]),
        limits=Limits(**m.limits.model_dump()),
        model=m,
    )


def scaled_vehicle(vehicle: Vehicle, mass_scale: float = 1.0, thrust_scale: float = 1.0) -> Vehicle:
    """The same airframe heavier or with weaker propellers: a payload or battery swap (mass and inertia times
    ``mass_scale``), worn or different propellers (thrust and drag coefficient times ``thrust_scale``: a prop
    that pushes less also drags less). A result that cannot hover is a :class:`ConfigError`."""
    m = vehicle.model
    update = {
        "vehicle": m.vehicle.model_copy(update={"mass_kg": m.vehicle.mass_kg * mass_scale}),
        "inertia": m.inertia.model_copy(update={
            "ixx_kgm2": m.inertia.ixx_kgm2 * mass_scale, "iyy_kgm2": m.inertia.iyy_kgm2 * mass_scale,
            "izz_kgm2": m.inertia.izz_kgm2 * mass_scale,
        }),
        "rotor": m.rotor.model_copy(update={
            "thrust_coeff_n_per_rpm2": m.rotor.thrust_coeff_n_per_rpm2 * thrust_scale,
            "drag_coeff_nm_per_rpm2": m.rotor.drag_coeff_nm_per_rpm2 * thrust_scale,
        }),
    }
    source = f"{vehicle.source} (mass x{mass_scale:g}, thrust x{thrust_scale:g})"
    try:
        model = ProfileModel.model_validate({**m.model_dump(), **{k: v.model_dump() for k, v in update.items()}})
    except ValidationError as exc:
        raise ConfigError(source, [e["msg"] for e in exc.errors()]) from None
    return vehicle_from_model(model, source)


def parse_profile(text: str, source: str = "<string>") -> Vehicle:
    """Parse and validate a profile's TOML text; raise :class:`ConfigError` naming the field."""
    return vehicle_from_model(parse_toml_model(text, source, ProfileModel), source)


def load_profile(path: str | Path) -> Vehicle:
    """Load a profile by file path or bundled name (``s500``, ``x500``); every failure is a
    :class:`ConfigError` naming the file (and the field)."""
    return parse_profile(*read_text(resolve_profile(path)))


def resolve_profile(name_or_path: str | Path) -> Path:
    """A profile's file: an existing path as given, else a bundled profile's name; neither is an error."""
    p = Path(name_or_path)
    if p.exists():
        return p
    if str(name_or_path) in BUNDLED_PROFILES:
        return bundled_profile_path(str(name_or_path))
    bundled = ", ".join(BUNDLED_PROFILES)
    raise ConfigError(str(p), [f"cannot read: no such profile file (and not a bundled profile: {bundled})"])


def bundled_profile_path(name: str) -> Path:
    """Path of a profile shipped in the repository's ``profiles/`` folder (or installed with the package)."""
    here = Path(__file__).resolve().parent
    for folder in (here.parent / "profiles", Path(sys.prefix) / "share" / "companion" / "profiles"):
        candidate = folder / f"{name}.toml"
        if candidate.exists():
            return candidate
    raise ConfigError(f"{name}.toml", [f"no such bundled profile (bundled: {', '.join(BUNDLED_PROFILES)})"])
