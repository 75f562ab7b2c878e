"""In-flight calibration: how strong the vehicle really is, learned from the flight itself.

A profile is an estimate; a payload, a battery swap or worn propellers move mass and thrust by 10-20 %. What
the planner and the envelope need is the thrust per unit mass, and near-level flight measures it directly:

    m (g + a_z) = s * b * cos(tilt) * sum_i w_i**2

with the profile's mass ``m`` and thrust coefficient ``b``, the measured rotor speeds ``w_i`` (ESC rpm) and the
vertical acceleration ``a_z``. ``s`` is the vehicle's thrust-per-mass over the profile's (1 = as profiled): the
true thrust-to-weight is ``s`` times the profile's. Without ESC rpm the rotor speeds come from PX4's motor
commands through the profile's output curve (a weaker estimate: it trusts the curve; after a fault the weak
motor's speed is taken at its estimated limit). Neither mass nor thrust alone is observable from this, and
neither is needed: the calibrated vehicle keeps the profile's mass and scales its rotor coefficients.

Samples are averaged per ``bin_s`` bin (the acceleration of a bin is its change of vertical speed over its
duration: no differentiated noise) and only bins in steady, near-level flight well above the ground count. The
estimate is the mean over the latest ``window_bins`` bins; its uncertainty combines their scatter with a model
floor (drag, the ESC's rpm, the output curve). With all four rotor speeds measured, the moment balance of steady
flight (roll, pitch and yaw moments zero) also gives each motor's own thrust scale, assuming the centre of mass
sits at the geometric centre (an offset centre of mass looks the same as uneven propellers).

Pure and synchronous: fed timestamped samples, asked for :meth:`Calibrator.estimate`. No clock is read.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from companion.model.motor import rpm_from_command_float
from companion.profile import Vehicle, scaled_vehicle

FloatArray = npt.NDArray[np.float64]
Source = Literal["rpm", "outputs"]
# A bin needs this many kinematics samples to measure its acceleration, and rotor samples to average
MIN_KINEMATICS_PER_BIN = 3
MIN_ROTOR_SAMPLES_PER_BIN = 5
# The planner never gets a vehicle weaker than this fraction of its profile from the calibration (a wild
# estimate must not make every landing look impossible) ...
MIN_PLAN_SCALE = 0.5
# ... nor a rotor weaker than this fraction of the others
MIN_MOTOR_SCALE = 0.5
# a rotor within this of the others is as strong as they are (the estimate's own scatter is ~1 %; the CG's
# offset looks the same as uneven rotors)
MOTOR_SCALE_TOLERANCE = 0.03


@dataclass(frozen=True)
class CalibrationConfig:
    bin_s: float = 0.5  # samples are averaged over bins this long
    window_bins: int = 16  # the estimate is over the latest bins ...
    min_bins: int = 6  # ... and there is none before this many
    max_tilt_rad: float = 0.26  # near-level flight only (15 deg): drag and the tilt's own error stay small
    max_accel_mps2: float = 2.0  # steady flight only: no manoeuvres, no touchdowns
    min_altitude_m: float = 3.0  # out of ground effect (it adds thrust near the ground)
    rpm_model_sigma: float = 0.01  # relative error floor with ESC rpm (drag, rpm calibration; measured: <= 0.5 %)
    outputs_model_sigma: float = 0.05  # with motor commands only: the output curve's error too


@dataclass(frozen=True)
class Calibration:
    """The estimate at ``t_s``: the vehicle's thrust per mass over its profile's, with its uncertainty."""

    t_s: float
    source: Source
    bins: int
    thrust_scale: float  # s: (thrust / mass) of the vehicle over the profile's
    thrust_scale_sigma: float
    profile_thrust_to_weight: float
    hover_command: float  # PX4's normalized collective that hovers the vehicle (the tracker's feed-forward)
    motor_scales: tuple[float, ...] | None  # each rotor's thrust over the mean of the four (None without rpm)
    rpm_curve_ratio: float | None  # measured rotor speed over the output curve's at hover (None without both)

    @property
    def thrust_to_weight(self) -> float:
        return self.thrust_scale * self.profile_thrust_to_weight

    @property
    def thrust_to_weight_sigma(self) -> float:
        return self.thrust_scale_sigma * self.profile_thrust_to_weight

    def disagrees(self, margin: float) -> bool:
        """The vehicle's thrust-to-weight differs from its profile's by more than ``margin`` (relative)."""
        return abs(self.thrust_scale - 1.0) > margin

    def planning_scale(self, sigmas: float) -> float:
        return max(MIN_PLAN_SCALE, self.thrust_scale - sigmas * self.thrust_scale_sigma)

    def planning_vehicle(self, profile: Vehicle, sigmas: float) -> Vehicle:
        """The profile with its rotor coefficients scaled to the estimate's conservative end."""
        return scaled_vehicle(profile, thrust_scale=self.planning_scale(sigmas))

    def planning_limits(self, limits: tuple[float, ...]) -> tuple[float, ...]:
        """Per-motor speed limits with each rotor's own weakness folded in: a rotor giving a fraction ``k`` of
        the mean thrust is as strong as one capped at ``sqrt(k)`` of its speed (rotors within
        ``MOTOR_SCALE_TOLERANCE`` of the mean, and stronger ones, keep their limit)."""
        if self.motor_scales is None:
            return limits
        return tuple(e * math.sqrt(max(MIN_MOTOR_SCALE, k)) if k < 1.0 - MOTOR_SCALE_TOLERANCE else e
                     for e, k in zip(limits, self.motor_scales, strict=True))

    def to_dict(self) -> dict[str, object]:
        return {
            "t_s": round(self.t_s, 3),
            "source": self.source,
            "bins": self.bins,
            "thrust_scale": round(self.thrust_scale, 4),
            "thrust_scale_sigma": round(self.thrust_scale_sigma, 4),
            "thrust_to_weight": round(self.thrust_to_weight, 4),
            "thrust_to_weight_sigma": round(self.thrust_to_weight_sigma, 4),
            "profile_thrust_to_weight": round(self.profile_thrust_to_weight, 4),
            "hover_command": round(self.hover_command, 4),
            "motor_scales": None if self.motor_scales is None else [round(k, 4) for k in self.motor_scales],
            "rpm_curve_ratio": None if self.rpm_curve_ratio is None else round(self.rpm_curve_ratio, 4),
        }


