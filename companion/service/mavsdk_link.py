"""The MAVLink link to PX4 through MAVSDK 4.x: the only module of the project that imports ``mavsdk``.

Decisions (MAVSDK 4.1 facts in ``docs/px4.md``):
- The autopilot's system and component id come from discovery; every raw message and command targets them,
  and raw telemetry from any other sender is ignored. MAVSDK reports a raw send to a wrong or vanished target
  only in its log ("Sending message failed"), so those log lines count as failed sends.
- One plugin object per system, kept for the link's lifetime; one subscription per stream, published to a
  latest-value :class:`~companion.service.hub.Topic` (stale samples are dropped, never queued).
- Setpoints go out as raw SET_ATTITUDE_TARGET through MavlinkDirect, and OFFBOARD is entered with a raw
  DO_SET_MODE, instead of ``Offboard.set_attitude``/``start``: the plugin ignores body rates (the yaw-torque
  lever needs ``body_yaw_rate``) and re-sends its last setpoint at 20 Hz forever, even when this process is
  stuck -- with raw setpoints a stall stops the stream and PX4's own offboard-loss failsafe takes over.
- Blocking MAVSDK calls run in the loop's default executor; commands are limited to two in flight so a
  silent vehicle can never take every worker thread away from the setpoint stream.
- Every MAVSDK error is turned into :class:`~companion.errors.LinkError` here.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from collections.abc import AsyncIterator, Callable, Coroutine
from typing import Any

from mavsdk import MavsdkError
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.logging import LogLevel, log_subscribe
from mavsdk.plugins.mavlink_direct import MavlinkMessage

from companion import frames
from companion.control.setpoint import AttitudeSetpoint
from companion.errors import LinkError
from companion.service.hub import TelemetryHub
from companion.service.link import INT_PARAMS, AutopilotIdentity
from companion.service.telemetry import (
    ActuatorOutputs,
    AttitudeState,
    FlightStatus,
    HomePosition,
    Kinematics,
    RawMessage,
)

log = logging.getLogger(__name__)

COMPANION_SYSTEM_ID = 1  # what Configuration(COMPANION_COMPUTER) uses ...
COMPANION_COMPONENT_ID = 195  # ... with MAV_COMP_ID_ONBOARD_COMPUTER
AUTOPILOT_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
SEND_FAILED_LOG = "Sending message failed"
PX4_OFFBOARD_MAIN_MODE = 6
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_SET_MESSAGE_INTERVAL = 511
ESC_INFO_ID = 290
ESC_STATUS_ID = 291
# SET_ATTITUDE_TARGET type_mask: ignore body roll/pitch rates (bits 0, 1); bit 2 ignores the yaw rate.
TYPE_MASK_ATTITUDE = 0b0000_0111
TYPE_MASK_ATTITUDE_YAW_TORQUE = 0b0000_0011


_MAVSDK_LEVELS = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO, LogLevel.WARN: logging.WARNING}
_mavsdk_log = logging.getLogger("mavsdk")


class _MavsdkLogs:
    """Forwards MAVSDK's C++ log lines to Python logging (logger ``mavsdk``) and counts failed raw sends.

    Called from a MAVSDK thread; an int increment is atomic under the GIL.
    """

    def __init__(self) -> None:
        self.send_failures = 0

    def __call__(self, level: LogLevel, message: str, file: str | None, line: int) -> bool:
        if SEND_FAILED_LOG in message:
            self.send_failures += 1
        _mavsdk_log.log(_MAVSDK_LEVELS.get(level, logging.ERROR), "%s", message)
        return True  # suppress MAVSDK's own coloured stdout output


class MavsdkLink:
    """Connection, telemetry subscriptions, parameters, commands and setpoints for one autopilot."""

    def __init__(
        self, url: str, hub: TelemetryHub, timeout_s: float = 10.0, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.url = url
        self.hub = hub
        self._timeout_s = timeout_s
        self._clock = clock
        self._mavsdk: Mavsdk | None = None
        self._commands = asyncio.Semaphore(2)
        self._status = FlightStatus(armed=False, in_air=False, landed_state="UNKNOWN", flight_mode="UNKNOWN")
        self._boot = clock()
        self._logs = _MavsdkLogs()
        self._failures_seen = 0
        self.identity = AutopilotIdentity(0, 0)

    async def __aenter__(self) -> MavsdkLink:
        log_subscribe(self._logs)
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(cfg)
        await self._mavsdk.__aenter__()
        try:
            await self._mavsdk.add_any_connection(self.url)
        except MavsdkConnectionError as e:
            await self.close()
            raise LinkError(f"cannot open {self.url}: {e}") from None
        system = await self._mavsdk.first_autopilot(timeout_s=self._timeout_s)
        if system is None:
            await self.close()
            raise LinkError(f"no autopilot heard on {self.url} within {self._timeout_s:.0f} s")
        self._telemetry = TelemetryAsync(system)
        self._action = ActionAsync(system)
        self._param = ParamAsync(system)
        self._direct = MavlinkDirectAsync(system)
        components = await system.component_ids()
        component = AUTOPILOT_COMPONENT_ID if AUTOPILOT_COMPONENT_ID in components or not components else components[0]
        self.identity = AutopilotIdentity(int(await system.get_system_id()), int(component))
        log.info("connected on %s: autopilot system %d component %d", self.url, self.identity.system_id,
                 self.identity.component_id)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        if self._mavsdk is not None:
            m, self._mavsdk = self._mavsdk, None
            await m.__aexit__(None, None, None)

    # ----------------------------------------------------------------------------------------- streams
    def stream_coroutines(self) -> list[Coroutine[Any, Any, None]]:
        """One consumer per MAVSDK stream; the service runs them in its TaskGroup."""
        return [
            self._consume(self._telemetry.subscribe_position_velocity_ned(), self._on_kinematics),
            self._consume(self._telemetry.subscribe_attitude_euler(), self._on_attitude),
            self._consume(self._telemetry.subscribe_armed(), self._on_armed),
            self._consume(self._telemetry.subscribe_in_air(), self._on_in_air),
            self._consume(self._telemetry.subscribe_landed_state(), self._on_landed),
            self._consume(self._telemetry.subscribe_flight_mode(), self._on_mode),
            self._consume(self._telemetry.subscribe_actuator_output_status(), self._on_actuators),
            self._consume(self._direct.subscribe_message("ESC_STATUS"), self._on_esc_status),
            self._consume(self._direct.subscribe_message("ESC_INFO"), self._on_esc_info),
            self._consume(self._telemetry.subscribe_home(), self._on_home),
        ]

    async def _consume(self, stream: AsyncIterator[Any], handler: Callable[[Any], None]) -> None:
        try:
            async for item in stream:
                try:
                    handler(item)
                except (AttributeError, TypeError, ValueError) as e:  # a malformed sample must not end the stream
                    log.debug("dropped malformed telemetry sample: %s", e)
        except MavsdkError as e:  # a broken stream shows up as stale telemetry, which the service acts on
            log.error("telemetry stream ended: %s", e)

    def _on_kinematics(self, pv: Any) -> None:
        p, v = pv.position, pv.velocity
        values = (p.north_m, p.east_m, p.down_m, v.north_m_s, v.east_m_s, v.down_m_s)
        self.hub.kinematics.publish(Kinematics(values[:3], values[3:]))

    def _on_attitude(self, e: Any) -> None:
        euler = (math.radians(e.roll_deg), math.radians(e.pitch_deg), math.radians(e.yaw_deg))
        self.hub.attitude.publish(AttitudeState(euler))

    def _publish_status(self, **change: Any) -> None:
        self._status = FlightStatus(**{**self._status.__dict__, **change})
        self.hub.status.publish(self._status)

    def _on_armed(self, armed: bool) -> None:
        self._publish_status(armed=bool(armed))

    def _on_in_air(self, in_air: bool) -> None:
        self._publish_status(in_air=bool(in_air))

    def _on_landed(self, state: Any) -> None:
        self._publish_status(landed_state=str(getattr(state, "name", state)))

    def _on_mode(self, mode: Any) -> None:
        self._publish_status(flight_mode=str(getattr(mode, "name", mode)))

    def _on_actuators(self, status: Any) -> None:
        self.hub.actuators.publish(ActuatorOutputs(int(status.active), tuple(float(a) for a in status.actuator)))

    def _on_home(self, home: Any) -> None:
        self.hub.home.publish(
            HomePosition(float(home.latitude_deg), float(home.longitude_deg), float(home.absolute_altitude_m))
        )

    def _from_autopilot(self, msg: Any) -> bool:
        ident = self.identity
        return int(msg.system_id) == ident.system_id and int(msg.component_id) == ident.component_id

    def _on_esc_status(self, msg: Any) -> None:
        if self._from_autopilot(msg):
            self.hub.esc_status.publish(RawMessage(str(msg.fields_json)))

    def _on_esc_info(self, msg: Any) -> None:
        if self._from_autopilot(msg):
            self.hub.esc_info.publish(RawMessage(str(msg.fields_json)))

    # ----------------------------------------------------------------------------------------- commands
    async def _guard(self, what: str, call: Coroutine[Any, Any, Any]) -> Any:
        async with self._commands:
            try:
                return await call
            except MavsdkError as e:
                raise LinkError(f"{what} failed: {getattr(e, 'result', e)!s}") from None

    async def request_rates(self, rate_hz: float, esc_rate_hz: float) -> None:
        """Ask for the streams the stages need (SET_MESSAGE_INTERVAL)."""
        await self._guard("set_rate_position_velocity_ned", self._telemetry.set_rate_position_velocity_ned(rate_hz))
        await self._guard("set_rate_attitude_euler", self._telemetry.set_rate_attitude_euler(rate_hz))
        await self._guard("set_rate_actuator_output_status", self._telemetry.set_rate_actuator_output_status(rate_hz))
        interval_us = 1e6 / esc_rate_hz
        for msg_id in (ESC_STATUS_ID, ESC_INFO_ID):
            await self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)

    async def command_long(self, command: int, *params: float) -> int:
        """Send a COMMAND_LONG and return the MAV_RESULT of its final ACK."""
        ident = self.identity
        fields: dict[str, float] = {"target_system": ident.system_id, "target_component": ident.component_id,
                                    "command": command, "confirmation": 0}
        for i in range(7):
            fields[f"param{i + 1}"] = float(params[i]) if i < len(params) else 0.0
        msg = self._message("COMMAND_LONG", fields)
        ack = await self._guard(f"command {command}", self._direct.send_command(msg))
        try:
            return int(json.loads(ack.fields_json)["result"])
        except (KeyError, ValueError, TypeError):
            raise LinkError(f"command {command}: no final COMMAND_ACK") from None

    async def get_param(self, name: str) -> float:
        if name in INT_PARAMS:
            return float(await self._guard(f"get {name}", self._param.get_param_int(name)))
        return float(await self._guard(f"get {name}", self._param.get_param_float(name)))

    async def set_param(self, name: str, value: float) -> None:
        if not math.isfinite(value):
            raise LinkError(f"refusing to set {name} to {value}")
        if name in INT_PARAMS:
            await self._guard(f"set {name}", self._param.set_param_int(name, int(value)))
        else:
            await self._guard(f"set {name}", self._param.set_param_float(name, float(value)))

    async def land(self) -> None:
        await self._guard("land", self._action.land())

    async def hold(self) -> None:
        await self._guard("hold", self._action.hold())

    async def start_offboard(self) -> None:
        """DO_SET_MODE OFFBOARD (as ``Offboard.start`` sends it); setpoints must already be streaming."""
        base_mode = 1 | (128 if self._status.armed else 0)
        result = await self.command_long(MAV_CMD_DO_SET_MODE, base_mode, PX4_OFFBOARD_MAIN_MODE)
        if result != 0:
            raise LinkError(f"offboard rejected (MAV_RESULT {result})")

    async def send_setpoint(self, sp: AttitudeSetpoint) -> None:
        """One SET_ATTITUDE_TARGET; refuses anything non-finite or out of range."""
        if not sp.is_finite() or not 0.0 <= sp.thrust <= 1.0:
            raise LinkError(f"refusing to send invalid setpoint {sp}")
        q = frames.quat_from_euler((sp.roll_rad, sp.pitch_rad, sp.yaw_rad))
        torque = sp.yaw_torque
        fields = {
            "time_boot_ms": int((self._clock() - self._boot) * 1000) & 0xFFFFFFFF,
            "target_system": self.identity.system_id,
            "target_component": self.identity.component_id,
            "type_mask": TYPE_MASK_ATTITUDE if torque is None else TYPE_MASK_ATTITUDE_YAW_TORQUE,
            "q": [float(c) for c in q],
            "body_roll_rate": 0.0,
            "body_pitch_rate": 0.0,
            "body_yaw_rate": 0.0 if torque is None else float(torque),
            "thrust": float(sp.thrust),
            "thrust_body": [0.0, 0.0, 0.0],
        }
        try:
            await self._direct.send_message(self._message("SET_ATTITUDE_TARGET", fields))
        except MavsdkError as e:
            raise LinkError(f"setpoint not sent: {getattr(e, 'result', e)!s}") from None
        failures = self._logs.send_failures
        if failures != self._failures_seen:
            self._failures_seen = failures
            raise LinkError(f"setpoint not sent: MAVSDK reports '{SEND_FAILED_LOG}' "
                            f"(target system {self.identity.system_id})")

    def _message(self, name: str, fields: dict[str, Any]) -> MavlinkMessage:
        ident = self.identity
        return MavlinkMessage(
            message_name=name, system_id=COMPANION_SYSTEM_ID, component_id=COMPANION_COMPONENT_ID,
            target_system_id=ident.system_id, target_component_id=ident.component_id, fields_json=json.dumps(fields),
        )
