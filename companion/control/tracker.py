"""Trajectory tracking: the plan is the feed-forward, position/velocity feedback corrects the drift.

Pure and synchronous: the streamer calls :meth:`Tracker.update` once per setpoint with PX4's NED estimate and
gets back an attitude + normalized thrust (+ optional yaw torque) setpoint, clamped to the envelope.

- The desired world acceleration is the plan's acceleration plus PD feedback on position and velocity.
- Vertical demand has priority over horizontal: the thrust never exceeds the envelope's maximum (with a
  margin) and the tilt never exceeds the envelope's tilt limit.
- Tilt is commanded in the world frame with the *measured* yaw, so a vehicle that spins (yaw relaxed) still
  tilts towards the target; PX4 ignores the yaw of the setpoint once its yaw gain is zero.
- PX4's thrust is normalized and not tilt compensated: ``thrust_norm = hover_thrust * T / W``. The hover thrust
  estimate is corrected online from the vertical velocity error (an integrator that PX4's hover estimator
  would otherwise provide).
- The plan ends ``final_descent_height_m`` above the ground (the service plans to that point); from there, or
  when the plan's time is up, the tracker holds the end point's horizontal position and descends straight down
  at ``final_descent_speed_mps`` until the service sees the contact. It does not start down while the vehicle
  still moves sideways faster than ``final_horizontal_speed_mps``, and its descent reference goes on below the
  site by the altitude estimate's possible error: no flare depends on the last metre of the estimate.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from companion import frames
from companion.control.setpoint import AttitudeSetpoint
from companion.envelope import Envelope
from companion.model import translational_acceleration
from companion.profile import Vehicle

FloatArray = npt.NDArray[np.float64]
Vec3 = list[float]  # x, y, z (ENU)
HORIZONTAL_PAUSE_FACTOR = 2.0  # a final descent pauses only when sideways motion exceeds twice its limit
HOLD_HORIZON_S = 1e6  # a hold reference never "ends" (which would start the final descent)
DESCENT_MIN_S = 0.1  # a descent reference from (or below) its end still spans a sampling interval
# follow_down keeps the reference at most this far above the vehicle: enough to brake on, and a reference that is
# not dragged along by every dip of the altitude estimate goes on below a vehicle standing on the ground
FOLLOW_DOWN_SLACK_M = 0.3


@dataclass(frozen=True)
class Reference:
    """A trajectory to follow, in the paper's ENU frame, sampled at increasing times from 0."""

    t_s: FloatArray  # (N,)
    position_m: FloatArray  # (N, 3)
    velocity_mps: FloatArray  # (N, 3)
    acceleration_mps2: FloatArray  # (N, 3)

    @staticmethod
    def from_states(
        t_s: FloatArray, position_m: FloatArray, velocity_mps: FloatArray, euler_rad: FloatArray,
        thrust_n: FloatArray, vehicle: Vehicle,
    ) -> Reference:
        """Feed-forward acceleration from the planned attitude and thrust through eqs. (1)-(4)."""
        acc = translational_acceleration(velocity_mps, euler_rad, thrust_n, vehicle)
        return Reference(t_s, position_m, velocity_mps, acc)

    @cached_property
    def _rows(self) -> tuple[list[float], list[Vec3], list[Vec3], list[Vec3]]:
        """The samples as Python floats: the tracker interpolates one point per setpoint."""
        return (self.t_s.tolist(), self.position_m.tolist(), self.velocity_mps.tolist(),
                self.acceleration_mps2.tolist())

    def sample(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """Linear interpolation of (position, velocity, acceleration); held at the ends."""
        times, *series = self._rows
        t = min(max(t_s, times[0]), times[-1])
        i = min(max(bisect.bisect_right(times, t) - 1, 0), len(times) - 2)
        span = times[i + 1] - times[i]
        w = 0.0 if span <= 0 else (t - times[i]) / span
        p, v, a = ([(1.0 - w) * lo + w * hi for lo, hi in zip(rows[i], rows[i + 1], strict=True)] for rows in series)
        return p, v, a

    @staticmethod
    def hold(position_m: FloatArray) -> Reference:
        """Stay at ``position_m`` (ENU): brake and hold, e.g. to arrest a sink while the landing is planned."""
        p = np.asarray(position_m, dtype=np.float64).reshape(1, 3)
        zeros = np.zeros((2, 3))
        return Reference(np.array([0.0, HOLD_HORIZON_S]), np.repeat(p, 2, axis=0), zeros, zeros.copy())

    @staticmethod
    def descent(position_m: FloatArray, end_z_m: float, speed_mps: float) -> Reference:
        """Straight down from ``position_m`` (ENU) to ``end_z_m`` at ``speed_mps``: the landing when no plan is
        feasible (the tracker's final descent takes over at the end, as after a plan)."""
        p = np.asarray(position_m, dtype=np.float64)
        drop_m = max(float(p[2]) - end_z_m, 0.0)
        duration_s = max(drop_m / speed_mps, DESCENT_MIN_S)
        end = np.array([p[0], p[1], min(float(p[2]), end_z_m)])
        velocity = np.array([0.0, 0.0, -speed_mps if drop_m > 0 else 0.0])
        return Reference(np.array([0.0, duration_s]), np.vstack([p, end]), np.vstack([velocity, velocity]),
                         np.zeros((2, 3)))

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    @property
    def end_m(self) -> FloatArray:
        return np.asarray(self.position_m[-1], dtype=np.float64)


@dataclass(frozen=True)
class TrackerGains:
    kp_horizontal: float = 0.9  # 1/s^2
    kd_horizontal: float = 1.8  # 1/s
    kp_vertical: float = 1.2
    kd_vertical: float = 2.2
    hover_gain: float = 0.04  # hover-thrust correction per (m/s of vertical speed error) per second
    thrust_margin: float = 0.95  # fraction of the envelope's max thrust the tracker may ask for
    final_descent_height_m: float = 3.0
    final_descent_speed_mps: float = 0.2
    final_horizontal_speed_mps: float = 0.3  # no descending below the plan's end while moving faster sideways
    altitude_error_m: float = 1.0  # how far PX4's altitude estimate may be off near the ground
    max_descent_accel_mps2: float = 6.0  # never ask for more downward acceleration than this
    # the reference never stays far above the vehicle (FOLLOW_DOWN_SLACK_M): for a vehicle at full thrust that fell
    # behind its descent (climbing back is beyond it; pressing for it holds full thrust on the ground after a
    # touchdown)
    follow_down: bool = False


@dataclass(frozen=True)
class TrackingStatus:
    position_error_m: float
    velocity_error_mps: float
    hover_thrust: float
    final_descent: bool
    reference_m: tuple[float, float, float]
    descent_speed_mps: float = 0.0  # what the final descent asks for now (0 while it waits for sideways motion)


class Tracker:
    """Follows a :class:`Reference`; owns only the hover-thrust estimate and the final-descent altitude."""

    def __init__(
        self, vehicle: Vehicle, envelope: Envelope, reference: Reference, hover_thrust: float,
        gains: TrackerGains | None = None, min_thrust: float = 0.05, ground_z_m: float | None = None,
        max_thrust_n: float | None = None, max_thrust_norm: float = 1.0,
    ) -> None:
        self._v = vehicle
        self._env = envelope
        self._ref = reference
        self._g = gains or TrackerGains()
        self._hover = float(np.clip(hover_thrust, 0.1, 0.9))
        self._hover_bounds = (max(0.1, 0.7 * self._hover), min(0.9, 1.3 * self._hover))
        self._min_thrust = min_thrust
        self._ground_z = ground_z_m  # None: hold the reference's end point instead of landing
        # vertical ceiling: the envelope of the detector's point estimate may be above the (conservative) plan's
        self._max_thrust_n = max(envelope.max_thrust_n, max_thrust_n or 0.0)
        # With a yaw-torque command, a collective command above the envelope's (in PX4's normalized units) would
        # eat the torque's headroom on the healthy pair and saturate the weak motor again: a hard ceiling.
        self._max_thrust_norm = max_thrust_norm
        self._descent_z: float | None = None  # final-descent reference altitude (ENU z)
        self._last_t: float | None = None
        self._horizontal_speed = 0.0
        self._going_down = False

    @property
    def hover_thrust(self) -> float:
        return self._hover

    @property
    def max_thrust_n(self) -> float:
        return self._max_thrust_n

    def set_envelope(self, envelope: Envelope) -> None:
        """Clamp to a new envelope from now on (a motor got weaker and no new plan exists)."""
        self._env = envelope
        self._max_thrust_n = min(self._max_thrust_n, max(envelope.max_thrust_n, self._v.weight_n))

    def set_thrust_norm_ceiling(self, max_thrust_norm: float) -> None:
        """A new hard ceiling on the normalized collective command (the yaw torque's headroom changed)."""
        self._max_thrust_norm = max_thrust_norm

    def _reference(self, t_s: float, dt_s: float, vehicle_z_m: float) -> tuple[Vec3, Vec3, Vec3, bool]:
        """The reference now; with ``follow_down`` never more than FOLLOW_DOWN_SLACK_M above the vehicle."""
        p, v, a = self._ref.sample(t_s)
        g = self._g
        top = vehicle_z_m + FOLLOW_DOWN_SLACK_M if g.follow_down else math.inf
        # a vehicle that fell ahead of its reference has reached the final descent where it is, not where the
        # reference's timeline would be (SITL cap 0.4: it reached the ground at 0.8-1.1 m/s, never slowed to the
        # final descent's speed, the reference still seconds above it)
        p[2] = min(p[2], top)
        if self._descent_z is not None:
            self._descent_z = min(self._descent_z, top)
        if self._ground_z is None:
            return p, v, a, False
        near_end = p[2] - self._ground_z < g.final_descent_height_m or t_s >= self._ref.duration_s
        if self._descent_z is None and near_end:
            self._descent_z = p[2]
        if self._descent_z is None:
            return p, v, a, False
        # straight down only once the sideways motion has died out; then keep pressing gently below the site
        # (by the estimate's possible error) until the service sees the contact
        # hysteresis: start down below the limit, pause only well above it (no toggling around the limit)
        limit = g.final_horizontal_speed_mps * (HORIZONTAL_PAUSE_FACTOR if self._going_down else 1.0)
        self._going_down = self._horizontal_speed <= limit
        speed = g.final_descent_speed_mps if self._going_down else 0.0
        floor = self._ground_z - g.altitude_error_m - g.final_descent_height_m
        self._descent_z = max(floor, self._descent_z - speed * dt_s)
        end = self._ref._rows[1][-1]
        return [end[0], end[1], min(self._descent_z, top)], [0.0, 0.0, -speed], [0.0, 0.0, 0.0], True

    def update(
        self, t_s: float, position_ned_m: Sequence[float], velocity_ned_mps: Sequence[float], yaw_ned_rad: float
    ) -> tuple[AttitudeSetpoint, TrackingStatus]:
        """One control step at plan time ``t_s`` (seconds since engage), on Python floats (numpy's per-call cost
        on 3-vectors was most of a setpoint's)."""
        dt = 0.0 if self._last_t is None else min(max(t_s - self._last_t, 0.0), 0.2)
        self._last_t = t_s
        p = list(frames.ned_to_enu_floats(position_ned_m))
        v = frames.ned_to_enu_floats(velocity_ned_mps)
        self._horizontal_speed = math.hypot(v[0], v[1])
        g = self._g
        p_ref, v_ref, a_ref, descending = self._reference(t_s, dt, p[2])
        e_p = [r - x for r, x in zip(p_ref, p, strict=True)]
        e_v = [r - x for r, x in zip(v_ref, v, strict=True)]
        kp = (g.kp_horizontal, g.kp_horizontal, g.kp_vertical)
        kd = (g.kd_horizontal, g.kd_horizontal, g.kd_vertical)
        a_cmd = [a + kp[k] * e_p[k] + kd[k] * e_v[k] for k, a in enumerate(a_ref)]

        a_clamped = self._clamp(a_cmd)
        acc_ned = frames.enu_to_ned_floats(a_clamped)
        roll, pitch, thrust_n = frames.attitude_from_acceleration_ned_floats(
            acc_ned, yaw_ned_rad, self._v.mass_kg, self._v.gravity_mps2
        )
        raw = float(frames.thrust_n_to_normalized(thrust_n, self._hover, self._v.weight_n))
        thrust = min(max(raw, self._min_thrust), self._max_thrust_norm)

        # Hover-thrust estimate: a steady vertical speed error means the thrust scale is off. Anti-windup: no
        # raising it while the demand is clipped (a vehicle that cannot climb says nothing about the scale), and
        # it stays within 30 % of the initial value (PX4's MPC_THR_HOVER).
        correction = g.hover_gain * (e_v[2] + 0.3 * e_p[2]) * dt
        saturated = a_clamped[2] < a_cmd[2] - 1e-9  # the ceiling is applied in _clamp, in normalized units
        # In the final descent a descent slower than asked for is more likely the ground (or PX4's estimate
        # creeping down on it) than too much hover thrust: lowering the estimate there kept the command at
        # hover on the ground, hiding the contact (SITL scale 0.8: noticed 7 s late, estimate 1 m high).
        if not (saturated and correction > 0) and not (descending and correction < 0):
            lo, hi = self._hover_bounds
            self._hover = min(max(self._hover + correction, lo), hi)
        sp = AttitudeSetpoint(roll, pitch, frames.wrap_angle_float(yaw_ned_rad), thrust)
        status = TrackingStatus(
            position_error_m=math.sqrt(e_p[0] * e_p[0] + e_p[1] * e_p[1] + e_p[2] * e_p[2]),
            velocity_error_mps=math.sqrt(e_v[0] * e_v[0] + e_v[1] * e_v[1] + e_v[2] * e_v[2]),
            hover_thrust=self._hover,
            final_descent=descending,
            reference_m=(p_ref[0], p_ref[1], p_ref[2]),
            descent_speed_mps=-v_ref[2] if descending else 0.0,
        )
        return sp, status

    def _clamp(self, a: Vec3) -> Vec3:
        """Vertical first: keep thrust within the envelope, then limit tilt and the horizontal share."""
        m, grav = self._v.mass_kg, self._v.gravity_mps2
        # The ceiling is physical: PX4's collective command is the fraction of full thrust. Converting newtons
        # through the hover estimate instead would scale the ceiling by that estimate's error, and a marginal
        # vehicle with an underestimated hover thrust would sink at the ceiling, unable to learn the scale.
        ceiling_norm = min(self._max_thrust_norm, self._g.thrust_margin * self._max_thrust_n / self._v.max_thrust_n)
        t_max = ceiling_norm * self._v.weight_n / self._hover
        az_max = t_max / m - grav
        az = min(max(a[2], -self._g.max_descent_accel_mps2), az_max)
        lift = grav + az  # required vertical specific force
        hx, hy = a[0], a[1]
        h_norm = math.sqrt(hx * hx + hy * hy)
        h_max = min(lift * math.tan(self._env.max_tilt_rad), math.sqrt(max((t_max / m) ** 2 - lift**2, 0.0)))
        if h_norm > h_max:
            scale = h_max / h_norm
            hx, hy = hx * scale, hy * scale
        return [hx, hy, az]
