"""The MAVLink link to PX4 through MAVSDK 4.x: the only module of the project that imports ``mavsdk``.

Decisions (MAVSDK 4.1 facts in ``docs/px4.md``):
- The autopilot's system and component id come from discovery; every raw message and command targets them,
  and raw telemetry from any other sender is ignored. MAVSDK reports a raw send to a wrong or vanished target
  only in its log ("Sending message failed"), so those log lines count as failed sends.
- One plugin object per system, kept for the link's lifetime; one subscription per stream, published to a
  latest-value :class:`~companion.service.hub.Topic` (stale samples are dropped, never queued).
- Telemetry reaches the event loop in batches (:class:`_Batches`), not one loop wakeup per sample: MAVSDK's
  callback thread turns each sample into its value and queues it, and only some streams wake the loop: while
  monitoring the detector's evidence (ESC_STATUS; actuator outputs when no ESC telemetry comes) and a change of
  the flight status, so the loop wakes once per ESC frame -- or per two or three while the detector cannot trip
  within that many (:meth:`MavsdkLink.pace_evidence`) -- and takes the other streams' samples with it (one
  callback per batch); while flying the tracker's input (position and velocity, 50 Hz) and a change of the flight
  status, the others (attitude, ESC, actuator outputs, the 250 Hz accelerometer) going with the next of those.
  The asyncio wrappers' per-sample ``call_soon_threadsafe`` + queue + async generator cost more than the sample.
- Rates follow the state: until the first setpoint, position/velocity and attitude come at
  ``MONITOR_STATE_RATE_HZ`` (monitoring needs only ESC telemetry and actuator outputs at full rate); the first
  setpoint raises them (and the IMU) to the rate the service asked for, and :meth:`MavsdkLink.watch_contact`
  (the touchdown near) the IMU to ``CONTACT_IMU_RATE_HZ`` for the contact detector's touch cue.
- Setpoints go out as raw SET_ATTITUDE_TARGET through MavlinkDirect, and OFFBOARD is entered with a raw
  DO_SET_MODE, instead of ``Offboard.set_attitude``/``start``: the plugin ignores body rates (the yaw-torque
  lever needs ``body_yaw_rate``) and re-sends its last setpoint at 20 Hz forever, even when this process is
  stuck -- with raw setpoints a stall stops the stream and PX4's own offboard-loss failsafe takes over.
- Blocking MAVSDK calls run in the loop's default executor; commands are limited to two in flight so a
  silent vehicle can never take every worker thread away from the setpoint stream. The setpoint itself is sent
  on the loop: MavlinkDirect's ``send_message`` waits for nothing (it builds the message and hands one datagram
  to the connection), and the executor's thread hop and the wakeup back cost more than the send, 50 times a
  second. (On a serial link whose output buffer is full the write would hold the loop: PX4's offboard-loss
  failsafe then takes over, as for any stall of this process.)
- Every MAVSDK error is turned into :class:`~companion.errors.LinkError` here.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Coroutine, Iterable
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
from companion.service.hub import TelemetryHub, Topic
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

log = logging.getLogger(__name__)

COMPANION_SYSTEM_ID = 1  # what Configuration(COMPANION_COMPUTER) uses ...
COMPANION_COMPONENT_ID = 195  # ... with MAV_COMP_ID_ONBOARD_COMPUTER
AUTOPILOT_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
SEND_FAILED_LOG = "Sending message failed"
PX4_OFFBOARD_MAIN_MODE = 6
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_GET_MESSAGE_INTERVAL = 510
ESC_INFO_ID = 290
ESC_STATUS_ID = 291
# SET_ATTITUDE_TARGET type_mask: ignore body roll/pitch rates (bits 0, 1); bit 2 ignores the yaw rate.
TYPE_MASK_ATTITUDE = 0b0000_0111
TYPE_MASK_ATTITUDE_YAW_TORQUE = 0b0000_0011
# Streams of PX4 v1.16's onboard MAVLink mode (mavlink_main.cpp, MAVLINK_MODE_ONBOARD) that neither the service
# nor the MAVSDK parts it uses read. MAVSDK's receive thread wakes and parses for every datagram (PX4 sends one per
# message: ~440 a second on SIH hovering, half of them these), so a link that nobody else uses turns them off
# (``exclusive``) and, when it closes, back to the interval the autopilot reported for them (MESSAGE_INTERVAL); a
# stream the autopilot does not send (no data: a rangefinder, a gimbal, RC) is left alone. Kept on: HEARTBEAT,
# SYS_STATUS, EXTENDED_SYS_STATE, HOME_POSITION, TIMESYNC, SYSTEM_TIME, PING, the events and mode protocols
# (CURRENT_EVENT_SEQUENCE, CURRENT_MODE, AVAILABLE_MODES), MISSION_CURRENT, BATTERY_STATUS and what is read.
UNREAD_STREAMS = {
    "ATTITUDE_QUATERNION": 31, "GLOBAL_POSITION_INT": 33, "GPS_RAW_INT": 24, "VFR_HUD": 74, "ODOMETRY": 331,
    "ALTITUDE": 141, "DISTANCE_SENSOR": 132, "ATTITUDE_TARGET": 83, "POSITION_TARGET_LOCAL_NED": 85,
    "POSITION_TARGET_GLOBAL_INT": 87, "SERVO_OUTPUT_RAW": 36, "RC_CHANNELS": 65, "NAV_CONTROLLER_OUTPUT": 62,
    "WIND_COV": 231, "OPTICAL_FLOW_RAD": 106, "MOUNT_ORIENTATION": 265, "OBSTACLE_DISTANCE": 330,
    "ESTIMATOR_STATUS": 230, "SCALED_PRESSURE": 29, "VIBRATION": 241, "GPS_STATUS": 25, "GPS2_RAW": 124,
    "EFI_STATUS": 225, "RAW_RPM": 339, "GIMBAL_DEVICE_ATTITUDE_STATUS": 285, "GIMBAL_DEVICE_SET_ATTITUDE": 284,
    "GIMBAL_MANAGER_STATUS": 281, "ORBIT_EXECUTION_STATUS": 360, "TIME_ESTIMATE_TO_TARGET": 380,
    "OPEN_DRONE_ID_LOCATION": 12901, "OPEN_DRONE_ID_SYSTEM": 12904, "HYGROMETER_SENSOR": 12920,
    "LINK_NODE_STATUS": 8, "DEBUG": 254, "DEBUG_VECT": 250, "DEBUG_FLOAT_ARRAY": 350, "NAMED_VALUE_FLOAT": 251,
}
INTERVAL_OFF_US = -1.0  # SET_MESSAGE_INTERVAL: stop the stream
# SET_MESSAGE_INTERVAL 0 is "the default rate", which PX4 (v1.16 configure_stream) turns into *unlimited*; so it
# is only used for a stream PX4 reported as unlimited (MESSAGE_INTERVAL -1 on PX4; 0 there means not sent)
INTERVAL_DEFAULT_US = 0.0
PX4_INTERVAL_UNLIMITED_US = -1
PX4_INTERVAL_NOT_SENT_US = 0
RESTORE_TIMEOUT_S = 2.0  # closing: how long the streams' restore may take before the link goes anyway
INTERVAL_QUERY_TIMEOUT_S = 1.0  # MESSAGE_INTERVAL replies: a stream without one in time is left alone
MONITOR_STATE_RATE_HZ = 10.0  # position/velocity and attitude before the first setpoint (sink cue: 0.3 s window)
# Samples that do not wake the event loop ride with the next waking one (within 20-60 ms: ESC frames while
# monitoring, one to three at a time; position and velocity while flying, at 50 Hz), or wake it themselves when
# this many have queued up (those stopped): more than three ESC intervals bring while monitoring (about 10)
LAZY_BACKLOG = 16
# While setpoints stream a batch is delivered in slices of about this much handler time, one per loop iteration: a
# setpoint tick that falls due waits for one slice at most (one iteration per sample cost ~450 iterations a second)
FLYING_SLICE_S = 0.0005
# While monitoring the loop wakes on ESC frames; actuator outputs wake it themselves when no ESC_STATUS came this long
ESC_SILENT_S = 0.2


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


Deliver = Callable[[Any], object]
Wakes = Callable[[Any], bool]  # whether a stream's sample (its value) wakes the event loop now (MAVSDK's thread)
Stamp = Callable[[Any, float], object]  # takes a sample's value and its arrival time (the link's clock)


class _Batches:
    """Samples from MAVSDK's callback thread, handed to the event loop in batches.

    :meth:`push` (any thread) queues ``(deliver, value)``. A *waking* sample wakes the loop
    (``call_soon_threadsafe``) unless a drain is already pending; a *lazy* one only queues, and goes with the next
    waking sample (or wakes the loop once ``LAZY_BACKLOG`` samples are queued). Which streams wake is the link's
    choice (``MavsdkLink._deliver``): while monitoring only the detector's evidence does, so the loop wakes
    about once per ESC frame with the other streams' samples of that interval in the same batch; nothing is
    delayed behind a timer. An *evidence* sample (an ESC frame) wakes only once :attr:`evidence_batch` of them are
    queued: the service asks for more than one only while its detector cannot trip within that many samples
    (:meth:`MavsdkLink.pace_evidence`, asked after every batch), so a detection is never delayed by it. A drain
    delivers its whole batch in one callback (readers that need every sample subscribe to the hub and run inside
    each publish; the others want the latest value); samples that came meanwhile go in another drain if one of
    them wakes, else they wait. With :attr:`one_at_a_time` (while setpoints stream) a batch is delivered in
    slices of ``FLYING_SLICE_S`` of handler time, one per loop iteration, so a setpoint timer that falls due waits
    for one slice, never a whole batch. The lock covers only the queue-and-arm decision, so there is one drain chain.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self.one_at_a_time = False  # flying: a slice of the batch per loop iteration
        self._lock = threading.Lock()
        self._pending: deque[tuple[Deliver, Any]] = deque()
        self._armed = False
        self._due = False  # a waking sample (or a backlog) is queued for the next drain
        self._closed = False
        self.evidence_batch = 1  # evidence samples per wakeup (set on the loop, after each batch)
        self.after_batch: Callable[[], int] | None = None  # the next evidence_batch, asked on the loop
        self._evidence_held = 0  # evidence samples queued since the last drain
        self.delivered = 0
        self.batches = 0  # loop wakeups that delivered samples

    def push(self, deliver: Deliver, value: Any, wake: bool = True, evidence: bool = False) -> None:
        """Queue a sample; ``wake`` False: deliver it with the next sample that wakes the loop (or once
        ``LAZY_BACKLOG`` samples are queued); ``evidence``: it wakes only with ``evidence_batch`` queued."""
        with self._lock:
            if self._closed:
                return
            self._pending.append((deliver, value))
            if evidence and wake:
                self._evidence_held += 1
                wake = self._evidence_held >= self.evidence_batch
            self._due = self._due or wake or len(self._pending) >= LAZY_BACKLOG
            if self._armed or not self._due:
                return
            self._armed = True
        with contextlib.suppress(RuntimeError):  # a closed loop: the link is going away
            self._loop.call_soon_threadsafe(self._drain)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._pending.clear()

    def _drain(self) -> None:
        """A wakeup: deliver what is queued."""
        if self._closed:
            return
        self.batches += 1
        self._next()

    def _next(self) -> None:
        """Deliver the batch (a slice of it with :attr:`one_at_a_time`), then go on or disarm."""
        if self._closed:
            return
        pending = self._pending
        sliced = self.one_at_a_time
        with self._lock:
            self._due = False  # what pushes now queue needs a waking sample of its own to be delivered
            count = len(pending)
            if not sliced:
                self._evidence_held = 0
        slice_end = time.perf_counter() + FLYING_SLICE_S if sliced else math.inf  # monitoring: the whole batch
        for _ in range(count):
            deliver, value = pending.popleft()
            self.delivered += 1
            try:
                deliver(value)
            except (AttributeError, TypeError, ValueError) as e:  # a malformed sample must not stop the stream
                log.debug("dropped malformed telemetry sample: %s", e)
            if sliced and time.perf_counter() >= slice_end:
                break
        after = None if self.one_at_a_time else self.after_batch
        try:
            pace = self.evidence_batch if after is None else after()
        except Exception:  # a bug behind the pace must not leave the drain chain armed forever
            log.exception("evidence pace failed: every ESC frame wakes the loop from now on")
            self.after_batch, pace = None, 1
        with self._lock:
            if after is not None:
                self.evidence_batch = pace
                if 0 < pace <= self._evidence_held:  # fewer now than came meanwhile: they go at once
                    self._due = True
            if pending and (self._due or self.one_at_a_time):
                self._loop.call_soon(self._next)
            else:
                self._armed = False