@dataclass
class _Bin:
    """Sums over one bin: rotor speed squared (per motor, tilt-weighted), commands, kinematics end points."""

    start_s: float
    steady: bool = True
    rpm_n: int = 0
    rpm2: list[float] = field(default_factory=list)  # sum of cos(tilt) w_i^2 per motor (floats: per sample)
    cmd_n: int = 0
    curve2: list[float] = field(default_factory=list)  # sum of cos(tilt) w(c_i)^2 per motor
    cmd_sum: float = 0.0  # sum of cos(tilt) * mean command
    first: tuple[float, float] | None = None  # (t, up speed)
    last: tuple[float, float] | None = None
    kin_n: int = 0


@dataclass(frozen=True)
class _BinResult:
    accel_mps2: float
    rpm2: FloatArray | None  # mean cos(tilt) w_i^2 per motor
    curve2: FloatArray | None
    command: float | None


class Calibrator:
    """Learns :class:`Calibration` from rotor speeds, motor commands and PX4's attitude and velocity."""

    def __init__(self, vehicle: Vehicle, config: CalibrationConfig | None = None) -> None:
        self.vehicle = vehicle
        self.config = config or CalibrationConfig()
        self.n = len(vehicle.yaw_sign)
        self._bins: deque[_BinResult] = deque(maxlen=self.config.window_bins)
        self._bin: _Bin | None = None
        self._cos_tilt = 1.0
        self._rpm = [math.nan] * self.n
        self._limit_rpm = [vehicle.max_rpm] * self.n  # known speed limits of degraded motors
        self._last_t = -math.inf
        xy = vehicle.motor_xy_flu_m
        # moment balance: thrust, roll (y), pitch (-x) and yaw (drag) rows, per unit of w_i^2 and scale s_i
        self._allocation = np.vstack([
            np.full(self.n, vehicle.thrust_coeff), vehicle.thrust_coeff * xy[:, 1],
            -vehicle.thrust_coeff * xy[:, 0], vehicle.drag_coeff * vehicle.yaw_sign,
        ])

    # ---- inputs ---------------------------------------------------------------------------------------------

    def set_motor_limits(self, limits: tuple[float, ...]) -> None:
        """Degraded motors' estimated speed limits: commands beyond them do not turn into speed."""
        self._limit_rpm = [min(1.0, e) * self.vehicle.max_rpm for e in limits]

    def reset(self) -> None:
        """Forget the estimate (the vehicle changed: a fault, a touchdown)."""
        self._bins.clear()
        self._bin = None

    def on_kinematics(
        self, t_s: float, up_speed_mps: float, altitude_m: float, roll_rad: float, pitch_rad: float, airborne: bool
    ) -> None:
        cfg = self.config
        b = self._current(t_s)
        self._cos_tilt = math.cos(roll_rad) * math.cos(pitch_rad)
        level = math.acos(min(1.0, self._cos_tilt)) <= cfg.max_tilt_rad
        if not (airborne and level and altitude_m >= cfg.min_altitude_m and math.isfinite(up_speed_mps)):
            b.steady = False
            return
        b.first = b.first or (t_s, up_speed_mps)
        b.last = (t_s, up_speed_mps)
        b.kin_n += 1

    def on_rpm(self, t_s: float, index: int, rpm: tuple[float, ...]) -> None:
        """ESC rotor speeds (rpm) of motors ``index``, ``index + 1``, ...; a full set is one sample."""
        for k, w in enumerate(rpm):
            if index + k < self.n:
                self._rpm[index + k] = w
        if index + len(rpm) < self.n:
            return  # the rest of the set comes in the next message
        b = self._current(t_s)
        if all(math.isfinite(w) for w in self._rpm):
            cos_tilt = self._cos_tilt
            b.rpm2 = [cos_tilt * w * w for w in self._rpm] if b.rpm_n == 0 else [
                s + cos_tilt * w * w for s, w in zip(b.rpm2, self._rpm, strict=True)]
            b.rpm_n += 1
        self._rpm = [math.nan] * self.n

    def on_commands(self, t_s: float, commands: tuple[float, ...], speeds: Sequence[float] | None = None) -> None:
        """PX4's normalized motor commands (0..1); ``speeds``: their healthy steady-state rpm, if already known
        (:meth:`~companion.detect.MotorDetector.update_actuators` returns them)."""
        c = commands[: self.n]
        if len(c) < self.n or not all(math.isfinite(x) for x in c):
            return
        b = self._current(t_s)
        v, cos_tilt = self.vehicle, self._cos_tilt
        healthy = [rpm_from_command_float(x, v) for x in c] if speeds is None else speeds[: self.n]
        w = [min(x, limit) for x, limit in zip(healthy, self._limit_rpm, strict=True)]
        b.curve2 = [cos_tilt * x * x for x in w] if b.cmd_n == 0 else [
            s + cos_tilt * x * x for s, x in zip(b.curve2, w, strict=True)]
        b.cmd_sum += cos_tilt * (sum(c) / self.n)
        b.cmd_n += 1

    def _current(self, t_s: float) -> _Bin:
        t_s = max(t_s, self._last_t)  # out of order: count it in the current bin, never reopen an old one
        self._last_t = t_s
        b = self._bin
        if b is None or t_s - b.start_s >= self.config.bin_s:
            if b is not None:
                self._close(b)
            b = self._bin = _Bin(start_s=t_s)
        return b

    def _close(self, b: _Bin) -> None:
        if not b.steady or b.kin_n < MIN_KINEMATICS_PER_BIN or b.first is None or b.last is None:
            return
        dt = b.last[0] - b.first[0]
        if dt <= 0:
            return
        accel = (b.last[1] - b.first[1]) / dt
        if abs(accel) > self.config.max_accel_mps2:
            return
        rpm2 = np.array(b.rpm2) / b.rpm_n if b.rpm_n >= MIN_ROTOR_SAMPLES_PER_BIN else None
        ok_cmd = b.cmd_n >= MIN_ROTOR_SAMPLES_PER_BIN
        if rpm2 is None and not ok_cmd:
            return
        self._bins.append(_BinResult(accel, rpm2, np.array(b.curve2) / b.cmd_n if ok_cmd else None,
                                     b.cmd_sum / b.cmd_n if ok_cmd else None))

    # ---- output ---------------------------------------------------------------------------------------------

    def estimate(self, t_s: float) -> Calibration | None:
        """The estimate over the latest bins, or None before ``min_bins`` steady bins."""
        cfg = self.config
        v = self.vehicle
        bins = list(self._bins)
        with_rpm = [b for b in bins if b.rpm2 is not None]
        source: Source = "rpm" if len(with_rpm) >= cfg.min_bins else "outputs"
        used = with_rpm if source == "rpm" else [b for b in bins if b.curve2 is not None]
        if len(used) < cfg.min_bins:
            return None
        speeds2 = [b.rpm2 if source == "rpm" else b.curve2 for b in used]
        lift = np.array([v.mass_kg * (v.gravity_mps2 + b.accel_mps2) for b in used])
        scales = np.array([m / (v.thrust_coeff * float(np.sum(w2))) for m, w2 in zip(lift, speeds2, strict=True)
                           if w2 is not None])
        s = float(np.mean(scales))
        floor = cfg.rpm_model_sigma if source == "rpm" else cfg.outputs_model_sigma
        scatter = float(np.std(scales, ddof=1)) / math.sqrt(len(scales)) if len(scales) > 1 else s
        sigma = math.hypot(scatter, floor * s)
        commands = [b.command * v.gravity_mps2 / (v.gravity_mps2 + b.accel_mps2)
                    for b in used if b.command is not None]
        hover = float(np.mean(commands)) if commands else math.nan
        both = [b for b in used if b.rpm2 is not None and b.curve2 is not None]
        ratio = (math.sqrt(sum(float(np.sum(b.rpm2)) for b in both if b.rpm2 is not None)
                           / sum(float(np.sum(b.curve2)) for b in both if b.curve2 is not None)) if both else None)
        return Calibration(
            t_s=t_s, source=source, bins=len(used), thrust_scale=s, thrust_scale_sigma=sigma,
            profile_thrust_to_weight=v.max_thrust_n / v.weight_n, hover_command=hover,
            motor_scales=self._motor_scales(with_rpm, float(np.mean(lift))) if source == "rpm" else None,
            rpm_curve_ratio=ratio,
        )

    def _motor_scales(self, bins: list[_BinResult], lift_n: float) -> tuple[float, ...] | None:
        """Each rotor's scale from the moment balance of the mean bin, relative to the mean of the four."""
        w2 = np.mean([b.rpm2 for b in bins if b.rpm2 is not None], axis=0)
        a = self._allocation * w2
        try:
            s = np.linalg.solve(a, np.array([lift_n, 0.0, 0.0, 0.0]))
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(s)) or np.mean(s) <= 0:
            return None
        return tuple(float(k) for k in s / np.mean(s))
