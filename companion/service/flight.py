"""The active landing: the reference being flown, the tracker, the yaw torque, the contact detector, and the
setpoint function the streamer calls every tick; plus :func:`verdict`, the pure per-tick decision.

A flight starts with a hold reference at the measured position (arresting the sink at the envelope's limits)
and switches to each plan as it arrives. After ground contact the setpoints go to idle thrust, level, no yaw
torque: never hover thrust or torque to a vehicle on the ground.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion import frames
from companion.control.setpoint import AttitudeSetpoint
from companion.control.touchdown import Contact, ContactConfig, ContactDetector
from companion.control.tracker import Reference, Tracker, TrackerGains, TrackingStatus
from companion.control.yaw import YawDecision, YawLevel, YawTorqueSizer
from companion.envelope import Envelope
from companion.profile import Vehicle
from companion.service.hub import TelemetryHub
from companion.service.landing import Landing
from companion.service.record import FlightRecord
from companion.service.telemetry import FlightStatus, Imu, Kinematics

IDLE_THRUST = 0.0  # after contact: PX4 keeps armed motors at idle
# The touchdown is near (the accelerometer at the contact cue's rate from then on) this long before the earliest
# contact the estimate allows (the ground taken for the landing plus the estimate's altitude error) at the present
# sink, and never later than this high above it: the touch cue's noise estimate (TOUCH_NOISE_TIME_S) settles
# before the jolt, and the final descent (0.2 m/s) flies its last ~10 s, not the whole approach, at that rate
CONTACT_WATCH_S = 3.0
CONTACT_WATCH_HEIGHT_M = 1.0
# Without a plan (none was feasible) nothing is kept in reserve: the tracker may ask for the envelope's whole
# thrust, and the yaw torque loads the healthy pair to the top and the weak pair to its estimated limit. The
# descent is straight down where the vehicle is: the reference follows a vehicle that sinks faster than it
# down (see TrackerGains.follow_down), sideways motion is damped but not steered back to where it began, and the
# final descent never pauses for sideways motion (a vehicle at full thrust cannot stop drifting).
ALL_OUT_THRUST_MARGIN = 1.0
ALL_OUT_KP_HORIZONTAL = 0.0
ALL_OUT_FINAL_HORIZONTAL_SPEED_MPS = math.inf
ALL_OUT_TORQUE = {"margin": 0.0, "top": 1.0}


@dataclass(frozen=True)
class FlightSpec:
    """What a flight needs besides its reference: the vehicle (until a plan brings its own), gains and the contact
    detector's settings."""

    vehicle: Vehicle
    gains: TrackerGains
    contact: ContactConfig


def touchdown_near(kin: Kinematics, ground_z_m: float, altitude_error_m: float) -> bool:
    """Whether the touchdown could come soon: within ``CONTACT_WATCH_HEIGHT_M`` of, or ``CONTACT_WATCH_S`` of
    sink from, the earliest contact the estimate allows (``altitude_error_m`` above the ground at ENU altitude
    ``ground_z_m``)."""
    height_m = -kin.position_ned_m[2] - ground_z_m - altitude_error_m
    return height_m <= CONTACT_WATCH_HEIGHT_M or height_m <= CONTACT_WATCH_S * kin.velocity_ned_mps[2]