class _KeepThreadState:
    """Keeps a Python thread state on each MAVSDK thread that calls into Python.

    ctypes runs a callback on a foreign thread inside ``PyGILState_Ensure``/``Release``; with no thread state of
    its own, the thread gets a new one (and a fresh interpreter stack chunk, mmap'd) for every call and loses it
    at the end. One extra ``PyGILState_Ensure`` on the thread's first callback keeps it for the thread's life
    (one thread state per MAVSDK callback thread, freed with the interpreter).
    """

    def __init__(self) -> None:
        self._local = threading.local()

    def __call__(self) -> None:
        if not getattr(self._local, "kept", False):
            ctypes.pythonapi.PyGILState_Ensure()
            self._local.kept = True


def _sync_plugin(plugin: object) -> Any:
    """The callback-based plugin inside a ``mavsdk.asyncio`` wrapper (one C++ plugin per system, not two)."""
    inner = getattr(plugin, "_plugin", None)
    if inner is None:
        raise LinkError(f"unsupported mavsdk version: {type(plugin).__name__} has no callback plugin")
    return inner


def _kinematics(pv: Any) -> Kinematics:
    p, v = pv.position, pv.velocity
    return Kinematics((p.north_m, p.east_m, p.down_m), (v.north_m_s, v.east_m_s, v.down_m_s))


