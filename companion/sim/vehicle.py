"""The simulated airframe: the project's model (ENU world / FLU body) with motors, degradation and ground.

Per step: normalized motor command -> healthy rotor speed (the profile's output curve) -> degradation law
(``cap`` or ``scale``, per motor) -> first-order motor lag -> inputs ``[u_z, moments]`` from the rotor speeds
(thrust ``b rpm^2``) and the gyroscopic rotor speed -> one RK4 step of the model, with an optional gust
acceleration. The ground is the plane z = 0: no penetration, friction stops sliding and levels the airframe,
and every touchdown is reported with its vertical speed.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from companion.errors import InputError
from companion.model import motor
from companion.model.layout import S
from companion.model.motor import DegradationLaw
from companion.profile import Vehicle
from companion.sim.controller import NedState, euler_to_quat
from companion.sim.draws import NormalDraws
from companion.sim.physics import RigidBody

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
LAWS: tuple[DegradationLaw, DegradationLaw] = ("cap", "scale")
IMU_FILTER_S = 0.01  # the accelerometer's low-pass (PX4 filters its IMU at ~30 Hz)
TWO_PI = 2.0 * math.pi
MAX_SPEED_RATIO = 1.5  # of the ESC current model: rotor speed over max rpm is clipped here
NUMPY_PAIRWISE_MIN = 8  # np.sum adds this many terms or more pairwise, fewer left to right
# state indices as plain ints for the per-step code (indexing a list with an IntEnum member costs ten times more)
_Z, _VX, _VY, _VZ = int(S.Z), int(S.VX), int(S.VY), int(S.VZ)


@dataclass(frozen=True)
class GustConfig:
    """Gust disturbance: an Ornstein-Uhlenbeck acceleration per world axis (0 std = off)."""

    std_mps2: float = 0.0
    time_constant_s: float = 2.0


@dataclass(frozen=True)
class Touchdown:
    """A transition from airborne to ground contact."""

    speed_mps: float  # vertical speed at contact (positive down)
    horizontal_speed_mps: float
    tilt_rad: float


class MotorState(NamedTuple):
    """One snapshot of the motors for telemetry and the record."""

    commands: tuple[float, ...]  # normalized, what the autopilot sent
    rpm: tuple[float, ...]  # actual rotor speed
    effectiveness: tuple[float, ...]
    laws: tuple[DegradationLaw, ...]


def hover_command(vehicle: Vehicle) -> float:
    """Normalized command at which four healthy motors carry the weight (thrust linear in command, k = 0)."""
    v = vehicle
    f_idle = v.thrust_coeff * v.idle_rpm**2
    fraction = (v.weight_n / len(v.yaw_sign) - f_idle) / (v.max_motor_thrust_n - f_idle)
    return float(motor.command_from_thrust_fraction(fraction, v))


class Airframe:
    """State and motors of one vehicle, integrated with fixed steps.

    The state, rotor speeds and commands are kept as Python floats (the step's arithmetic is scalar);
    :attr:`x`, :attr:`rpm` and :attr:`commands` hand out numpy copies.
    """

    def __init__(
        self,
        vehicle: Vehicle,
        x0: npt.ArrayLike,
        rng: np.random.Generator | NormalDraws,
        gust: GustConfig | None = None,
        prop_thrust_scales: Sequence[float] | None = None,
    ) -> None:
        self.vehicle = vehicle
        self._x: list[float] = []
        self.x = x0
        self._draws = NormalDraws.of(rng)
        self.gust = gust or GustConfig()
        self._gust_acc = [0.0, 0.0, 0.0]
        n = len(vehicle.yaw_sign)
        self.n_motors = n
        self._commands = [0.0] * n
        self._rpm = [0.0] * n
        self.effectiveness = np.ones(n)
        self._limits = [1.0] * n
        self._laws: list[DegradationLaw] = ["cap"] * n
        self._body = RigidBody(vehicle, prop_thrust_scales)
        self._accel_enu = [0.0, 0.0, 0.0]  # low-passed world acceleration (the accelerometer's view of it)
        self.contact = self._x[S.Z] <= 0.0
        if self.contact:
            self._x[S.Z] = 0.0

    @property
    def x(self) -> FloatArray:
        """The state (12,), layout :class:`companion.model.layout.S`: a copy."""
        return np.array(self._x)

    @x.setter
    def x(self, value: npt.ArrayLike) -> None:
        x = np.asarray(value, dtype=np.float64)
        if x.shape != (12,):
            raise InputError(f"initial state must have 12 entries, got shape {x.shape}")
        self._x = x.tolist()

    @property
    def state(self) -> tuple[float, ...]:
        """The state as :attr:`x` has it, as a tuple of floats (no array: for readers that sample it often)."""
        return tuple(self._x)

    @property
    def rpm(self) -> FloatArray:
        """Rotor speeds [rpm] (PX4 order): a copy."""
        return np.array(self._rpm)

    @rpm.setter
    def rpm(self, value: npt.ArrayLike) -> None:
        self._rpm = np.broadcast_to(np.asarray(value, dtype=np.float64), (self.n_motors,)).tolist()

    @property
    def commands(self) -> FloatArray:
        """The normalized motor commands of the last step (clipped; zero while disarmed): a copy."""
        return np.array(self._commands)

    def is_finite(self) -> bool:
        """No state entry is NaN or infinite (the integration did not blow up)."""
        return all(map(math.isfinite, self._x))

    # -- motors --------------------------------------------------------------------------------------------

    def set_motor(self, index: int, effectiveness: float, law: DegradationLaw | None = None) -> None:
        """Degrade motor ``index`` (0-based) to ``effectiveness`` (fraction of max rotor speed) under ``law``."""
        if not 0 <= index < self.n_motors:
            raise InputError(f"motor index {index} out of range 0..{self.n_motors - 1}")
        if not (math.isfinite(effectiveness) and 0.0 <= effectiveness <= 1.0):
            raise InputError(f"motor {index + 1}: effectiveness must be in [0, 1], got {effectiveness}")
        self.effectiveness[index] = effectiveness
        self._limits[index] = float(effectiveness)
        if law is not None:
            if law not in LAWS:
                raise InputError(f"motor {index + 1}: law must be 'cap' or 'scale', got {law!r}")
            self._laws[index] = law

    @property
    def laws(self) -> tuple[DegradationLaw, ...]:
        return tuple(self._laws)

    def motor_state(self) -> MotorState:
        return MotorState(
            tuple(self._commands),
            tuple(self._rpm),
            tuple(self._limits),
            tuple(self._laws),
        )

    def ned_state(self) -> NedState:
        """The state as PX4 sees it: NED position/velocity, FRD-to-NED quaternion and FRD body rates.

        companion.frames' conversions (enu_to_ned, euler_enu_to_ned, quat_from_euler, flu_to_frd) on floats.
        """
        x, y, z, vx, vy, vz, roll, pitch, yaw, p, q, r = self._x
        pitch_ned = -pitch
        yaw_ned = (math.pi / 2 - yaw + math.pi) % TWO_PI - math.pi
        return NedState(
            (y, x, -z), (vy, vx, -vz), euler_to_quat(roll, pitch_ned, yaw_ned), (p, -q, -r), (roll, pitch_ned, yaw_ned)
        )

    # -- integration ---------------------------------------------------------------------------------------

    def _update_gust(self, dt: float) -> list[float] | None:
        g = self.gust
        if g.std_mps2 <= 0.0:
            return None
        a = math.exp(-dt / g.time_constant_s)
        s = g.std_mps2 * math.sqrt(1.0 - a * a)
        self._gust_acc = [a * acc + s * n for acc, n in zip(self._gust_acc, self._draws.take(3), strict=True)]
        return self._gust_acc

    def step(self, commands: Iterable[float], armed: bool, dt: float) -> Touchdown | None:
        """Advance ``dt`` with normalized motor ``commands`` (ignored when disarmed: motors stop)."""
        body = self._body
        if armed:
            clipped = [0.0 if c < 0.0 else 1.0 if c > 1.0 else float(c) for c in commands]
            target = body.rotor_targets(clipped, self._limits, self._laws)
        else:
            clipped = [0.0] * self.n_motors
            target = clipped
        self._commands = clipped
        rpm = self._rpm = body.lag(self._rpm, target, dt)
        u, gyro = body.loads(rpm)
        ext = self._update_gust(dt)
        if self.contact:
            ext = None  # the ground takes the gust
        before = self._x
        x = self._x = body.rk4(before, u, dt, gyro, ext)
        touchdown = self._ground(u[0])
        # the acceleration of the step, ground reaction included, through the IMU's low-pass filter
        k = dt / (IMU_FILTER_S + dt)
        acc = self._accel_enu
        acc[0] += k * ((x[_VX] - before[_VX]) / dt - acc[0])
        acc[1] += k * ((x[_VY] - before[_VY]) / dt - acc[1])
        acc[2] += k * ((x[_VZ] - before[_VZ]) / dt - acc[2])
        return touchdown

    def specific_force_frd(self) -> tuple[float, float, float]:
        """What an accelerometer reads (m/s^2, body FRD): acceleration minus gravity, in the body frame. At rest
        on the ground or hovering: (0, 0, -g)."""
        ax, ay, az = self._accel_enu
        az += self.vehicle.gravity_mps2
        x = self._x
        roll, pitch, yaw = x[S.ROLL], x[S.PITCH], x[S.YAW]
        cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), \
            math.sin(yaw)
        # FLU body = R^T (world), R = Rz(yaw) Ry(pitch) Rx(roll) as companion.frames.rotation_from_euler
        fx = cy * cp * ax + sy * cp * ay - sp * az
        fy = (cy * sp * sr - sy * cr) * ax + (sy * sp * sr + cy * cr) * ay + cp * sr * az
        fz = (cy * sp * cr + sy * sr) * ax + (sy * sp * cr - cy * sr) * ay + cp * cr * az
        return fx, -fy, -fz

    def _ground(self, thrust_n: float) -> Touchdown | None:
        x = self._x
        if x[_Z] > 0.0:
            self.contact = False
            return None
        event = None
        if not self.contact:
            tilt = math.acos(max(-1.0, min(1.0, math.cos(x[S.ROLL]) * math.cos(x[S.PITCH]))))
            event = Touchdown(-x[S.VZ], math.hypot(x[S.VX], x[S.VY]), tilt)
        self.contact = True
        x[S.Z] = 0.0
        # friction and the legs: no sliding, no sinking, level, no rotation; lift-off needs thrust > weight
        x[S.VX] = x[S.VY] = 0.0
        x[S.VZ] = max(x[S.VZ], 0.0)
        if thrust_n < self.vehicle.weight_n:
            x[S.ROLL] = x[S.PITCH] = 0.0
            x[S.P] = x[S.Q] = x[S.R] = 0.0
        return event


def numpy_order_sum(values: Sequence[float]) -> float:
    """``float(np.sum(values))`` without the array: numpy adds fewer than eight terms left to right (more,
    pairwise, which is left to numpy)."""
    if not values or len(values) >= NUMPY_PAIRWISE_MIN:
        return float(np.sum(values))
    total = float(values[0])
    for v in values[1:]:
        total = total + v
    return total


@dataclass(frozen=True)
class ElectricalConfig:
    """A 4S LiPo and ESC current ~ rotor power (rpm^3); only for plausible telemetry."""

    cells: int = 4
    capacity_mah: float = 5000.0
    internal_resistance_ohm: float = 0.02
    motor_max_current_a: float = 12.0
    avionics_current_a: float = 0.5


class Battery:
    """Coulomb counting with a linear open-circuit voltage curve and an internal resistance."""

    def __init__(self, config: ElectricalConfig | None = None) -> None:
        self.config = config or ElectricalConfig()
        self.consumed_mah = 0.0
        self.current_a = self.config.avionics_current_a

    @property
    def remaining(self) -> float:
        return max(0.0, 1.0 - self.consumed_mah / self.config.capacity_mah)

    @property
    def voltage_v(self) -> float:
        c = self.config
        return c.cells * (3.5 + 0.7 * self.remaining) - self.current_a * c.internal_resistance_ohm

    def esc_currents(self, rpm: Sequence[float], max_rpm: float) -> tuple[float, ...]:
        """ESC currents [A] at rotor speeds ``rpm``: the motor's max current times (rpm / max_rpm)^3, clipped."""
        i_max = self.config.motor_max_current_a
        return tuple(i_max * min(max(w / max_rpm, 0.0), MAX_SPEED_RATIO) ** 3 for w in rpm)

    def step(self, esc_current_a: float, dt: float) -> None:
        self.current_a = esc_current_a + self.config.avionics_current_a
        self.consumed_mah += self.current_a * dt / 3.6
