"""The fake autopilot's MAVLink front end: commands, modes, parameters and offboard setpoints, as PX4 answers them.

It owns no state of its own beyond the peer it last heard: every request is turned into a call on the
:class:`~companion.sim.autopilot.FakeAutopilot` it serves (commander, parameter store, telemetry), and every
answer goes out through that autopilot's endpoint.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar

from companion.errors import InputError
from companion.sim.commander import ACCEPTED, DENIED, UNSUPPORTED, OffboardSetpoint
from companion.sim.controller import AttitudeTarget, PositionTarget, RateTarget
from companion.sim.dialect import load_dialect
from companion.sim.endpoint import COMPONENT_ID, Address
from companion.sim.modes import FlightMode
from companion.sim.params import ParamType, decode_value, encode_value

if TYPE_CHECKING:
    from companion.sim.autopilot import FakeAutopilot

log = logging.getLogger(__name__)

FORCE_MAGIC = 21196  # param2 of ARM_DISARM: force
Params7 = tuple[float, ...]

FAILURE_UNIT_MOTOR = 101
FAILURE_OK, FAILURE_OFF, FAILURE_SLOW = 0, 1, 5

# SET_ATTITUDE_TARGET type_mask bits
ATT_IGNORE_ROLL_RATE = 0x01
ATT_IGNORE_PITCH_RATE = 0x02
ATT_IGNORE_YAW_RATE = 0x04
ATT_IGNORE_THRUST = 0x40
ATT_IGNORE_ATTITUDE = 0x80
# SET_POSITION_TARGET_LOCAL_NED type_mask bits
POS_IGNORE_POSITION = 0x07
POS_IGNORE_VELOCITY = 0x38
POS_IGNORE_YAW = 0x400
FRAME_LOCAL_NED = 1
FRAME_BODY_NED = 8

PX4_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255  # v1.16.0, FIRMWARE_VERSION_TYPE_OFFICIAL


class Px4Frontend:
    """Answers MAVLink for one fake autopilot."""

    def __init__(self, autopilot: FakeAutopilot) -> None:
        self._ap = autopilot
        self._known_peer: Address | None = None
        m = load_dialect()  # the MAV_CMD numbers of the generated dialect
        self._commands: dict[int, Callable[[Params7], int]] = {
            m.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            m.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            m.MAV_CMD_NAV_LAND: self._mode(FlightMode.LAND),
            m.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._mode(FlightMode.RTL),
            m.MAV_CMD_DO_SET_MODE: lambda p: self._set_mode_request(p[0], p[1], p[2]),
            m.MAV_CMD_DO_FLIGHTTERMINATION: self._terminate,
            m.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            m.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_message_interval,
            m.MAV_CMD_REQUEST_MESSAGE: lambda p: self._request_message(int(p[0]) if math.isfinite(p[0]) else -1),
            m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._capabilities,
            m.MAV_CMD_GET_HOME_POSITION: self._home,
            m.MAV_CMD_INJECT_FAILURE: self._inject_failure,
        }

    def send(self, msg: Any) -> None:
        self._ap.endpoint.send(msg)

    def statustext(self, text: str, severity: int = 4) -> None:
        self.send(self._ap.endpoint.tx.statustext_encode(severity, text.encode()[:50]))

    def on_message(self, msg: Any, addr: Address) -> None:
        """One MAVLink message from the companion (or any peer), answered as PX4 would."""
        t_busy = time.perf_counter()
        try:
            if addr != self._known_peer:
                self._known_peer = addr
                self._ap.send_heartbeat()  # a new peer hears us at once, not at the next 1 Hz beat
            handler = self._HANDLERS.get(msg.get_type())
            if handler is not None:
                handler(self, msg)
        finally:
            self._ap.busy_s += time.perf_counter() - t_busy

    def _for_us(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self._ap.config.system_id) and target_component in (0, COMPONENT_ID)

    def _ack(self, msg: Any, command: int, result: int) -> None:
        self.send(
            self._ap.endpoint.tx.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        )

    def _handle_command_long(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._ack(msg, msg.command, self._command(int(msg.command), p))

    def _handle_command_int(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._ack(msg, msg.command, self._command(int(msg.command), p))

    def _command(self, cmd: int, p: tuple[float, ...]) -> int:
        handler = self._commands.get(cmd)
        if handler is None:
            log.info("unsupported command %d", cmd)
            return UNSUPPORTED
        return handler(p)

    def _arm_disarm(self, p: Params7) -> int:
        if not math.isfinite(p[0]):
            return DENIED
        now, c = self._ap.sim_time_s, self._ap.commander
        if p[0] > 0.5:
            return c.arm(now)
        return c.disarm(now, force=round(p[1]) == FORCE_MAGIC if math.isfinite(p[1]) else False)

    def _takeoff(self, p: Params7) -> int:
        alt = p[6] - self._ap.home.alt_m if math.isfinite(p[6]) else None
        return self._ap.commander.takeoff(self._ap.sim_time_s, alt)

    def _mode(self, mode: FlightMode) -> Callable[[Params7], int]:
        return lambda _p: self._ap.commander.request_mode(mode, self._ap.sim_time_s)

    def _terminate(self, p: Params7) -> int:
        if math.isfinite(p[0]) and p[0] > 0.5:
            self._ap.commander.terminate(self._ap.sim_time_s, "command")
        return ACCEPTED

    def _set_message_interval(self, p: Params7) -> int:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return DENIED
        ok = self._ap.telemetry.set_interval(int(p[0]), p[1], self._ap.sim_time_s)
        return ACCEPTED if ok else UNSUPPORTED

    def _get_message_interval(self, p: Params7) -> int:
        """Like PX4 v1.16 (MavlinkReceiver::get_message_interval): every id is answered, 0 for one not streamed."""
        if not math.isfinite(p[0]):
            return UNSUPPORTED
        interval = self._ap.telemetry.interval_us(int(p[0]))
        self.send(self._ap.endpoint.tx.message_interval_encode(int(p[0]), interval))
        return ACCEPTED

    def _capabilities(self, _p: Params7) -> int:
        self._send_autopilot_version()
        return ACCEPTED

    def _home(self, _p: Params7) -> int:
        self.send(self._ap.telemetry.home_position(self._ap.sim_time_s))
        return ACCEPTED

    def _set_mode_request(self, base: float, main: float, sub: float) -> int:
        if not (math.isfinite(base) and math.isfinite(main)):
            return DENIED
        if int(base) & self._ap.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED == 0:
            return UNSUPPORTED
        mode = FlightMode.from_px4(int(main), int(sub) if math.isfinite(sub) else 0)
        if mode is None:
            self.statustext(f"mode {int(main)}/{int(sub) if math.isfinite(sub) else 0} not supported by the fake")
            return DENIED
        return self._ap.commander.request_mode(mode, self._ap.sim_time_s)

    def _request_message(self, msg_id: int) -> int:
        if msg_id == self._ap.mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send_autopilot_version()
            return ACCEPTED
        msg = self._ap.telemetry.build_id(msg_id, self._ap.snapshot(self._ap.sim_time_s))
        if msg is None:
            return UNSUPPORTED
        self.send(msg)
        return ACCEPTED

    def _send_autopilot_version(self) -> None:
        m = self._ap.mavlink
        caps = (
            m.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | m.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | m.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | m.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
            | m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        self.send(
            self._ap.endpoint.tx.autopilot_version_encode(
                caps, PX4_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011, 0x434F4D50414E494F
            )
        )

    def _inject_failure(self, p: tuple[float, ...]) -> int:
        if not all(math.isfinite(v) for v in p[:3]):
            return DENIED
        if self._ap.params.get_int("SYS_FAILURE_EN") != 1:
            self.statustext("Failure injection disabled (SYS_FAILURE_EN=0)")
            return DENIED
        unit, ftype, instance = int(p[0] + 0.5), int(p[1] + 0.5), int(p[2] + 0.5)
        if unit != FAILURE_UNIT_MOTOR or ftype not in (FAILURE_OK, FAILURE_OFF, FAILURE_SLOW):
            return UNSUPPORTED
        n = self._ap.airframe.n_motors
        if not 0 <= instance <= n:
            return DENIED
        motors = range(n) if instance == 0 else [instance - 1]
        name = {FAILURE_OK: "ok", FAILURE_OFF: "off", FAILURE_SLOW: "slow"}[ftype]
        self._ap.emit(self._ap.sim_time_s, "failure_injected", {"type": name, "instance": instance})
        self._ap.motor_change_source = f"inject_{name}"
        try:
            for i in motors:
                if ftype == FAILURE_OK:
                    e = 1.0
                elif ftype == FAILURE_OFF:
                    e = 0.0
                else:
                    e = self._ap.params.get("SIM_MOT_SLOW_EFF")
                self._ap.esc_online[i] = ftype != FAILURE_OFF
                self._ap.params.set(f"SIM_MOT{i + 1}_EFF", min(max(e, 0.0), 1.0))
        finally:
            self._ap.motor_change_source = "param"
        return ACCEPTED

    def _handle_set_mode(self, msg: Any) -> None:
        if msg.target_system not in (0, self._ap.config.system_id):
            return
        custom = int(msg.custom_mode)
        self._set_mode_request(float(msg.base_mode), float((custom >> 16) & 0xFF), float((custom >> 24) & 0xFF))
        self._ap.send_heartbeat()

    # parameters

    @staticmethod
    def _param_name(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", errors="replace")
        return str(raw).split("\x00", 1)[0].strip()

    def _send_param(self, name: str) -> None:
        spec = self._ap.params.spec(name)
        self.send(
            self._ap.endpoint.tx.param_value_encode(
                name.encode(),
                encode_value(self._ap.params.get(name), spec.type),
                int(spec.type),
                len(self._ap.params),
                self._ap.params.index(name),
            )
        )

    def _handle_param_request_read(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name: str | None
        name = self._param_name(msg.param_id) if msg.param_index < 0 else self._ap.params.name_at(msg.param_index)
        if name is None or name not in self._ap.params:
            self.statustext(f"[pm] unknown param: {name or msg.param_index}")
            return
        self._send_param(name)

    def _handle_param_request_list(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        for name in self._ap.params:
            self._send_param(name)

    def _handle_param_set(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name = self._param_name(msg.param_id)
        if name not in self._ap.params:
            self.statustext(f"[pm] unknown param: {name}")
            return
        spec = self._ap.params.spec(name)
        if int(msg.param_type) != int(spec.type):
            log.warning("PARAM_SET %s with type %d refused: it is %s", name, msg.param_type, ParamType(spec.type).name)
            self.statustext(f"[pm] {name}: wrong type {msg.param_type}")
        else:
            try:
                value = decode_value(float(msg.param_value), int(msg.param_type))
                self._ap.params.set(name, value)
            except InputError as e:
                self.statustext(f"[pm] {name}: {e}")
        self._send_param(name)

    # offboard setpoints

    def _handle_set_attitude_target(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        mask = int(msg.type_mask)
        thrust = float(msg.thrust)
        now = self._ap.sim_time_s
        if not mask & ATT_IGNORE_THRUST and not math.isfinite(thrust):
            return  # PX4 would fly a NaN; the fake drops it (and the offboard timer keeps running)
        prev = self._ap.commander.offboard
        prev_thrust = prev.attitude.thrust if prev is not None and prev.attitude is not None else 0.0
        if mask & ATT_IGNORE_THRUST:
            thrust = prev_thrust
        if not mask & ATT_IGNORE_ATTITUDE:
            q = tuple(float(v) for v in msg.q)
            n = math.sqrt(sum(v * v for v in q))
            if not (math.isfinite(n) and n > 0.5):
                return
            yaw_rate = float(msg.body_yaw_rate) if not mask & ATT_IGNORE_YAW_RATE else math.nan
            if not math.isfinite(yaw_rate):
                yaw_rate = math.nan
            target = AttitudeTarget((q[0] / n, q[1] / n, q[2] / n, q[3] / n), thrust, yaw_rate)
            self._ap.commander.set_offboard(OffboardSetpoint("attitude", now, attitude=target))
            return
        rates = (
            float(msg.body_roll_rate) if not mask & ATT_IGNORE_ROLL_RATE else 0.0,
            float(msg.body_pitch_rate) if not mask & ATT_IGNORE_PITCH_RATE else 0.0,
            float(msg.body_yaw_rate) if not mask & ATT_IGNORE_YAW_RATE else 0.0,
        )
        if all(math.isfinite(r) for r in rates):
            self._ap.commander.set_offboard(OffboardSetpoint("rates", now, rates=RateTarget(rates, thrust)))

    def _handle_set_position_target_local_ned(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        frame = int(msg.coordinate_frame)
        if frame not in (FRAME_LOCAL_NED, FRAME_BODY_NED):
            return
        mask = int(msg.type_mask)
        est = self._ap.ned_state()
        nan3 = (math.nan, math.nan, math.nan)
        pos = nan3 if mask & POS_IGNORE_POSITION else (float(msg.x), float(msg.y), float(msg.z))
        vel = nan3 if mask & POS_IGNORE_VELOCITY else (float(msg.vx), float(msg.vy), float(msg.vz))
        if not all(math.isfinite(v) for v in pos + vel if not math.isnan(v)):
            return
        yaw = est.yaw if mask & POS_IGNORE_YAW or not math.isfinite(msg.yaw) else float(msg.yaw)
        if frame == FRAME_BODY_NED:
            # MAV_FRAME_BODY_NED: x forward, y right of the current heading; positions are offsets
            c, s_ = math.cos(est.yaw), math.sin(est.yaw)
            vel = (c * vel[0] - s_ * vel[1], s_ * vel[0] + c * vel[1], vel[2])
            if not math.isnan(pos[0]):
                pos = (
                    est.pos[0] + c * pos[0] - s_ * pos[1],
                    est.pos[1] + s_ * pos[0] + c * pos[1],
                    est.pos[2] + pos[2],
                )
            if not mask & POS_IGNORE_YAW and math.isfinite(msg.yaw):
                yaw = est.yaw + float(msg.yaw)
        target = PositionTarget(pos, vel, yaw)
        self._ap.commander.set_offboard(OffboardSetpoint("position", self._ap.sim_time_s, position=target))

    # link housekeeping

    def _handle_timesync(self, msg: Any) -> None:
        if msg.tc1 == 0:
            self.send(self._ap.endpoint.tx.timesync_encode(int(self._ap.sim_time_s * 1e9), msg.ts1))

    def _handle_ping(self, msg: Any) -> None:
        if msg.target_system == 0:
            self.send(
                self._ap.endpoint.tx.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())
            )

    _HANDLERS: ClassVar[Mapping[str, Callable[[Px4Frontend, Any], None]]] = MappingProxyType(
        {
            "COMMAND_LONG": _handle_command_long,
            "COMMAND_INT": _handle_command_int,
            "SET_MODE": _handle_set_mode,
            "PARAM_REQUEST_READ": _handle_param_request_read,
            "PARAM_REQUEST_LIST": _handle_param_request_list,
            "PARAM_SET": _handle_param_set,
            "SET_ATTITUDE_TARGET": _handle_set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": _handle_set_position_target_local_ned,
            "TIMESYNC": _handle_timesync,
            "PING": _handle_ping,
        }
    )
