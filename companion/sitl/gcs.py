"""A pymavlink link to PX4 SITL's GCS port: parameters, commands, message rates, and the session recording.

PX4 listens for its GCS link on 18570+N and answers the first peer that talks to it, so the link binds an
ephemeral local UDP port and sends to that one (a heartbeat every second keeps it latched). The target
system id comes from PX4's HEARTBEAT (MAV_SYS_ID, N+1 in SITL by default, anything on a real vehicle).
A receive thread parses every datagram, times it on receipt (wall clock) and appends to the recording.

PX4 encodes parameters bytewise (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): an INT32 travels as its
four bytes in the float field. Every set is read back from PARAM_VALUE.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.errors import LinkError
from companion.frames import euler_from_quat, geodetic_to_local_ned
from companion.sim.dialect import load_dialect
from companion.sitl.recording import (
    AttitudeSample,
    EscSample,
    EstimateSample,
    LandedSample,
    OutputsSample,
    Recording,
    StatusSample,
    TruthSample,
    Vec3,
)

log = logging.getLogger(__name__)

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER
AUTOPILOT_COMPONENT_ID = 1
HEARTBEAT_PERIOD_S = 1.0
RECV_TIMEOUT_S = 0.2
PARAM_TYPE_INT32 = 6
PARAM_TYPE_REAL32 = 9
PARAM_RETRIES = 5
PARAM_REPLY_TIMEOUT_S = 1.0
PARAM_MATCH_REL = 1e-5  # read-back tolerance of a REAL32 (float32 rounding)
COMMAND_RETRIES = 3
COMMAND_ACK_TIMEOUT_S = 1.0
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
ATTITUDE_IGNORE_RATES = 7  # SET_ATTITUDE_TARGET type_mask: roll, pitch and yaw rates ignored
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_FRAME_GLOBAL = 0
MM_PER_M = 1000.0
CM_PER_M = 100.0
E7 = 1e7


@dataclass(frozen=True)
class TruthOrigin:
    """Home latitude/longitude and the ground's AMSL altitude (SIH_LOC_H0): truth is local NED about it."""

    lat_deg: float
    lon_deg: float
    ground_amsl_m: float


def _encode_param(value: float, param_type: int) -> float:
    if param_type == PARAM_TYPE_INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def _decode_param(raw: float, param_type: int) -> float:
    if param_type == PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


def _same_value(a: float, b: float, param_type: int) -> bool:
    if param_type == PARAM_TYPE_INT32:
        return int(a) == int(b)
    return math.isclose(a, b, rel_tol=PARAM_MATCH_REL, abs_tol=1e-9)


class _Writer:
    def __init__(self, sock: socket.socket, address: tuple[str, int]) -> None:
        self._sock = sock
        self._address = address

    def write(self, data: bytes) -> None:
        try:
            self._sock.sendto(data, self._address)
        except OSError as e:  # PX4 not listening (yet, or any more): UDP is lossy anyway
            log.debug("send failed: %s", e)


