"""The service's link to a fake autopilot in the same process: MAVLink message objects, no socket.

It speaks the same MAVLink as the UDP fake (the fake's own handlers answer it) and decodes telemetry into the
service's hub the way MAVSDK does (flight mode from the HEARTBEAT's PX4 custom mode, landed state from
EXTENDED_SYS_STATE, ESC messages as MavlinkDirect-style JSON), so the service code it drives is the very code
that flies PX4. Together with :mod:`companion.sim.virtual_time` a whole landing runs in simulated time.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
from collections.abc import Callable, Coroutine
from types import TracebackType
from typing import Any, TypeVar

from companion.control.setpoint import AttitudeSetpoint
from companion.errors import LinkError
from companion.service.hub import TelemetryHub
from companion.service.link import CONTACT_IMU_RATE_HZ, INT_PARAMS, AutopilotIdentity, esc_info_rate_hz
from companion.service.telemetry import (
    ActuatorOutputs,
    AttitudeState,
    FlightStatus,
    HomePosition,
    Imu,
    Kinematics,
    RawMessage,
)
from companion.sim.autopilot import FakeAutopilot
from companion.sim.controller import euler_to_quat
from companion.sim.dialect import load_dialect
from companion.sim.endpoint import COMPONENT_ID, stamp
from companion.sim.modes import FlightMode
from companion.sim.params import ParamType, decode_value, encode_value
from companion.sim.telemetry import LANDED_IN_AIR, LANDED_LANDING, LANDED_ON_GROUND, LANDED_TAKEOFF

log = logging.getLogger(__name__)

COMPANION_SYSTEM_ID = 1
COMPANION_COMPONENT_ID = 195
PEER: tuple[str, int] = ("in-process", 0)
COMMAND_TIMEOUT_S = 2.0  # MAVSDK: 4 sends 0.5 s apart
PARAM_TIMEOUT_S = 2.0
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
ARMED_FLAG = 128
CUSTOM_MODE_FLAG = 1
# message ids the service asks rates for
MSG_LOCAL_POSITION_NED, MSG_ATTITUDE, MSG_ACTUATOR_OUTPUT_STATUS, MSG_ESC_INFO, MSG_ESC_STATUS = 32, 30, 375, 290, 291
MSG_HIGHRES_IMU = 105
# SET_ATTITUDE_TARGET type_mask: ignore body roll/pitch rates (bits 0, 1); bit 2 ignores the yaw rate.
TYPE_MASK_ATTITUDE = 0b0000_0111
TYPE_MASK_ATTITUDE_YAW_TORQUE = 0b0000_0011
CMD_DO_SET_MODE, CMD_NAV_LAND, CMD_SET_MESSAGE_INTERVAL = 176, 21, 511

_MAVSDK_MODE_NAMES = {
    FlightMode.POSITION: "POSCTL", FlightMode.ALTITUDE: "ALTCTL", FlightMode.HOLD: "HOLD",
    FlightMode.TAKEOFF: "TAKEOFF", FlightMode.LAND: "LAND", FlightMode.RTL: "RETURN_TO_LAUNCH",
    FlightMode.OFFBOARD: "OFFBOARD",
}
_LANDED_NAMES = {LANDED_ON_GROUND: "ON_GROUND", LANDED_IN_AIR: "IN_AIR", LANDED_TAKEOFF: "TAKING_OFF",
                 LANDED_LANDING: "LANDING"}


K = TypeVar("K")
R = TypeVar("R")


async def _reply(pending: dict[K, asyncio.Future[R]], key: K, send: Callable[[], None], timeout_s: float,
                 timeout_message: str) -> R:
    """Send a request and wait for the reply the receive side resolves under ``key``."""
    fut: asyncio.Future[R] = asyncio.get_running_loop().create_future()
    pending[key] = fut
    send()
    try:
        async with asyncio.timeout(timeout_s):
            return await fut
    except TimeoutError:
        raise LinkError(timeout_message) from None
    finally:
        pending.pop(key, None)


def mode_name(custom_mode: int) -> str:
    """MAVSDK's FlightMode name for a PX4 custom mode."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    mode = FlightMode.from_px4(main, sub)
    return "UNKNOWN" if mode is None else _MAVSDK_MODE_NAMES[mode]