def _attitude(e: Any) -> AttitudeState:
    return AttitudeState((math.radians(e.roll_deg), math.radians(e.pitch_deg), math.radians(e.yaw_deg)))


def _imu(imu: Any) -> Imu:
    a = imu.acceleration_frd
    return Imu((float(a.forward_m_s2), float(a.right_m_s2), float(a.down_m_s2)))


def _actuators(status: Any) -> ActuatorOutputs:
    return ActuatorOutputs(int(status.active), tuple(map(float, status.actuator)))


def _home(home: Any) -> HomePosition:
    return HomePosition(float(home.latitude_deg), float(home.longitude_deg), float(home.absolute_altitude_m))


def _name(enum_value: Any) -> str:
    return str(getattr(enum_value, "name", enum_value))


def _on_change() -> Wakes:
    """A flight-status stream wakes the loop when its value changes: MAVSDK repeats the unchanged value with
    every HEARTBEAT or EXTENDED_SYS_STATE, and those repeats ride with the next waking sample."""
    last: list[object] = [object()]

    def wakes(value: Any) -> bool:
        if value == last[0]:
            return False
        last[0] = value
        return True

    return wakes


class MavsdkLink:
    """Connection, telemetry subscriptions, parameters, commands and setpoints for one autopilot."""

    def __init__(
        self, url: str, hub: TelemetryHub, timeout_s: float = 10.0, clock: Callable[[], float] = time.monotonic,
        exclusive: bool = False,
    ) -> None:
        """``exclusive``: nobody else (no GCS through a router) reads this MAVLink instance, so the streams the
        service does not read (:data:`UNREAD_STREAMS`) are turned off while the link is open."""
        self.url = url
        self._exclusive = exclusive
        self._quieted: dict[int, float] = {}  # streams turned off -> the interval to restore on close
        self.hub = hub
        self._timeout_s = timeout_s
        self._clock = clock
        self._mavsdk: Mavsdk | None = None
        self._commands = asyncio.Semaphore(2)
        self._status = FlightStatus(armed=False, in_air=False, landed_state="UNKNOWN", flight_mode="UNKNOWN")
        self._boot = clock()
        self._logs = _MavsdkLogs()
        self._failures_seen = 0
        self._keep_thread_state = _KeepThreadState()
        self.batches: _Batches | None = None
        self._esc_arrival_s = -math.inf  # the last ESC_STATUS (MAVSDK's thread writes, the actuator callback reads)
        self._rates: tuple[float, float] | None = None  # (rate_hz, esc_rate_hz) the service asked for
        self._raise_rates: asyncio.Task[None] | None = None
        self._contact_rate = False  # watch_contact asked: the IMU at the contact cue's rate
        self._pace: Callable[[], int] | None = None  # pace_evidence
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
        self._send_sync = _sync_plugin(self._direct).send_message  # on the loop: see the module doc
        components = await system.component_ids()
        component = AUTOPILOT_COMPONENT_ID if AUTOPILOT_COMPONENT_ID in components or not components else components[0]
        self.identity = AutopilotIdentity(int(await system.get_system_id()), int(component))
        log.info("connected on %s: autopilot system %d component %d", self.url, self.identity.system_id,
                 self.identity.component_id)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        if self._raise_rates is not None and not self._raise_rates.done():
            self._raise_rates.cancel()
        if self._quieted:
            quieted, self._quieted = self._quieted, {}
            try:
                async with asyncio.timeout(RESTORE_TIMEOUT_S):
                    for msg_id, interval_us in quieted.items():
                        await self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
            except (LinkError, TimeoutError) as e:  # a vanished vehicle: its next boot restores them anyway
                log.warning("could not restore the unread streams: %s", e)
        if self._mavsdk is not None:
            m, self._mavsdk = self._mavsdk, None
            await m.__aexit__(None, None, None)

    # ----------------------------------------------------------------------------------------- streams
    def stream_coroutines(self) -> list[Coroutine[Any, Any, None]]:
        """The telemetry subscriptions, alive while the coroutine runs (the service runs it in its TaskGroup)."""
        return [self._deliver()]

    async def _deliver(self) -> None:
        batches = _Batches(asyncio.get_running_loop())
        batches.after_batch = self._pace
        self.batches = batches
        hub = self.hub
        tel, direct = _sync_plugin(self._telemetry), _sync_plugin(self._direct)
        # what the stage acts on wakes the loop: the detector's evidence while monitoring, the tracker's input
        # (position and velocity) while flying, and the flight status always; the rest goes with it
        always, never = (lambda _: True), (lambda _: False)
        flying, monitoring = (lambda _: batches.one_at_a_time), (lambda _: not batches.one_at_a_time)
        streams: list[tuple[Any, str, Callable[[Any], Any], Stamp, Wakes]] = [
            # (plugin, stream, value from the MAVSDK sample [MAVSDK thread], what takes it and its arrival [loop],
            # whether a sample wakes the loop [MAVSDK thread])
            (tel, "position_velocity_ned", _kinematics, hub.kinematics.publish, flying),
            (tel, "attitude_euler", _attitude, hub.attitude.publish, never),
            (tel, "actuator_output_status", _actuators, hub.actuators.publish, self._actuators_wake),
            (tel, "home", _home, hub.home.publish, always),
            (tel, "imu", _imu, hub.imu.publish, never),
            (tel, "armed", bool, lambda v, t: self._publish_status(t, armed=v), _on_change()),
            (tel, "in_air", bool, lambda v, t: self._publish_status(t, in_air=v), _on_change()),
            (tel, "landed_state", _name, lambda v, t: self._publish_status(t, landed_state=v), _on_change()),
            (tel, "flight_mode", _name, lambda v, t: self._publish_status(t, flight_mode=v), _on_change()),
        ]
        handles: list[tuple[Any, str, Any]] = []
        try:
            for plugin, stream, convert, deliver, wakes in streams:
                handle = getattr(plugin, f"subscribe_{stream}")(self._callback(convert, deliver, wakes))
                handles.append((plugin, stream, handle))
            for name, topic, wakes in (("ESC_STATUS", hub.esc_status, monitoring), ("ESC_INFO", hub.esc_info, never)):
                handles.append((direct, "message", direct.subscribe_message(name, self._raw_callback(topic, wakes))))
            await asyncio.Event().wait()  # until cancelled
        except MavsdkError as e:  # a broken stream shows up as stale telemetry, which the service acts on
            log.error("telemetry subscription failed: %s", e)
        finally:
            batches.close()
            for plugin, stream, handle in handles:
                getattr(plugin, f"unsubscribe_{stream}")(handle)

    def pace_evidence(self, frames: Callable[[], int]) -> None:
        """While monitoring, wake the loop once ``frames()`` ESC frames are queued (asked after every batch)."""
        self._pace = frames
        if self.batches is not None:
            self.batches.after_batch = frames

    def _actuators_wake(self, _value: Any) -> bool:
        """Actuator outputs wake the loop while monitoring without ESC telemetry (then they are the detector's
        only evidence); beside ESC frames, and while flying, they go with the next waking sample."""
        flying = self.batches is not None and self.batches.one_at_a_time
        return not flying and self._clock() - self._esc_arrival_s > ESC_SILENT_S

    def _callback(self, convert: Callable[[Any], Any], take: Stamp, wakes: Wakes) -> Callable[[Any, Any], None]:
        """A MAVSDK-thread callback: the sample's value and its arrival time, queued for the loop (the detector's
        lag model and the touch cue need when a sample arrived, not when its batch was drained)."""
        keep, batches, clock = self._keep_thread_state, self.batches, self._clock
        assert batches is not None

        def deliver(stamped: tuple[Any, float]) -> object:
            return take(*stamped)

        def callback(sample: Any, _user_data: Any) -> None:
            keep()
            try:
                value = convert(sample)
            except (AttributeError, TypeError, ValueError) as e:  # a malformed sample must not end the stream
                log.debug("dropped malformed telemetry sample: %s", e)
                return
            batches.push(deliver, (value, clock()), wakes(value))

        return callback

    def _from_autopilot(self, msg: Any) -> bool:
        """A MavlinkDirect message sent by the discovered autopilot (anyone else's is ignored)."""
        ident = self.identity
        return bool(msg.system_id == ident.system_id and msg.component_id == ident.component_id)

    def _raw_callback(self, topic: Topic[RawMessage], wakes: Wakes) -> Callable[[Any, Any], None]:
        """ESC frames as MavlinkDirect JSON, from the autopilot only; parsed once, by the detector's adapters."""
        keep, batches, clock = self._keep_thread_state, self.batches, self._clock
        assert batches is not None
        publish = topic.publish
        is_status = topic is self.hub.esc_status

        def deliver(stamped: tuple[RawMessage, float]) -> object:
            return publish(*stamped)

        def callback(msg: Any, _user_data: Any) -> None:
            keep()
            if self._from_autopilot(msg):
                now = clock()
                if is_status:
                    self._esc_arrival_s = now
                batches.push(deliver, (RawMessage(msg.fields_json), now), wakes(msg), evidence=is_status)

        return callback

    def _publish_status(self, t_s: float, **change: Any) -> None:
        self._status = FlightStatus(**{**self._status.__dict__, **change})
        self.hub.status.publish(self._status, t_s)

    # ----------------------------------------------------------------------------------------- commands
    async def _guard(self, what: str, call: Coroutine[Any, Any, Any]) -> Any:
        async with self._commands:
            try:
                return await call
            except MavsdkError as e:
                raise LinkError(f"{what} failed: {getattr(e, 'result', e)!s}") from None

    async def request_rates(self, rate_hz: float, esc_rate_hz: float) -> None:
        """Ask for the streams the stages need (SET_MESSAGE_INTERVAL).

        ESC_STATUS and actuator outputs (the detector's evidence) come at full rate from now on, ESC_INFO at
        :func:`~companion.service.link.esc_info_rate_hz`; position, velocity and attitude at
        ``MONITOR_STATE_RATE_HZ`` until OFFBOARD is entered, then at ``rate_hz``.
        """
        self._rates = (rate_hz, esc_rate_hz)
        await self._set_state_rates(rate_hz, flying=self._raise_rates is not None)
        await self._guard("set_rate_actuator_output_status", self._telemetry.set_rate_actuator_output_status(rate_hz))
        await self._set_intervals((ESC_STATUS_ID,), 1e6 / esc_rate_hz)
        await self._set_intervals((ESC_INFO_ID,), 1e6 / esc_info_rate_hz(esc_rate_hz))
        if self._exclusive and not self._quieted:
            await self._quiet_unread_streams()

    async def _quiet_unread_streams(self) -> None:
        """Turn off the unread streams the autopilot sends, remembering each one's interval for :meth:`close`."""
        names = {msg_id: name for name, msg_id in UNREAD_STREAMS.items()}
        for msg_id, interval_us in (await self._intervals_us(names)).items():
            if interval_us == PX4_INTERVAL_NOT_SENT_US:
                continue
            await self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, INTERVAL_OFF_US)
            self._quieted[msg_id] = INTERVAL_DEFAULT_US if interval_us == PX4_INTERVAL_UNLIMITED_US else interval_us
        log.info("exclusive link: %s off", ", ".join(names[i] for i in self._quieted) or "nothing")

    async def _intervals_us(self, msg_ids: Iterable[int]) -> dict[int, int]:
        """The autopilot's interval for each stream (GET_MESSAGE_INTERVAL, answered by MESSAGE_INTERVAL); a stream
        without an answer within ``INTERVAL_QUERY_TIMEOUT_S`` is missing from the result."""
        loop = asyncio.get_running_loop()
        wanted = set(msg_ids)
        got: dict[int, int] = {}
        complete = asyncio.Event()

        def take(msg_id: int, interval_us: int) -> None:  # on the loop
            if msg_id in wanted:
                got[msg_id] = interval_us
                if wanted <= got.keys():
                    complete.set()

        def callback(msg: Any, _user_data: Any) -> None:  # a MAVSDK thread
            self._keep_thread_state()
            if not self._from_autopilot(msg):
                return
            try:
                fields = json.loads(msg.fields_json)
                reply = (int(fields["message_id"]), int(fields["interval_us"]))
            except (KeyError, ValueError, TypeError):
                return
            with contextlib.suppress(RuntimeError):  # a closed loop: the link is going away
                loop.call_soon_threadsafe(take, *reply)

        direct = _sync_plugin(self._direct)
        handle = direct.subscribe_message("MESSAGE_INTERVAL", callback)
        try:
            for msg_id in wanted:
                await self.command_long(MAV_CMD_GET_MESSAGE_INTERVAL, msg_id)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(INTERVAL_QUERY_TIMEOUT_S):
                    await complete.wait()
        finally:
            direct.unsubscribe_message(handle)
        return got

    async def _set_intervals(self, msg_ids: Iterable[int], interval_us: float) -> None:
        for msg_id in msg_ids:
            await self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)

    async def _set_state_rates(self, rate_hz: float, flying: bool) -> None:
        """Flying: state and IMU at ``rate_hz`` (the IMU faster once :meth:`watch_contact` asked); else both at
        the monitoring rate."""
        if not flying:
            rate_hz = min(rate_hz, MONITOR_STATE_RATE_HZ)
        await self._guard("set_rate_position_velocity_ned", self._telemetry.set_rate_position_velocity_ned(rate_hz))
        await self._guard("set_rate_attitude_euler", self._telemetry.set_rate_attitude_euler(rate_hz))
        await self._imu_rate(max(rate_hz, CONTACT_IMU_RATE_HZ) if self._contact_rate else rate_hz)
        log.debug("position/velocity and attitude at %.0f Hz", rate_hz)

    async def _imu_rate(self, rate_hz: float) -> None:
        try:  # the accelerometer is a contact cue, not a necessity: its stream may be missing
            await self._guard("set_rate_imu", self._telemetry.set_rate_imu(rate_hz))
        except LinkError as e:
            log.warning("no IMU stream at %.0f Hz (%s): ground contact from the estimate alone", rate_hz, e)
        log.debug("IMU at %.0f Hz", rate_hz)

    async def watch_contact(self) -> None:
        """The IMU at up to ``CONTACT_IMU_RATE_HZ`` from now on (a missing IMU stream is warned about, not raised:
        contact then comes from the estimate's cues)."""
        if self._contact_rate:
            return
        await self._imu_rate(max(self._rates[0] if self._rates else 0.0, CONTACT_IMU_RATE_HZ))
        self._contact_rate = True  # after the request: one cancelled half-way is asked again next time

    async def _full_state_rates(self, rate_hz: float) -> None:
        try:
            await self._set_state_rates(rate_hz, flying=True)
        except LinkError as e:  # flying on the monitoring rates is degraded, not unsafe: PX4 holds the loop
            log.warning("could not raise the telemetry rates for flight: %s", e)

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
        if self._raise_rates is None and self._rates is not None:  # flying now: the tracker needs the full rate
            self._raise_rates = asyncio.create_task(self._full_state_rates(self._rates[0]))

    async def send_setpoint(self, sp: AttitudeSetpoint) -> None:
        """One SET_ATTITUDE_TARGET; refuses anything non-finite or out of range."""
        if not sp.is_finite() or not 0.0 <= sp.thrust <= 1.0:
            raise LinkError(f"refusing to send invalid setpoint {sp}")
        if self.batches is not None:
            # setpoints stream: samples go to the loop as they come, a slice per iteration, so no whole batch lands
            # on a setpoint tick (coalescing cost 1-2 ms of setpoint p99 here); monitoring is where wakeups add up
            self.batches.one_at_a_time = True
        q = frames.quat_from_euler_floats(sp.roll_rad, sp.pitch_rad, sp.yaw_rad)
        torque = sp.yaw_torque
        fields = {
            "time_boot_ms": int((self._clock() - self._boot) * 1000) & 0xFFFFFFFF,
            "target_system": self.identity.system_id,
            "target_component": self.identity.component_id,
            "type_mask": TYPE_MASK_ATTITUDE if torque is None else TYPE_MASK_ATTITUDE_YAW_TORQUE,
            "q": list(q),
            "body_roll_rate": 0.0,
            "body_pitch_rate": 0.0,
            "body_yaw_rate": 0.0 if torque is None else float(torque),
            "thrust": float(sp.thrust),
            "thrust_body": [0.0, 0.0, 0.0],
        }
        try:
            self._send_sync(self._message("SET_ATTITUDE_TARGET", fields))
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