class ActiveFlight:
    """One landing in progress; :meth:`setpoint` is called by the streamer, the rest by the service."""

    def __init__(
        self, spec: FlightSpec, hub: TelemetryHub, record: FlightRecord, now: Callable[[], float],
        envelope: Envelope, decision: YawDecision, limits: tuple[float, ...], hover_thrust: float,
        ground_z_m: float, thrust_ceiling_n: float,
    ) -> None:
        self._spec = spec
        self._vehicle = spec.vehicle  # the calibrated vehicle of the latest plan (a replan may re-estimate it)
        self._gains = spec.gains
        self._all_out = False  # flying without a plan: no reserves (see ALL_OUT_*)
        self._hub = hub
        self._record = record
        self._now = now
        self.limits = limits
        self.decision = decision
        self.status: TrackingStatus | None = None
        self.contact: Contact | None = None
        self.max_tilt_rad = 0.0
        self.last_thrust = hover_thrust
        self._contact = ContactDetector(spec.contact)
        self._last_t: float | None = None
        self._sizer: YawTorqueSizer | None = None
        self._envelope = envelope
        self.ground_z_m = ground_z_m
        self._plan_t0 = now()
        kin = hub.kinematics.value
        here = np.zeros(3) if kin is None else frames.ned_to_enu(kin.position_ned_m)
        self._tracker = self._make_tracker(Reference.hold(here), envelope, hover_thrust, ground_z_m, thrust_ceiling_n)

    # -- changes the service makes -------------------------------------------------------------------------

    def _make_tracker(
        self, ref: Reference, envelope: Envelope, hover: float, ground_z_m: float, ceiling_n: float
    ) -> Tracker:
        self._sizer = None
        if self.decision.level is YawLevel.TORQUE:
            self._sizer = self._torque_sizer(self.limits)
        return Tracker(
            self._vehicle, envelope, ref, hover, self._gains, ground_z_m=ground_z_m,
            max_thrust_n=ceiling_n, max_thrust_norm=1.0 if self._sizer is None else self._sizer.max_collective,
        )

    def _torque_sizer(self, limits: tuple[float, ...]) -> YawTorqueSizer:
        """The yaw torque for the weakest motor (no reserves while flying without a plan)."""
        weak, limit_e = int(np.argmin(limits)) + 1, float(min(limits))
        if self._all_out:
            return YawTorqueSizer(self._vehicle, weak, limit_e, **ALL_OUT_TORQUE)
        return YawTorqueSizer(self._vehicle, weak, limit_e)

    def switch(self, landing: Landing) -> None:
        """Follow a new plan; its t = 0 is when its start state was sampled."""
        tr = landing.plan.trajectory
        self._vehicle = landing.vehicle
        self._gains = self._spec.gains
        self._all_out = False
        ref = Reference.from_states(tr.t_s, tr.position_m, tr.velocity_mps, tr.euler_rad, tr.thrust_n,
                                    self._vehicle)
        self._envelope = landing.envelope
        self.ground_z_m = landing.ground_z_m
        self._tracker = self._make_tracker(ref, landing.envelope, self._tracker.hover_thrust, landing.ground_z_m,
                                           landing.thrust_ceiling_n)
        self._plan_t0 = landing.sampled_at_s

    def hold_here(self) -> None:
        """Brake and hold at the measured position (after PX4's failsafe had the vehicle: the plan is stale)."""
        kin = self._hub.kinematics.value
        if kin is None:
            return
        here = frames.ned_to_enu(kin.position_ned_m)
        self._tracker = self._make_tracker(Reference.hold(here), self._envelope, self._tracker.hover_thrust,
                                           self.ground_z_m, self._tracker.max_thrust_n)
        self._plan_t0 = self._now()

    def descend_here(self, speed_mps: float, final_descent_height_m: float, limits: tuple[float, ...]) -> None:
        """No plan: straight down from the measured position to the final descent, then as after a plan, with
        no reserves kept (``limits``: the motors' point estimates, what the weak motor can really give)."""
        kin = self._hub.kinematics.value
        if kin is None:
            return
        here = frames.ned_to_enu(kin.position_ned_m)
        ref = Reference.descent(here, self.ground_z_m + final_descent_height_m, speed_mps)
        self._all_out = True
        self.limits = limits
        self._gains = dataclasses.replace(self._spec.gains, thrust_margin=ALL_OUT_THRUST_MARGIN,
                                          kp_horizontal=ALL_OUT_KP_HORIZONTAL, follow_down=True,
                                          final_horizontal_speed_mps=ALL_OUT_FINAL_HORIZONTAL_SPEED_MPS)
        self._tracker = self._make_tracker(ref, self._envelope, self._tracker.hover_thrust, self.ground_z_m,
                                           self._tracker.max_thrust_n)
        self._plan_t0 = self._now()

    def retune(self, limits: tuple[float, ...], decision: YawDecision) -> None:
        """New limits and yaw level (the next :meth:`switch` builds the tracker for them)."""
        self.limits = limits
        self.decision = decision

    def weaken(self, limits: tuple[float, ...], decision: YawDecision, envelope: Envelope) -> None:
        """A motor got weaker (or the vehicle flew weaker than planned) and no new plan exists yet: clamp to the
        new envelope, resize the yaw torque."""
        self.retune(limits, decision)
        self._envelope = envelope
        self._tracker.set_envelope(envelope)
        self._sizer = None
        if decision.level is YawLevel.TORQUE:
            self._sizer = self._torque_sizer(limits)
            self._tracker.set_thrust_norm_ceiling(self._sizer.max_collective)

    def near_ground(self, altitude_error_m: float) -> bool:
        """:func:`touchdown_near` at the latest position and velocity (none yet: near, the safe answer)."""
        kin = self._hub.kinematics.value
        return kin is None or touchdown_near(kin, self.ground_z_m, altitude_error_m)

    def on_imu(self, t_s: float, imu: Imu) -> None:
        """An accelerometer sample (hub clock): the contact detector's touch cue sees every one."""
        if self.contact is None:
            self._contact.update_imu(t_s, imu.accel_frd_mps2)

    # -- the streamer's tick -------------------------------------------------------------------------------

    def setpoint(self, _t_stream_s: float) -> AttitudeSetpoint | None:
        stamped, att = self._hub.kinematics.latest, self._hub.attitude.value
        if stamped is None or att is None:
            return None
        kin = stamped.value
        now = self._now()
        dt = 0.0 if self._last_t is None else now - self._last_t
        self._last_t = now
        sp, self.status = self._tracker.update(
            now - self._plan_t0, kin.position_ned_m, kin.velocity_ned_mps, att.euler_ned_rad[2]
        )
        roll, pitch = att.euler_ned_rad[0], att.euler_ned_rad[1]
        tilt = math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch))))
        imu = self._hub.imu.latest
        if self.contact is None:
            height = -kin.position_ned_m[2] - self.ground_z_m
            self._contact.update(
                stamped.t_s, kin.velocity_ned_mps, tilt, height, self.status.descent_speed_mps > 0.0,
                self.status.descent_speed_mps, self.last_thrust, self.status.hover_thrust,
                pulled_down=self.status.reference_m[2] <= -kin.position_ned_m[2],
            )
            self.contact = self._contact.contact
        if self.contact is not None:
            sp = dataclasses.replace(sp, roll_rad=0.0, pitch_rad=0.0, thrust=IDLE_THRUST, yaw_torque=None)
        elif self._sizer is not None:
            sp = dataclasses.replace(sp, yaw_torque=self._sizer.update(sp.thrust, dt))
        self.last_thrust = sp.thrust
        self.max_tilt_rad = max(self.max_tilt_rad, math.acos(math.cos(sp.roll_rad) * math.cos(sp.pitch_rad)))
        self._record.write(
            "setpoint", now, roll_rad=sp.roll_rad, pitch_rad=sp.pitch_rad, yaw_rad=sp.yaw_rad, thrust=sp.thrust,
            yaw_torque=sp.yaw_torque, reference_enu_m=list(self.status.reference_m),
            position_error_m=self.status.position_error_m, hover_thrust=self.status.hover_thrust,
            specific_force_frd_mps2=None if imu is None else list(imu.value.accel_frd_mps2),
        )
        return sp