class InProcessLink:
    """A :class:`~companion.service.link.Link` to ``fake``; the fake must not be started yet (see connector)."""

    def __init__(self, fake: FakeAutopilot, hub: TelemetryHub, clock: Callable[[], float]) -> None:
        self.fake = fake
        self.hub = hub
        self._clock = clock
        self._boot = clock()
        self._m = load_dialect()
        self._tx = self._m.MAVLink(None, srcSystem=COMPANION_SYSTEM_ID, srcComponent=COMPANION_COMPONENT_ID)
        self.identity = AutopilotIdentity(fake.config.system_id, COMPONENT_ID)
        self._endpoint = fake.endpoint
        self._system_id = self.identity.system_id
        self._status = FlightStatus(armed=False, in_air=False, landed_state="UNKNOWN", flight_mode="UNKNOWN")
        self._acks: dict[int, asyncio.Future[int]] = {}
        self._params: dict[str, asyncio.Future[float]] = {}
        self._param_types: dict[str, int] = {}
        self.setpoints_sent = 0
        self._handlers: dict[str, Callable[[Any], None]] = {
            "HEARTBEAT": self._on_heartbeat, "EXTENDED_SYS_STATE": self._on_extended_sys_state,
            "LOCAL_POSITION_NED": self._on_local_position, "ATTITUDE": self._on_attitude,
            "ACTUATOR_OUTPUT_STATUS": self._on_actuators, "ESC_STATUS": self._on_esc, "ESC_INFO": self._on_esc,
            "HOME_POSITION": self._on_home, "COMMAND_ACK": self._on_ack, "PARAM_VALUE": self._on_param_value,
            "HIGHRES_IMU": self._on_imu,
        }

    async def __aenter__(self) -> InProcessLink:
        self.fake.endpoint.local_sink = self._receive
        self.fake.endpoint.local_reads = frozenset(self._handlers)
        self.fake.endpoint.peer = PEER
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.fake.endpoint.local_sink = None
        self.fake.endpoint.local_reads = None
        pending: list[asyncio.Future[Any]] = [*self._acks.values(), *self._params.values()]
        for fut in pending:
            if not fut.done():
                fut.cancel()

    # -- receiving ------------------------------------------------------------------------------------------

    def _receive(self, msg: Any) -> None:
        if self._endpoint.link_up:
            handler = self._handlers.get(msg.get_type())
            if handler is not None and msg.get_srcSystem() == self._system_id:
                handler(msg)

    def _publish_status(self, **change: Any) -> None:
        self._status = FlightStatus(**{**self._status.__dict__, **change})
        self.hub.status.publish(self._status)

    def _on_heartbeat(self, msg: Any) -> None:
        if msg.get_srcComponent() != COMPONENT_ID:
            return
        self._publish_status(armed=bool(msg.base_mode & ARMED_FLAG), flight_mode=mode_name(int(msg.custom_mode)))

    def _on_extended_sys_state(self, msg: Any) -> None:
        state = int(msg.landed_state)
        self._publish_status(in_air=state in (LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING),
                             landed_state=_LANDED_NAMES.get(state, "UNKNOWN"))

    def _on_local_position(self, msg: Any) -> None:
        self.hub.kinematics.publish(Kinematics((float(msg.x), float(msg.y), float(msg.z)),
                                               (float(msg.vx), float(msg.vy), float(msg.vz))))

    def _on_attitude(self, msg: Any) -> None:
        self.hub.attitude.publish(AttitudeState((float(msg.roll), float(msg.pitch), float(msg.yaw))))

    def _on_imu(self, msg: Any) -> None:
        self.hub.imu.publish(Imu((float(msg.xacc), float(msg.yacc), float(msg.zacc))))

    def _on_actuators(self, msg: Any) -> None:
        self.hub.actuators.publish(ActuatorOutputs(int(msg.active), tuple(map(float, msg.actuator))))

    def _on_esc(self, msg: Any) -> None:
        name = msg.get_type()
        fields = {"message_id": msg.get_msgId(), "message_name": name}
        for field in msg.get_fieldnames():  # pymavlink's to_dict, without its "mavpackettype"
            fields[field] = msg.format_attr(field)
        topic = self.hub.esc_status if name == "ESC_STATUS" else self.hub.esc_info
        topic.publish(RawMessage(json.dumps(fields)))

    def _on_home(self, msg: Any) -> None:
        self.hub.home.publish(HomePosition(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3))

    def _on_ack(self, msg: Any) -> None:
        if int(msg.result) == MAV_RESULT_IN_PROGRESS:
            return
        fut = self._acks.pop(int(msg.command), None)
        if fut is not None and not fut.done():
            fut.set_result(int(msg.result))

    def _on_param_value(self, msg: Any) -> None:
        raw = msg.param_id
        name = (raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)).split("\x00", 1)[0]
        self._param_types[name] = int(msg.param_type)
        fut = self._params.pop(name, None)
        if fut is not None and not fut.done():
            fut.set_result(decode_value(float(msg.param_value), int(msg.param_type)))

    # -- sending --------------------------------------------------------------------------------------------

    def _send(self, msg: Any) -> None:
        if not self.fake.endpoint.link_up:
            return
        stamp(msg, self._tx)
        self.fake.deliver(msg, PEER)

    def stream_coroutines(self) -> list[Coroutine[Any, Any, None]]:
        return []  # telemetry arrives synchronously through the fake's endpoint

    async def command_long(self, command: int, *params: float) -> int:
        ident = self.identity
        p = [float(params[i]) if i < len(params) else 0.0 for i in range(7)]
        msg = self._tx.command_long_encode(ident.system_id, ident.component_id, command, 0, *p)
        return await _reply(self._acks, command, lambda: self._send(msg), COMMAND_TIMEOUT_S,
                            f"command {command} failed: TIMEOUT")

    async def _command_ok(self, what: str, command: int, *params: float) -> None:
        result = await self.command_long(command, *params)
        if result != MAV_RESULT_ACCEPTED:
            raise LinkError(f"{what} failed: MAV_RESULT {result}")

    async def request_rates(self, rate_hz: float, esc_rate_hz: float) -> None:
        """As :meth:`companion.service.link.Link.request_rates`: ESC_INFO at its own, lower rate."""
        for msg_id, hz in ((MSG_LOCAL_POSITION_NED, rate_hz), (MSG_ATTITUDE, rate_hz), (MSG_HIGHRES_IMU, rate_hz),
                           (MSG_ACTUATOR_OUTPUT_STATUS, rate_hz), (MSG_ESC_STATUS, esc_rate_hz),
                           (MSG_ESC_INFO, esc_info_rate_hz(esc_rate_hz))):
            await self.command_long(CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def pace_evidence(self, frames: Callable[[], int]) -> None:
        """As :meth:`companion.service.link.Link.pace_evidence`: every sample is handed over as it comes."""

    async def watch_contact(self) -> None:
        """As :meth:`companion.service.link.Link.watch_contact`: HIGHRES_IMU at up to ``CONTACT_IMU_RATE_HZ``."""
        try:
            await self.command_long(CMD_SET_MESSAGE_INTERVAL, MSG_HIGHRES_IMU, 1e6 / CONTACT_IMU_RATE_HZ)
        except LinkError as e:
            log.warning("no IMU stream at %.0f Hz (%s): ground contact from the estimate alone", CONTACT_IMU_RATE_HZ, e)

    async def _param_request(self, name: str, send: Callable[[], None]) -> float:
        return await _reply(self._params, name, send, PARAM_TIMEOUT_S, f"parameter {name}: TIMEOUT")

    async def get_param(self, name: str) -> float:
        ident = self.identity
        return await self._param_request(
            name, lambda: self._send(self._tx.param_request_read_encode(ident.system_id, ident.component_id,
                                                                         name.encode(), -1)))

    async def set_param(self, name: str, value: float) -> None:
        if not math.isfinite(value):
            raise LinkError(f"refusing to set {name} to {value}")
        ident = self.identity
        ptype = ParamType.INT32 if name in INT_PARAMS else ParamType.REAL32
        wire = encode_value(value, ptype)
        echoed = await self._param_request(
            name, lambda: self._send(self._tx.param_set_encode(ident.system_id, ident.component_id, name.encode(),
                                                                wire, int(ptype))))
        if not math.isclose(echoed, value, rel_tol=1e-6, abs_tol=1e-6):
            raise LinkError(f"set {name} failed: the autopilot kept {echoed}")

    async def land(self) -> None:
        await self._command_ok("land", CMD_NAV_LAND)

    async def hold(self) -> None:
        main, sub = FlightMode.HOLD.value
        await self._command_ok("hold", CMD_DO_SET_MODE, CUSTOM_MODE_FLAG | ARMED_FLAG, main, sub)

    async def start_offboard(self) -> None:
        base = CUSTOM_MODE_FLAG | (ARMED_FLAG if self._status.armed else 0)
        result = await self.command_long(CMD_DO_SET_MODE, base, FlightMode.OFFBOARD.value[0])
        if result != MAV_RESULT_ACCEPTED:
            raise LinkError(f"offboard rejected (MAV_RESULT {result})")

    async def send_setpoint(self, sp: AttitudeSetpoint) -> None:
        if not sp.is_finite() or not 0.0 <= sp.thrust <= 1.0:
            raise LinkError(f"refusing to send invalid setpoint {sp}")
        ident = self.identity
        q = euler_to_quat(sp.roll_rad, sp.pitch_rad, sp.yaw_rad)
        torque = sp.yaw_torque
        self._send(self._tx.set_attitude_target_encode(
            int((self._clock() - self._boot) * 1000) & 0xFFFFFFFF, ident.system_id, ident.component_id,
            TYPE_MASK_ATTITUDE if torque is None else TYPE_MASK_ATTITUDE_YAW_TORQUE, list(q),
            0.0, 0.0, 0.0 if torque is None else float(torque), float(sp.thrust),
        ))
        self.setpoints_sent += 1


def inprocess_connector(fake: FakeAutopilot, clock: Callable[[], float]) -> Callable[[TelemetryHub], InProcessLink]:
    """A :data:`~companion.service.link.Connector` for the service: the in-process link to ``fake``."""

    def connect(hub: TelemetryHub) -> InProcessLink:
        return InProcessLink(fake, hub, clock)

    return connect
