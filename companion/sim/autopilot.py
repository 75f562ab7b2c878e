"""The fake PX4 autopilot: wiring of endpoint, commander, cascade, airframe, telemetry and record.

Usage::

    async with FakeAutopilot(load_profile("profiles/s500.toml"), FakeConfig(spawn_enu_m=(100, 100, 20))) as fa:
        ...  # connect MAVSDK to fa.url

Physics and control run in real time on the asyncio loop at a fixed rate: a monotonic scheduler runs every step
whose start time has passed (catching up after a late wake-up, up to ``max_catchup_s``) and sleeps until the
next one; MAVLink messages are handled between steps, so a setpoint acts from the next step on.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from types import MappingProxyType, TracebackType
from typing import Any, ClassVar

import numpy as np

from companion.errors import InputError
from companion.model.dynamics import hover_state
from companion.model.layout import S
from companion.model.motor import DegradationLaw, rpm_from_command
from companion.profile import Vehicle
from companion.sim.commander import (
    ACCEPTED,
    DENIED,
    UNSUPPORTED,
    Commander,
    OffboardSetpoint,
)
from companion.sim.config import FakeConfig, ScheduledFault, parse_hostport
from companion.sim.controller import AttitudeTarget, Cascade, NedState, PositionTarget, RateTarget, gains_from_params
from companion.sim.endpoint import COMPONENT_ID, Address, UdpEndpoint
from companion.sim.estimator import EstimatorModel
from companion.sim.modes import FlightMode
from companion.sim.params import ParamStore, ParamType, decode_value, encode_value
from companion.sim.record import Event, Recorder
from companion.sim.telemetry import Home, Snapshot, Telemetry
from companion.sim.vehicle import Airframe, Battery, MotorState, hover_command

log = logging.getLogger(__name__)

# MAV_CMD
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_DO_FLIGHTTERMINATION = 185
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_HOME_POSITION = 410
CMD_INJECT_FAILURE = 420
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
FORCE_MAGIC = 21196  # param2 of ARM_DISARM: force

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

STEP_TIME_SLACK = 1e-6  # of a step: float error must not hold a due step back (a spin in simulated time)
PX4_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255  # v1.16.0, FIRMWARE_VERSION_TYPE_OFFICIAL


class FakeAutopilot:
    """A PX4 stand-in on one UDP port; see the module docstring."""

    def __init__(
        self, vehicle: Vehicle, config: FakeConfig | None = None, rng: np.random.Generator | None = None
    ) -> None:
        self.vehicle = vehicle
        self.config = cfg = config or FakeConfig()
        self._rng = rng if rng is not None else np.random.default_rng(cfg.seed)
        self.dt_s = cfg.dt_s
        self.events: list[Event] = []
        self._recorder: Recorder | None = None
        self._event_waiters: list[tuple[Callable[[Event], bool], asyncio.Future[Event]]] = []

        self.params = ParamStore()
        for i, (e, law) in enumerate(zip(cfg.motor_limits, cfg.motor_laws, strict=True), start=1):
            self.params.set(f"SIM_MOT{i}_EFF", e)
            self.params.set(f"SIM_MOT{i}_LAW", 0 if law == "cap" else 1)
        self.params.set("SIH_ESC_EN", 1 if cfg.esc_telemetry else 0)
        for name, value in cfg.params.items():  # explicit parameters win over motor_limits
            self.params.set(name, value)

        self.home = Home(cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
        heading = math.radians(cfg.spawn_heading_deg)
        if cfg.spawn_enu_m is not None:
            x0 = hover_state(cfg.spawn_enu_m, math.pi / 2 - heading)
        else:
            x0 = hover_state((0.0, 0.0, 0.0), math.pi / 2 - heading)
        self.airframe = Airframe(vehicle, x0, self._rng, cfg.gust)
        for i in range(self.airframe.n_motors):
            self.airframe.set_motor(i, self.params.get(f"SIM_MOT{i + 1}_EFF"), self._law(i))
        self.esc_online = [True] * self.airframe.n_motors
        self.battery = Battery()

        self.cascade = Cascade(vehicle, gains_from_params(self.params.snapshot()))
        position_every = max(1, round(cfg.physics_rate_hz / cfg.position_rate_hz))
        self.commander = Commander(
            self.params,
            self.cascade,
            self.airframe,
            self._emit,
            self.dt_s,
            position_every,
            cfg.crash_speed_mps,
            math.radians(cfg.crash_tilt_deg),
        )
        remote = parse_hostport(cfg.remote) if cfg.remote else None
        self.endpoint = UdpEndpoint(self._on_message, remote, cfg.system_id)
        self.mavlink = self.endpoint.mavlink
        rates = dict(cfg.stream_rates_hz)
        self.telemetry = Telemetry(self.mavlink, vehicle, self.home, cfg.noise, self._rng, rates, cfg.esc_telemetry)
        self.telemetry.bind(self.endpoint.tx)
        self._faults: list[ScheduledFault] = sorted(cfg.faults, key=lambda f: f.at_s)
        self._motor_change_source = "param"
        self.params.subscribe(self._on_param)
        for i in range(self.airframe.n_motors):
            e = float(self.airframe.effectiveness[i])
            if e < 1.0:
                self._emit(0.0, "fault", {"motor": i + 1, "effectiveness": e, "law": self._law(i), "source": "config"})

        self.steps = 0
        self._est: NedState | None = None
        self._estimator = EstimatorModel(cfg.estimator, self._rng)
        self.port = 0
        self._task: asyncio.Task[None] | None = None
        self._known_peer: Address | None = None
        self._record_every = max(1, round(cfg.physics_rate_hz / cfg.record_rate_hz))
        self._battery_every = max(1, round(cfg.physics_rate_hz / 10.0))
        self.busy_s = 0.0
        self.wall_start_s = 0.0
        self.overruns = 0

        if cfg.spawn_enu_m is not None and cfg.spawn_enu_m[2] > 0.0:
            hover_cmd = hover_command(vehicle)
            self.airframe.rpm[:] = rpm_from_command(np.full(self.airframe.n_motors, hover_cmd), vehicle)
            self.commander.spawn_airborne(self.airframe.ned_state(), hover_cmd)

    # -- lifecycle -----------------------------------------------------------------------------------------

    async def start(self, udp: bool = True) -> FakeAutopilot:
        """Bind the socket (unless ``udp`` is False: an in-process peer), open the record and start the loop."""
        if self._task is not None:
            raise InputError("this fake autopilot is already running")
        cfg = self.config
        if cfg.record_path is not None:
            self._recorder = Recorder(Path(cfg.record_path), self._header())
            for ev in self.events:
                self._recorder.event(ev)
        if udp:
            try:
                self.port = await self.endpoint.start(cfg.host, cfg.port)
            except BaseException:
                self._close()
                raise
        self._emit(0.0, "started", {"port": self.port})
        self._task = asyncio.get_running_loop().create_task(self._run(), name=f"fake-px4-{self.port}")
        self._send_heartbeat()
        return self

    async def stop(self) -> None:
        """Stop the loop and close the socket and the record; idempotent. Re-raises a crash of the loop."""
        task, self._task = self._task, None
        try:
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
                self._emit(self.sim_time_s, "stopped", {})
        finally:
            self._close()

    def _close(self) -> None:
        self.endpoint.close()
        if self._recorder is not None:
            self._record_state(self.sim_time_s)  # the final state, whatever the record rate
            self._recorder.close()
            self._recorder = None
        for _, fut in self._event_waiters:
            if not fut.done():
                fut.cancel()
        self._event_waiters.clear()

    async def __aenter__(self) -> FakeAutopilot:
        return await self.start()

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.stop()

    @property
    def url(self) -> str:
        """MAVSDK connection URL for a client on this host."""
        host = self.config.host
        if host in ("0.0.0.0", ""):
            host = "127.0.0.1"
        return f"udpout://{host}:{self.port}"

    async def run_forever(self) -> None:
        if self._task is None:
            await self.start()
        assert self._task is not None
        await self._task

    # -- public state & controls ---------------------------------------------------------------------------

    @property
    def sim_time_s(self) -> float:
        return self.steps * self.dt_s

    @property
    def state_enu(self) -> np.ndarray[Any, np.dtype[np.float64]]:
        """True state (12,) in the paper's frame (ENU world, FLU body): copy."""
        return self.airframe.x.copy()

    def ned_state(self) -> NedState:
        """True state as PX4 would see it (NED / FRD)."""
        return self.airframe.ned_state()

    @property
    def motors(self) -> MotorState:
        """Commands, rotor speeds, effectiveness and laws of the motors (PX4 order)."""
        return self.airframe.motor_state()

    @property
    def altitude_m(self) -> float:
        return float(self.airframe.x[S.Z])

    @property
    def mode(self) -> FlightMode:
        return self.commander.mode

    @property
    def armed(self) -> bool:
        return self.commander.armed

    def events_of(self, kind: str) -> list[Event]:
        return [e for e in self.events if e.kind == kind]

    def set_param(self, name: str, value: float) -> float:
        return self.params.set(name, value)

    def set_link(self, up: bool) -> None:
        """Cut (False) or restore (True) the MAVLink link: datagrams in both directions are lost while cut."""
        if self.endpoint.link_up != up:
            self.endpoint.link_up = up
            self._emit(self.sim_time_s, "link", {"up": up})

    def pilot_mode(self, mode: FlightMode) -> None:
        """Switch mode as the pilot's RC would (the companion is not asked)."""
        self.commander.pilot_mode(mode, self.sim_time_s)

    def set_motor_limit(self, motor: int, effectiveness: float, law: DegradationLaw = "cap") -> None:
        """Degrade motor ``motor`` (1-based) now; same as setting SIM_MOTn_EFF / SIM_MOTn_LAW."""
        if not 1 <= motor <= self.airframe.n_motors:
            raise InputError(f"motor must be 1..{self.airframe.n_motors}, got {motor}")
        if law not in ("cap", "scale"):
            raise InputError(f"law must be 'cap' or 'scale', got {law!r}")
        if not (math.isfinite(effectiveness) and 0.0 <= effectiveness <= 1.0):
            raise InputError(f"effectiveness must be in [0, 1], got {effectiveness}")
        self._motor_change_source = "api"
        try:
            self.params.set(f"SIM_MOT{motor}_LAW", 0 if law == "cap" else 1)
            self.params.set(f"SIM_MOT{motor}_EFF", effectiveness)
        finally:
            self._motor_change_source = "param"

    def schedule_fault(self, at_s: float, motor: int, effectiveness: float, law: DegradationLaw = "cap") -> None:
        """Degrade a motor at sim time ``at_s`` (seconds since start)."""
        self._faults.append(ScheduledFault(at_s, motor, effectiveness, law))
        self._faults.sort(key=lambda f: f.at_s)

    async def wait_for_event(self, kind: str, timeout_s: float, where: Callable[[Event], bool] | None = None) -> Event:
        """Wait for an event (one that already happened counts); raises TimeoutError."""
        for ev in self.events:
            if ev.kind == kind and (where is None or where(ev)):
                return ev
        fut: asyncio.Future[Event] = asyncio.get_running_loop().create_future()
        self._event_waiters.append((lambda e: e.kind == kind and (where is None or where(e)), fut))
        return await asyncio.wait_for(fut, timeout_s)

    @property
    def cpu_share(self) -> float:
        """Share of one core the fake's own work (steps, telemetry, handlers) took since start."""
        wall = time.perf_counter() - self.wall_start_s
        return self.busy_s / wall if wall > 0 else 0.0

    # -- internals: events, params -------------------------------------------------------------------------

    def _emit(self, t_s: float, kind: str, data: dict[str, Any]) -> None:
        ev = Event(t_s, kind, data)
        self.events.append(ev)
        log.info("t=%.3f %s %s", t_s, kind, data)
        if self._recorder is not None:
            self._recorder.event(ev)
        for pred, fut in list(self._event_waiters):
            if not fut.done() and pred(ev):
                fut.set_result(ev)
        self._event_waiters = [(p, f) for p, f in self._event_waiters if not f.done()]

    def _law(self, index: int) -> DegradationLaw:
        return "scale" if self.params.get_int(f"SIM_MOT{index + 1}_LAW") == 1 else "cap"

    def _on_param(self, name: str, value: float) -> None:
        if name.startswith("SIH_MOT_EFF"):
            self.params.set(f"SIM_MOT{name[-1]}_EFF", value)
            return
        if name == "SIH_MOT_MODE":
            for i in range(1, self.airframe.n_motors + 1):
                self.params.set(f"SIM_MOT{i}_LAW", 1 if round(value) == 1 else 0)
            return
        if name == "SIH_ESC_EN":
            self.telemetry.esc_telemetry = round(value) != 0
            self._emit(self.sim_time_s, "param", {"name": name, "value": value})
            return
        if name.startswith("SIM_MOT") and (name.endswith("_EFF") or name.endswith("_LAW")):
            i = int(name[7]) - 1
            e = min(max(self.params.get(f"SIM_MOT{i + 1}_EFF"), 0.0), 1.0)
            old = float(self.airframe.effectiveness[i])
            self.airframe.set_motor(i, e, self._law(i))
            kind = "fault" if e < 1.0 and old >= 1.0 else "motor"
            self._emit(
                self.sim_time_s,
                kind,
                {"motor": i + 1, "effectiveness": e, "law": self._law(i), "source": self._motor_change_source},
            )
        else:
            self.commander.on_params_changed()
            self._emit(self.sim_time_s, "param", {"name": name, "value": value})

    def _header(self) -> dict[str, Any]:
        cfg = self.config
        return {
            "profile": self.vehicle.name,
            "source": self.vehicle.source,
            "physics_rate_hz": cfg.physics_rate_hz,
            "home": {"lat_deg": cfg.home_lat_deg, "lon_deg": cfg.home_lon_deg, "alt_m": cfg.home_alt_m},
            "spawn_enu_m": list(cfg.spawn_enu_m) if cfg.spawn_enu_m else None,
            "frames": "state: ENU world, FLU body, ZYX Euler (the paper's); rpm per motor in PX4 order",
            "esc_telemetry": cfg.esc_telemetry,
            "seed": cfg.seed,
        }

    # -- internals: the loop -------------------------------------------------------------------------------

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        dt = self.dt_s
        max_behind = max(1, int(self.config.max_catchup_s / dt))
        t0 = loop.time() - self.steps * dt
        self.wall_start_s = time.perf_counter()
        while True:
            now = loop.time()
            target = int((now - t0) / dt + STEP_TIME_SLACK) + 1  # slack: a step due "now" is due
            behind = target - self.steps
            if behind > max_behind:
                # the loop was blocked: drop the lost time rather than run the physics in a burst
                self.overruns += 1
                log.warning("fake autopilot fell %.3f s behind real time; dropping it", behind * dt)
                t0 += (behind - 1) * dt
                target = self.steps + 1
            t_busy = time.perf_counter()
            try:
                while self.steps < target:
                    self._step()
            except Exception:
                log.exception("fake autopilot loop crashed at t=%.3f s", self.sim_time_s)
                raise
            self.busy_s += time.perf_counter() - t_busy
            await asyncio.sleep(max(0.0, t0 + self.steps * dt - loop.time()))

    def _step(self) -> None:
        now = self.steps * self.dt_s
        while self._faults and self._faults[0].at_s <= now:
            f = self._faults.pop(0)
            self._motor_change_source = "scheduled"
            try:
                self.params.set(f"SIM_MOT{f.motor}_LAW", 0 if f.law == "cap" else 1)
                self.params.set(f"SIM_MOT{f.motor}_EFF", f.effectiveness)
            finally:
                self._motor_change_source = "param"
        est = self._est if self._est is not None else self.airframe.ned_state()
        commands = self.commander.control(est, now)
        touchdown = self.airframe.step(commands, self.commander.armed, self.dt_s)
        self.steps += 1
        t = self.steps * self.dt_s
        if not np.all(np.isfinite(self.airframe.x)):
            self._diverged(t)
        # PX4's estimate, shared by telemetry now and the controller next step (PX4 flies on its estimate)
        self._est = self._estimator.step(self.airframe.ned_state(), self.dt_s)
        if touchdown is not None:
            self.commander.on_touchdown(touchdown, t)
        if self.steps % self._battery_every == 0:
            currents = self.battery.esc_currents(self.airframe.rpm, self.vehicle.max_rpm)
            self.battery.step(float(np.sum(currents)), self._battery_every * self.dt_s)
        if self.commander.changed:
            self.commander.changed = False
            if self.config.heartbeat_on_change:
                self._send_heartbeat()
        due = self.telemetry.due(t)
        if due:
            snap = self._snapshot(t)
            for name in due:
                msg = self.telemetry.build(name, snap)
                if msg is not None:
                    self.endpoint.send(msg)
        if self._recorder is not None and self.steps % self._record_every == 0:
            self._record_state(t)

    def _diverged(self, t: float) -> None:
        """The integration blew up (e.g. absurd gains set over PARAM_SET): a crash, on the ground below."""
        x = self.airframe.x
        finite = np.where(np.isfinite(x), x, 0.0)
        self.airframe.x = hover_state((finite[S.X], finite[S.Y], 0.0), 0.0)
        self.airframe.rpm[:] = 0.0
        self.airframe.contact = True
        self._emit(t, "diverged", {})
        self.commander.crashed = True
        self.commander.disarm(t, force=True, reason="diverged")

    def _snapshot(self, t: float) -> Snapshot:
        est = self._est if self._est is not None else self.airframe.ned_state()
        ms = self.airframe.motor_state()
        currents = self.battery.esc_currents(self.airframe.rpm, self.vehicle.max_rpm)
        return Snapshot(
            time_s=t,
            pos_ned=est.pos,
            vel_ned=est.vel,
            euler_ned=est.euler,
            q=est.q,
            rates_frd=est.rates,
            armed=self.commander.armed,
            mode=self.commander.mode,
            landed_state=self.commander.landed_state,
            prearm_ok=self.commander.prearm_ok,
            thrust=self.cascade.last_thrust,
            motors=ms,
            esc_online=tuple(self.esc_online),
            esc_current_a=tuple(currents.tolist()),
            battery_voltage_v=self.battery.voltage_v,
            battery_current_a=self.battery.current_a,
            battery_consumed_mah=self.battery.consumed_mah,
            battery_remaining=self.battery.remaining,
            truth=self.airframe.ned_state(),
        )

    def _record_state(self, t: float) -> None:
        assert self._recorder is not None
        x = self.airframe.x
        ms = self.airframe.motor_state()
        self._recorder.state(
            t,
            {
                "pos_enu": x[S.X : S.Z + 1].tolist(),
                "vel_enu": x[S.VX : S.VZ + 1].tolist(),
                "euler_enu": x[S.ROLL : S.YAW + 1].tolist(),
                "rates_flu": x[S.P : S.R + 1].tolist(),
                "rpm": list(ms.rpm),
                "commands": list(ms.commands),
                "effectiveness": list(ms.effectiveness),
                "laws": list(ms.laws),
                "thrust": self.cascade.last_thrust,
                "mode": self.commander.mode.name,
                "armed": self.commander.armed,
                "landed": self.commander.landed,
            },
        )

    def _send_heartbeat(self) -> None:
        self.endpoint.send(self.telemetry.heartbeat(self._snapshot(self.sim_time_s)))

    def _send(self, msg: Any) -> None:
        self.endpoint.send(msg)

    def _statustext(self, text: str, severity: int = 4) -> None:
        self._send(self.endpoint.tx.statustext_encode(severity, text.encode()[:50]))

    # -- internals: MAVLink handling -----------------------------------------------------------------------

    def deliver(self, msg: Any, addr: Address) -> None:
        """A message from an in-process peer, handled as if it had arrived on the socket."""
        if not self.endpoint.link_up:
            return
        self.endpoint.rx_packets += 1
        try:
            self._on_message(msg, addr)
        except Exception:
            self.endpoint.handler_errors += 1
            log.exception("error handling %s from %s", msg.get_type(), addr)

    def _on_message(self, msg: Any, addr: Address) -> None:
        t_busy = time.perf_counter()
        try:
            if addr != self._known_peer:
                self._known_peer = addr
                self._send_heartbeat()  # a new peer hears us at once, not at the next 1 Hz beat
            handler = self._HANDLERS.get(msg.get_type())
            if handler is not None:
                handler(self, msg)
        finally:
            self.busy_s += time.perf_counter() - t_busy

    def _for_us(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.config.system_id) and target_component in (0, COMPONENT_ID)

    def _ack(self, msg: Any, command: int, result: int) -> None:
        self._send(
            self.endpoint.tx.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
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
        now = self.sim_time_s
        c = self.commander
        if cmd == CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(p[0]):
                return DENIED
            if p[0] > 0.5:
                return c.arm(now)
            return c.disarm(now, force=round(p[1]) == FORCE_MAGIC if math.isfinite(p[1]) else False)
        if cmd == CMD_NAV_TAKEOFF:
            alt = p[6] - self.home.alt_m if math.isfinite(p[6]) else None
            return c.takeoff(now, alt)
        if cmd == CMD_NAV_LAND:
            return c.request_mode(FlightMode.LAND, now)
        if cmd == CMD_NAV_RETURN_TO_LAUNCH:
            return c.request_mode(FlightMode.RTL, now)
        if cmd == CMD_DO_SET_MODE:
            return self._set_mode_request(p[0], p[1], p[2])
        if cmd == CMD_DO_FLIGHTTERMINATION:
            if math.isfinite(p[0]) and p[0] > 0.5:
                c.terminate(now, "command")
            return ACCEPTED
        if cmd == CMD_SET_MESSAGE_INTERVAL:
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                return DENIED
            ok = self.telemetry.set_interval(int(p[0]), p[1], now)
            return ACCEPTED if ok else UNSUPPORTED
        if cmd == CMD_GET_MESSAGE_INTERVAL:
            if not math.isfinite(p[0]) or self.telemetry.name_of(int(p[0])) is None:
                return UNSUPPORTED
            self._send(self.endpoint.tx.message_interval_encode(int(p[0]), self.telemetry.interval_us(int(p[0]))))
            return ACCEPTED
        if cmd == CMD_REQUEST_MESSAGE:
            return self._request_message(int(p[0]) if math.isfinite(p[0]) else -1)
        if cmd == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send_autopilot_version()
            return ACCEPTED
        if cmd == CMD_GET_HOME_POSITION:
            self._send(self.telemetry.home_position(now))
            return ACCEPTED
        if cmd == CMD_INJECT_FAILURE:
            return self._inject_failure(p)
        log.info("unsupported command %d", cmd)
        return UNSUPPORTED

    def _set_mode_request(self, base: float, main: float, sub: float) -> int:
        if not (math.isfinite(base) and math.isfinite(main)):
            return DENIED
        if int(base) & self.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED == 0:
            return UNSUPPORTED
        mode = FlightMode.from_px4(int(main), int(sub) if math.isfinite(sub) else 0)
        if mode is None:
            self._statustext(f"mode {int(main)}/{int(sub) if math.isfinite(sub) else 0} not supported by the fake")
            return DENIED
        return self.commander.request_mode(mode, self.sim_time_s)

    def _request_message(self, msg_id: int) -> int:
        if msg_id == self.mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send_autopilot_version()
            return ACCEPTED
        msg = self.telemetry.build_id(msg_id, self._snapshot(self.sim_time_s))
        if msg is None:
            return UNSUPPORTED
        self._send(msg)
        return ACCEPTED

    def _send_autopilot_version(self) -> None:
        m = self.mavlink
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
        self._send(
            self.endpoint.tx.autopilot_version_encode(
                caps, PX4_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011, 0x434F4D50414E494F
            )
        )

    def _inject_failure(self, p: tuple[float, ...]) -> int:
        if not all(math.isfinite(v) for v in p[:3]):
            return DENIED
        if self.params.get_int("SYS_FAILURE_EN") != 1:
            self._statustext("Failure injection disabled (SYS_FAILURE_EN=0)")
            return DENIED
        unit, ftype, instance = int(p[0] + 0.5), int(p[1] + 0.5), int(p[2] + 0.5)
        if unit != FAILURE_UNIT_MOTOR or ftype not in (FAILURE_OK, FAILURE_OFF, FAILURE_SLOW):
            return UNSUPPORTED
        n = self.airframe.n_motors
        if not 0 <= instance <= n:
            return DENIED
        motors = range(n) if instance == 0 else [instance - 1]
        name = {FAILURE_OK: "ok", FAILURE_OFF: "off", FAILURE_SLOW: "slow"}[ftype]
        self._emit(self.sim_time_s, "failure_injected", {"type": name, "instance": instance})
        self._motor_change_source = f"inject_{name}"
        try:
            for i in motors:
                if ftype == FAILURE_OK:
                    e = 1.0
                elif ftype == FAILURE_OFF:
                    e = 0.0
                else:
                    e = self.params.get("SIM_MOT_SLOW_EFF")
                self.esc_online[i] = ftype != FAILURE_OFF
                self.params.set(f"SIM_MOT{i + 1}_EFF", min(max(e, 0.0), 1.0))
        finally:
            self._motor_change_source = "param"
        return ACCEPTED

    def _handle_set_mode(self, msg: Any) -> None:
        if msg.target_system not in (0, self.config.system_id):
            return
        custom = int(msg.custom_mode)
        self._set_mode_request(float(msg.base_mode), float((custom >> 16) & 0xFF), float((custom >> 24) & 0xFF))
        self._send_heartbeat()

    # parameters

    @staticmethod
    def _param_name(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", errors="replace")
        return str(raw).split("\x00", 1)[0].strip()

    def _send_param(self, name: str) -> None:
        spec = self.params.spec(name)
        self._send(
            self.endpoint.tx.param_value_encode(
                name.encode(),
                encode_value(self.params.get(name), spec.type),
                int(spec.type),
                len(self.params),
                self.params.index(name),
            )
        )

    def _handle_param_request_read(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name: str | None
        name = self._param_name(msg.param_id) if msg.param_index < 0 else self.params.name_at(msg.param_index)
        if name is None or name not in self.params:
            self._statustext(f"[pm] unknown param: {name or msg.param_index}")
            return
        self._send_param(name)

    def _handle_param_request_list(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        for name in self.params:
            self._send_param(name)

    def _handle_param_set(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name = self._param_name(msg.param_id)
        if name not in self.params:
            self._statustext(f"[pm] unknown param: {name}")
            return
        spec = self.params.spec(name)
        if int(msg.param_type) != int(spec.type):
            log.warning("PARAM_SET %s with type %d refused: it is %s", name, msg.param_type, ParamType(spec.type).name)
            self._statustext(f"[pm] {name}: wrong type {msg.param_type}")
        else:
            try:
                value = decode_value(float(msg.param_value), int(msg.param_type))
                self.params.set(name, value)
            except InputError as e:
                self._statustext(f"[pm] {name}: {e}")
        self._send_param(name)

    # offboard setpoints

    def _handle_set_attitude_target(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        mask = int(msg.type_mask)
        thrust = float(msg.thrust)
        now = self.sim_time_s
        if not mask & ATT_IGNORE_THRUST and not math.isfinite(thrust):
            return  # PX4 would fly a NaN; the fake drops it (and the offboard timer keeps running)
        prev = self.commander.offboard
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
            self.commander.set_offboard(OffboardSetpoint("attitude", now, attitude=target))
            return
        rates = (
            float(msg.body_roll_rate) if not mask & ATT_IGNORE_ROLL_RATE else 0.0,
            float(msg.body_pitch_rate) if not mask & ATT_IGNORE_PITCH_RATE else 0.0,
            float(msg.body_yaw_rate) if not mask & ATT_IGNORE_YAW_RATE else 0.0,
        )
        if all(math.isfinite(r) for r in rates):
            self.commander.set_offboard(OffboardSetpoint("rates", now, rates=RateTarget(rates, thrust)))

    def _handle_set_position_target_local_ned(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        frame = int(msg.coordinate_frame)
        if frame not in (FRAME_LOCAL_NED, FRAME_BODY_NED):
            return
        mask = int(msg.type_mask)
        est = self.ned_state()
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
        self.commander.set_offboard(OffboardSetpoint("position", self.sim_time_s, position=target))

    # link housekeeping

    def _handle_timesync(self, msg: Any) -> None:
        if msg.tc1 == 0:
            self._send(self.endpoint.tx.timesync_encode(int(self.sim_time_s * 1e9), msg.ts1))

    def _handle_ping(self, msg: Any) -> None:
        if msg.target_system == 0:
            self._send(
                self.endpoint.tx.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())
            )

    _HANDLERS: ClassVar[Mapping[str, Callable[[FakeAutopilot, Any], None]]] = MappingProxyType(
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
