"""PX4's commander and navigator, reduced to what the fake needs: arming, modes, landing, failsafes.

Per physics step :meth:`Commander.control` runs the checks (offboard loss -> ``COM_OBL_RC_ACT``, landed
detection, auto-disarm after ``COM_DISARM_LAND`` / ``COM_DISARM_PRFLT``, takeoff complete -> Hold) and turns
the current mode into a setpoint for the cascade. High-level requests (arm, takeoff, mode ...) return a
MAV_RESULT and set :attr:`Commander.changed` so the autopilot sends an extra HEARTBEAT.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal

from companion.sim.controller import (
    NAN3,
    AttitudeTarget,
    Cascade,
    NedState,
    PositionTarget,
    RateTarget,
    gains_from_params,
)
from companion.sim.modes import OFFBOARD_LOSS_ACTIONS, FlightMode
from companion.sim.params import ParamStore
from companion.sim.telemetry import LANDED_IN_AIR, LANDED_LANDING, LANDED_ON_GROUND, LANDED_TAKEOFF
from companion.sim.vehicle import Airframe, Touchdown

log = logging.getLogger(__name__)

# MAV_RESULT
ACCEPTED = 0
TEMPORARILY_REJECTED = 1
DENIED = 2
UNSUPPORTED = 3
FAILED = 4

EmitFn = Callable[[float, str, dict[str, Any]], None]

OFFBOARD_FRESH_S = 0.5  # a stream of > 2 Hz has a setpoint younger than this
# PX4's land detector (SITL v1.16): ON_GROUND 2.1-3.9 s after contact with low thrust, never while offboard
# thrust stays near hover; no auto-disarm in OFFBOARD
LANDED_CONFIRM_S = 3.0
TAKEOFF_ACCEPT_M = 0.3
HOLD_BRAKE_S = 0.6  # latch Hold where the vehicle will have stopped, not where it was


@dataclass(frozen=True)
class OffboardSetpoint:
    kind: Literal["attitude", "rates", "position"]
    t_s: float
    attitude: AttitudeTarget | None = None
    rates: RateTarget | None = None
    position: PositionTarget | None = None


class Commander:
    """Arming state, flight mode, land detector and the mode -> setpoint logic."""

    def __init__(
        self,
        params: ParamStore,
        cascade: Cascade,
        airframe: Airframe,
        emit: EmitFn,
        dt_s: float,
        position_every: int,
        crash_speed_mps: float,
        crash_tilt_rad: float,
    ) -> None:
        self.params = params
        self.cascade = cascade
        self.airframe = airframe
        self._idle = (0.0,) * airframe.n_motors  # the commands while disarmed or on the ground
        self._emit = emit
        self.dt_s = dt_s
        self._position_every = max(1, position_every)
        self.crash_speed_mps = crash_speed_mps
        self.crash_tilt_rad = crash_tilt_rad
        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed = airframe.contact
        self.crashed = False
        self.terminated = False
        self.changed = False
        self.offboard: OffboardSetpoint | None = None
        self._step = 0
        self._pos_countdown = 0
        self._att_target = AttitudeTarget((1.0, 0.0, 0.0, 0.0), 0.0)
        self.position_target: PositionTarget | None = None  # the position controller's; None while it does not run
        self._hold: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._hold_yaw = 0.0
        self._takeoff_alt_m = 0.0
        self._rtl_phase = "climb"
        self._rtl_z = 0.0
        self._contact_since: float | None = None
        self._landed_since: float | None = 0.0 if self.landed else None
        self._armed_at = 0.0
        self._took_off = False
        self._last_est: NedState | None = None

    # -- helpers -------------------------------------------------------------------------------------------

    def _p(self, name: str) -> float:
        return self.params.get(name)

    def on_params_changed(self) -> None:
        self.cascade.gains = gains_from_params(self.params.snapshot())

    @property
    def landed_state(self) -> int:
        if self.landed:
            return LANDED_ON_GROUND
        if self.mode is FlightMode.TAKEOFF:
            return LANDED_TAKEOFF
        if self.mode is FlightMode.LAND or (self.mode is FlightMode.RTL and self._rtl_phase == "land"):
            return LANDED_LANDING
        return LANDED_IN_AIR

    @property
    def prearm_ok(self) -> bool:
        return not (self.crashed or self.terminated)

    @property
    def attitude_setpoint(self) -> AttitudeTarget:
        """The attitude controller's input: offboard's attitude setpoint, else the position controller's output."""
        sp = self.offboard
        if self.mode is FlightMode.OFFBOARD and sp is not None and sp.kind == "attitude" and sp.attitude is not None:
            return sp.attitude
        return self._att_target

    def offboard_fresh(self, now: float) -> bool:
        return self.offboard is not None and now - self.offboard.t_s < OFFBOARD_FRESH_S

    # -- spawn ---------------------------------------------------------------------------------------------

    def spawn_airborne(self, est: NedState, hover_command: float) -> None:
        """Start armed in Hold at the current position, with the velocity integrator at the hover thrust."""
        self.armed = True
        self._took_off = True
        self.landed = False
        self._landed_since = None
        self._set_mode(FlightMode.HOLD, 0.0, est, "spawn")
        hover = self.cascade.gains.position.hover_thrust
        # PX4: thrust_z = acc_z * hover / g - hover; pick acc_z (the integrator) so the thrust is the physical hover
        self.cascade.position._vel_int[2] = (hover - hover_command) * 9.80665 / hover

    # -- requests (return MAV_RESULT) ----------------------------------------------------------------------

    def arm(self, now: float) -> int:
        if self.armed:
            return ACCEPTED
        if not self.prearm_ok:
            return DENIED
        if not self.landed:
            return DENIED
        if self.mode in (FlightMode.LAND, FlightMode.RTL):
            return DENIED
        if self.mode is FlightMode.OFFBOARD and not self.offboard_fresh(now):
            return DENIED
        self.armed = True
        self._armed_at = now
        self._took_off = False
        self.cascade.reset()
        self.changed = True
        self._emit(now, "armed", {"mode": self.mode.name})
        return ACCEPTED

    def disarm(self, now: float, force: bool, reason: str = "command") -> int:
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            return DENIED
        self.armed = False
        self.changed = True
        self._emit(now, "disarmed", {"reason": reason, "forced": force, "landed": self.landed})
        return ACCEPTED

    def terminate(self, now: float, reason: str) -> None:
        self.terminated = True
        self.disarm(now, force=True, reason=reason)
        self._emit(now, "terminated", {"reason": reason})

    def takeoff(self, now: float, altitude_m: float | None) -> int:
        if not self.prearm_ok:
            return DENIED
        alt = altitude_m if altitude_m is not None and math.isfinite(altitude_m) and altitude_m > 0.0 else None
        self._takeoff_alt_m = alt if alt is not None else self._p("MIS_TAKEOFF_ALT")
        self._set_mode(FlightMode.TAKEOFF, now, self._last_est, "command")
        return ACCEPTED

    def request_mode(self, mode: FlightMode, now: float) -> int:
        if mode is FlightMode.OFFBOARD and self._p("SIM_OFFB_REJECT") >= 1.0:
            return DENIED
        if mode is FlightMode.OFFBOARD and not self.offboard_fresh(now):
            return TEMPORARILY_REJECTED
        if mode is FlightMode.TAKEOFF:
            return self.takeoff(now, None)
        if mode is not self.mode:
            self._set_mode(mode, now, self._last_est, "command")
        return ACCEPTED

    def pilot_mode(self, mode: FlightMode, now: float) -> None:
        """A mode switch from the pilot's RC: it always wins, whatever the companion streams."""
        self._set_mode(mode, now, self._last_est, "pilot")

    def set_offboard(self, sp: OffboardSetpoint) -> None:
        self.offboard = sp

    # -- modes ---------------------------------------------------------------------------------------------

    def _set_mode(self, mode: FlightMode, now: float, est: NedState | None, reason: str) -> None:
        old = self.mode
        self.mode = mode
        est = est if est is not None else self.airframe.ned_state()
        n, e, d = est.pos
        vn, ve, vd = est.vel
        if reason == "takeoff_complete":
            self._hold = (self._hold[0], self._hold[1], -self._takeoff_alt_m)  # PX4 loiters at the takeoff point
        elif mode in (FlightMode.HOLD, FlightMode.POSITION, FlightMode.ALTITUDE):
            self._hold = (n + vn * HOLD_BRAKE_S, e + ve * HOLD_BRAKE_S, d + vd * 0.3)
        else:
            self._hold = (n, e, d)
        self._hold_yaw = est.yaw
        if mode is FlightMode.RTL:
            self._rtl_phase = "climb"
            self._rtl_z = min(d, -self._p("RTL_RETURN_ALT"))
        self._pos_countdown = 0  # run the position controller on the next step
        self.changed = True
        if old is not mode or reason == "spawn":
            self._emit(now, "mode", {"mode": mode.name, "previous": old.name, "reason": reason})

    def _failsafe_offboard(self, now: float, est: NedState) -> None:
        code = int(self._p("COM_OBL_RC_ACT"))
        action = OFFBOARD_LOSS_ACTIONS.get(code, "land")
        self._emit(now, "failsafe", {"reason": "offboard_loss", "action": action, "COM_OBL_RC_ACT": code})
        if action == "terminate":
            self.terminate(now, "offboard_loss")
        elif action == "disarm":
            self.disarm(now, force=True, reason="offboard_loss")
        else:
            mode = {
                "position": FlightMode.POSITION,
                "altitude": FlightMode.ALTITUDE,
                "land": FlightMode.LAND,
                "rtl": FlightMode.RTL,
                "hold": FlightMode.HOLD,
            }[action]
            self._set_mode(mode, now, est, "failsafe")

    def _land_speed(self, altitude_m: float) -> float:
        slow, fast = self._p("MPC_LAND_SPEED"), self._p("MPC_Z_V_AUTO_DN")
        alt1, alt2 = self._p("MPC_LAND_ALT1"), self._p("MPC_LAND_ALT2")
        if altitude_m <= alt2 or fast <= slow:
            return slow
        if altitude_m >= alt1 or alt1 <= alt2:
            return fast
        return slow + (fast - slow) * (altitude_m - alt2) / (alt1 - alt2)

    def _position_target(self, est: NedState) -> PositionTarget:
        hn, he, hd = self._hold
        yaw = self._hold_yaw
        mode = self.mode
        if mode is FlightMode.TAKEOFF:
            return PositionTarget((hn, he, -self._takeoff_alt_m), NAN3, yaw, max_vel_up=self._p("MPC_TKO_SPEED"))
        if mode is FlightMode.LAND:
            v = self._land_speed(-est.pos[2])
            return PositionTarget((hn, he, math.nan), (math.nan, math.nan, v), yaw, max_vel_down=v)
        if mode is FlightMode.RTL:
            return self._rtl_target(est)
        return PositionTarget((hn, he, hd), NAN3, yaw)

    def _rtl_target(self, est: NedState) -> PositionTarget:
        yaw = self._hold_yaw
        if self._rtl_phase == "climb":
            if abs(est.pos[2] - self._rtl_z) < 0.5:
                self._rtl_phase = "return"
            return PositionTarget((self._hold[0], self._hold[1], self._rtl_z), NAN3, yaw)
        if self._rtl_phase == "return":
            if math.hypot(est.pos[0], est.pos[1]) < 1.0:
                self._rtl_phase = "land"
            return PositionTarget((0.0, 0.0, self._rtl_z), NAN3, yaw, max_vel_xy=self._p("MPC_XY_CRUISE"))
        v = self._land_speed(-est.pos[2])
        return PositionTarget((0.0, 0.0, math.nan), (math.nan, math.nan, v), yaw, max_vel_down=v)

    # -- per step ------------------------------------------------------------------------------------------

    def _checks(self, est: NedState, now: float) -> None:
        if self.mode is FlightMode.OFFBOARD:
            sp = self.offboard
            if sp is None or now - sp.t_s > self._p("COM_OF_LOSS_T"):
                self._failsafe_offboard(now, est)

        # land detector: ground contact with low thrust for a moment; lift-off clears it
        contact = self.airframe.contact
        if self.landed:
            if not contact:
                self.landed = False
                self._landed_since = None
                self._took_off = True
                self._emit(now, "liftoff", {"mode": self.mode.name})
        elif contact and (self.cascade.last_thrust < 0.7 * self._p("MPC_THR_HOVER") or not self.armed):
            if self._contact_since is None:
                self._contact_since = now
            elif now - self._contact_since >= LANDED_CONFIRM_S:
                self.landed = True
                self._landed_since = now
                self.changed = True
                self._emit(now, "landed", {"mode": self.mode.name})
        else:
            self._contact_since = None

        if self.armed and self.landed and self._landed_since is not None and self.mode is not FlightMode.OFFBOARD:
            t_land, t_pre = self._p("COM_DISARM_LAND"), self._p("COM_DISARM_PRFLT")
            if self._took_off and t_land > 0.0 and now - self._landed_since >= t_land:
                self.disarm(now, force=False, reason="auto_disarm_landed")
            elif not self._took_off and t_pre > 0.0 and now - max(self._armed_at, self._landed_since) >= t_pre:
                self.disarm(now, force=False, reason="auto_disarm_preflight")

        if (self.mode is FlightMode.TAKEOFF and not self.landed
                and abs(est.pos[2] + self._takeoff_alt_m) < TAKEOFF_ACCEPT_M):
            self._set_mode(FlightMode.HOLD, now, est, "takeoff_complete")

    def control(self, est: NedState, now: float) -> tuple[float, ...]:
        """Motor commands (normalized) for this step."""
        self._last_est = est
        self._checks(est, now)
        dt = self.dt_s
        c = self.cascade
        if not self.armed:
            c.reset()
            c.last_thrust = 0.0
            self.position_target = None
            return self._idle
        if self.landed and self.mode not in (FlightMode.TAKEOFF, FlightMode.OFFBOARD):
            c.reset()  # armed on the ground: spin at idle, no integrator wind-up
            c.last_thrust = 0.0
            self.position_target = None
            return self._idle

        if self.mode is FlightMode.OFFBOARD and self.offboard is not None:
            sp = self.offboard
            if sp.kind == "rates" and sp.rates is not None:
                self.position_target = None
                return c.step_rates(sp.rates, est, dt, self.landed).commands
            if sp.kind == "attitude" and sp.attitude is not None:
                self.position_target = None
                return c.step_attitude(sp.attitude, est, dt, self.landed).commands
            target = sp.position
        else:
            target = None

        self._pos_countdown -= 1
        if self._pos_countdown <= 0:
            self._pos_countdown = self._position_every
            tgt = target if target is not None else self._position_target(est)
            self.position_target = tgt
            self._att_target = c.position.update(tgt, est, c.gains.position, dt * self._position_every)
        return c.step_attitude(self._att_target, est, dt, self.landed).commands

    def on_touchdown(self, td: Touchdown, now: float) -> None:
        crash = td.speed_mps > self.crash_speed_mps or td.tilt_rad > self.crash_tilt_rad
        self._emit(
            now,
            "touchdown",
            {
                "speed_mps": td.speed_mps,
                "horizontal_speed_mps": td.horizontal_speed_mps,
                "tilt_deg": math.degrees(td.tilt_rad),
                "crash": crash,
            },
        )
        if crash and not self.crashed:
            self.crashed = True
            self._emit(now, "crash", {"speed_mps": td.speed_mps, "tilt_deg": math.degrees(td.tilt_rad)})
            if self.armed:
                self.disarm(now, force=True, reason="crash")

    def with_thrust_ignored(self, sp: AttitudeTarget) -> AttitudeTarget:
        """SET_ATTITUDE_TARGET with thrust ignored keeps the previous thrust."""
        prev = self.offboard.attitude if self.offboard is not None else None
        return replace(sp, thrust=prev.thrust if prev is not None else 0.0)