class GcsLink:
    """The link and its recording; use as a context manager (starts/stops the receive and heartbeat threads)."""

    def __init__(self, port: int, host: str = "127.0.0.1", bind_port: int = 0) -> None:
        """Send to ``host:port`` from ``bind_port`` (0: an ephemeral one; the onboard link's 14540+N to listen
        where PX4 sends it)."""
        self.dialect = load_dialect()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1" if bind_port == 0 else "0.0.0.0", bind_port))
        self._sock.settimeout(RECV_TIMEOUT_S)
        self._tx_lock = threading.Lock()
        self._tx = self.dialect.MAVLink(_Writer(self._sock, (host, port)), srcSystem=GCS_SYSTEM_ID,
                                        srcComponent=GCS_COMPONENT_ID)
        self._rx = self.dialect.MAVLink(None)
        self._rx.robust_parsing = True
        self.recording = Recording()
        self.target_system: int | None = None
        self.origin: TruthOrigin | None = None
        self.home: tuple[float, float, float] | None = None  # lat, lon deg, AMSL m
        self.version: tuple[int, int, int, str] | None = None  # AUTOPILOT_VERSION: major, minor, patch, git hash
        self._cond = threading.Condition()
        self._params: dict[str, tuple[float, int, float]] = {}  # name -> (raw value, type, t_s)
        self._acks: dict[int, tuple[int, float]] = {}  # command -> (result, t_s)
        self._counts: dict[str, int] = {}
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._receive_loop, name="sitl-rx", daemon=True),
                         threading.Thread(target=self._heartbeat_loop, name="sitl-hb", daemon=True)]
        self._handlers: dict[str, Callable[[Any, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "PARAM_VALUE": self._on_param_value,
            "COMMAND_ACK": self._on_command_ack,
            "HIL_STATE_QUATERNION": self._on_truth,
            "LOCAL_POSITION_NED": self._on_local_position,
            "ATTITUDE": self._on_attitude,
            "EXTENDED_SYS_STATE": self._on_extended_sys_state,
            "ACTUATOR_OUTPUT_STATUS": self._on_actuator_outputs,
            "ESC_STATUS": self._on_esc_status,
            "HOME_POSITION": self._on_home,
            "AUTOPILOT_VERSION": self._on_version,
        }

    # ------------------------------------------------------------------------------------------ lifecycle
    def __enter__(self) -> GcsLink:
        for t in self._threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(2.0)
        self._sock.close()

    def _send(self, name: str, *args: Any) -> None:
        with self._tx_lock:
            getattr(self._tx, f"{name}_send")(*args)

    def _heartbeat_loop(self) -> None:
        while not self._stop.is_set():
            self._send("heartbeat", 6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
            self._stop.wait(HEARTBEAT_PERIOD_S)

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            t_s = time.time()
            try:
                messages = self._rx.parse_buffer(data) or []
            except Exception as e:  # a malformed datagram must not end the session
                log.debug("unparsable datagram: %s", e)
                continue
            for msg in messages:
                name = msg.get_type()
                self._counts[name] = self._counts.get(name, 0) + 1
                handler = self._handlers.get(name)
                if handler is not None and msg.get_srcComponent() == AUTOPILOT_COMPONENT_ID:
                    handler(msg, t_s)

    def count(self, name: str) -> int:
        return self._counts.get(name, 0)

    # --------------------------------------------------------------------------------------- handlers
    def _on_heartbeat(self, msg: Any, t_s: float) -> None:
        if msg.autopilot != self.dialect.MAV_AUTOPILOT_PX4:
            return
        with self._cond:
            if self.target_system is None:
                self.target_system = int(msg.get_srcSystem())
                log.info("PX4 is system %d", self.target_system)
            self._cond.notify_all()
        armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        self.recording.status.append(StatusSample(t_s, int(msg.custom_mode), armed))

    def _on_param_value(self, msg: Any, t_s: float) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode()
        with self._cond:
            self._params[name] = (float(msg.param_value), int(msg.param_type), t_s)
            self._cond.notify_all()

    def _on_command_ack(self, msg: Any, t_s: float) -> None:
        with self._cond:
            self._acks[int(msg.command)] = (int(msg.result), t_s)
            self._cond.notify_all()

    def _on_home(self, msg: Any, t_s: float) -> None:
        with self._cond:
            self.home = (msg.latitude / E7, msg.longitude / E7, msg.altitude / MM_PER_M)
            self._cond.notify_all()

    def _on_version(self, msg: Any, t_s: float) -> None:
        v = int(msg.flight_sw_version)
        git = bytes(msg.flight_custom_version)[::-1].hex()  # PX4 packs the git hash little-endian
        with self._cond:
            self.version = ((v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF, git)
            self._cond.notify_all()

    def _on_truth(self, msg: Any, t_s: float) -> None:
        origin = self.origin
        if origin is None:
            return
        ne = geodetic_to_local_ned(msg.lat / E7, msg.lon / E7, origin.lat_deg, origin.lon_deg)
        down_m = origin.ground_amsl_m - msg.alt / MM_PER_M
        euler = euler_from_quat(msg.attitude_quaternion)
        self.recording.truth.append(TruthSample(
            t_s,
            (float(ne[0]), float(ne[1]), down_m),
            (msg.vx / CM_PER_M, msg.vy / CM_PER_M, msg.vz / CM_PER_M),
            _vec3(euler),
            (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)),
        ))

    def _on_local_position(self, msg: Any, t_s: float) -> None:
        self.recording.estimate.append(EstimateSample(t_s, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)))

    def _on_attitude(self, msg: Any, t_s: float) -> None:
        self.recording.attitude.append(AttitudeSample(
            t_s, (msg.roll, msg.pitch, msg.yaw), (msg.rollspeed, msg.pitchspeed, msg.yawspeed)))

    def _on_extended_sys_state(self, msg: Any, t_s: float) -> None:
        self.recording.landed.append(LandedSample(t_s, int(msg.landed_state)))

    def _on_actuator_outputs(self, msg: Any, t_s: float) -> None:
        a = msg.actuator
        self.recording.outputs.append(OutputsSample(t_s, (a[0], a[1], a[2], a[3])))

    def _on_esc_status(self, msg: Any, t_s: float) -> None:
        if msg.index != 0:
            return
        r = msg.rpm
        self.recording.esc.append(EscSample(t_s, (float(r[0]), float(r[1]), float(r[2]), float(r[3]))))

    # ---------------------------------------------------------------------------------------- requests
    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Block until ``predicate()`` holds (checked on every received message and every 0.2 s)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise LinkError(f"timed out after {timeout_s:.0f} s waiting for {what}")
                self._cond.wait(min(left, RECV_TIMEOUT_S))

    def connect(self, timeout_s: float) -> int:
        """Wait for PX4's heartbeat; return its system id."""
        self.wait_for(lambda: self.target_system is not None, timeout_s, "a PX4 HEARTBEAT")
        assert self.target_system is not None
        return self.target_system

    @property
    def sysid(self) -> int:
        if self.target_system is None:
            raise LinkError("not connected: no PX4 heartbeat yet")
        return self.target_system

    def _request_param(self, name: str) -> tuple[float, int] | None:
        with self._cond:
            self._params.pop(name, None)
        self._send("param_request_read", self.sysid, AUTOPILOT_COMPONENT_ID, name.encode(), -1)
        try:
            self.wait_for(lambda: name in self._params, PARAM_REPLY_TIMEOUT_S, f"parameter {name}")
        except LinkError:
            return None
        raw, ptype, _ = self._params[name]
        return _decode_param(raw, ptype), ptype

    def param_info(self, name: str) -> tuple[float, int] | None:
        """(value, MAV_PARAM_TYPE) of a parameter, or None if PX4 does not have it (no reply after retries)."""
        for _ in range(PARAM_RETRIES):
            got = self._request_param(name)
            if got is not None:
                return got
        return None

    def get_param(self, name: str) -> float:
        got = self.param_info(name)
        if got is None:
            raise LinkError(f"PX4 has no parameter {name} (no PARAM_VALUE after {PARAM_RETRIES} requests)")
        return got[0]

    def set_param(self, name: str, value: float) -> float:
        """PARAM_SET with PX4's type for the parameter, confirmed by the PARAM_VALUE read back."""
        info = self.param_info(name)
        if info is None:
            raise LinkError(f"PX4 has no parameter {name}")
        ptype = info[1]
        for _ in range(PARAM_RETRIES):
            with self._cond:
                self._params.pop(name, None)
            self._send("param_set", self.sysid, AUTOPILOT_COMPONENT_ID, name.encode(), _encode_param(value, ptype),
                       ptype)
            try:
                self.wait_for(lambda: name in self._params, PARAM_REPLY_TIMEOUT_S, f"{name} read-back")
            except LinkError:
                continue
            raw, rtype, _ = self._params[name]
            got = _decode_param(raw, rtype)
            if _same_value(got, value, ptype):
                log.debug("set %s = %g", name, got)
                return got
            log.warning("%s read back %g after setting %g; retrying", name, got, value)
        raise LinkError(f"could not set {name} to {value} (read-back did not match)")

    def set_params(self, params: dict[str, float]) -> None:
        for name, value in params.items():
            self.set_param(name, value)

    def command(self, command: int, *params: float, timeout_s: float = COMMAND_ACK_TIMEOUT_S) -> int:
        """COMMAND_LONG (7 params, missing ones 0); return the final MAV_RESULT (LinkError without an ACK)."""
        p = [*params, *([0.0] * (7 - len(params)))]
        for attempt in range(COMMAND_RETRIES):
            with self._cond:
                self._acks.pop(command, None)
            self._send("command_long", self.sysid, AUTOPILOT_COMPONENT_ID, command, attempt, *p)
            try:
                self.wait_for(lambda: self._acks.get(command, (MAV_RESULT_IN_PROGRESS,))[0] != MAV_RESULT_IN_PROGRESS,
                              timeout_s, f"COMMAND_ACK {command}")
            except LinkError:
                continue
            return self._acks[command][0]
        raise LinkError(f"no COMMAND_ACK for command {command} after {COMMAND_RETRIES} tries")

    def command_ok(self, command: int, *params: float) -> None:
        result = self.command(command, *params)
        if result != MAV_RESULT_ACCEPTED:
            raise LinkError(f"command {command} rejected by PX4 (MAV_RESULT {result})")

    def command_int(self, command: int, frame: int, params: tuple[float, float, float, float],
                    lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """COMMAND_INT with a global position; LinkError unless accepted."""
        for _ in range(COMMAND_RETRIES):
            with self._cond:
                self._acks.pop(command, None)
            self._send("command_int", self.sysid, AUTOPILOT_COMPONENT_ID, frame, command, 0, 0, *params,
                       round(lat_deg * E7), round(lon_deg * E7), alt_m)
            try:
                self.wait_for(lambda: command in self._acks, COMMAND_ACK_TIMEOUT_S, f"COMMAND_ACK {command}")
            except LinkError:
                continue
            result = self._acks[command][0]
            if result != MAV_RESULT_ACCEPTED:
                raise LinkError(f"command {command} rejected by PX4 (MAV_RESULT {result})")
            return
        raise LinkError(f"no COMMAND_ACK for command {command} after {COMMAND_RETRIES} tries")

    def send_attitude_target(self, q_wxyz: tuple[float, float, float, float], thrust: float) -> None:
        """SET_ATTITUDE_TARGET with body rates ignored (type_mask 7) and normalized collective thrust."""
        boot_ms = int(time.monotonic() * 1e3) & 0xFFFFFFFF
        self._send("set_attitude_target", boot_ms, self.sysid, AUTOPILOT_COMPONENT_ID, ATTITUDE_IGNORE_RATES,
                   list(q_wxyz), 0.0, 0.0, 0.0, thrust)

    def set_message_rate(self, message_id: int, rate_hz: float) -> None:
        self.command_ok(MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 1e6 / rate_hz)

    def request_message(self, message_id: int) -> None:
        self.command_ok(MAV_CMD_REQUEST_MESSAGE, message_id)

    def ack_time(self, command: int) -> float | None:
        with self._cond:
            got = self._acks.get(command)
        return None if got is None else got[1]


def _vec3(a: np.ndarray[Any, Any]) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))