# ---------------------------------------------------------------------------------------------- the verdict


@dataclass(frozen=True)
class Verdict:
    """What one watch tick decides: go on, replan, the vehicle is down, or leave (fallback / stand down)."""

    action: str  # continue, replan, replan_below, contact, fallback, stand_down, ride_out
    reason: str = ""


CONTINUE = Verdict("continue")
STALE_FOR_DECISIONS_S = 0.3  # a position older than this (a stalling link) decides no replan and no abort


@dataclass(frozen=True)
class WatchInputs:
    """Everything :func:`verdict` looks at, as plain values."""

    stop_requested: bool
    stream_error: str | None  # the setpoint stream ended (with this error), or None while it runs
    status: FlightStatus | None
    offboard_confirmed: bool  # PX4 has reported OFFBOARD since the service engaged
    position_age_s: float
    link_lost_s: float
    tracking: TrackingStatus | None
    abort_error_m: float
    replan_error_m: float
    contact: Contact | None
    new_fault: bool
    px4_can_hold: bool  # the envelope says PX4's own LAND could hold this vehicle


def verdict(w: WatchInputs) -> Verdict:
    """The pure per-tick decision of an active landing (the service acts on it)."""
    if w.contact is not None:
        return Verdict("contact", f"ground contact ({w.contact.cue})")
    if w.stream_error is not None:
        return Verdict("fallback", f"setpoint stream stopped: {w.stream_error}" if w.stream_error else
                       "setpoint stream stopped")
    if w.position_age_s > w.link_lost_s:
        reason = f"link lost: no position for {w.position_age_s:.1f} s"
        return Verdict("fallback" if w.px4_can_hold else "ride_out", reason)
    if w.position_age_s > STALE_FOR_DECISIONS_S:
        return CONTINUE  # no decision on an old position: the plan goes on until the link is lost or back
    if w.offboard_confirmed and w.status is not None and w.status.flight_mode != "OFFBOARD":
        return Verdict("stand_down", f"pilot or PX4 switched to {w.status.flight_mode}")
    if w.stop_requested:
        return Verdict("fallback", "shutdown requested while flying")
    ts = w.tracking
    if ts is not None and ts.position_error_m > w.abort_error_m:
        reason = f"tracking diverged: {ts.position_error_m:.1f} m off the plan"
        # PX4's LAND would not hold this vehicle either: land where it is instead, under the service's control
        return Verdict("fallback", reason) if w.px4_can_hold else Verdict("replan_below", reason)
    if w.new_fault or (ts is not None and ts.position_error_m > w.replan_error_m and not ts.final_descent):
        return Verdict("replan", "new fault" if w.new_fault else "tracking error")
    return CONTINUE
