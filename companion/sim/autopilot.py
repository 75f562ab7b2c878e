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
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from companion.errors import InputError
from companion.model.dynamics import hover_state
from companion.model.layout import S
from companion.model.motor import DegradationLaw, rpm_from_command
from companion.profile import Vehicle
from companion.sim.commander import (
    Commander,
)
from companion.sim.config import FakeConfig, ScheduledFault, parse_hostport
from companion.sim.controller import Cascade, NedState, gains_from_params
from companion.sim.draws import NormalDraws
from companion.sim.endpoint import Address, UdpEndpoint
from companion.sim.estimator import EstimatorModel
from companion.sim.frontend import Px4Frontend
from companion.sim.modes import FlightMode
from companion.sim.params import ParamStore
from companion.sim.record import Event, Recorder
from companion.sim.telemetry import Home, Snapshot, Telemetry
from companion.sim.vehicle import Airframe, Battery, MotorState, hover_command, numpy_order_sum
from companion.sim.virtual_time import VirtualTimeLoop

log = logging.getLogger(__name__)

STEP_TIME_SLACK = 1e-6  # of a step: float error must not hold a due step back (a spin in simulated time)
TRUTH_STREAM = "HIL_STATE_QUATERNION"  # the one stream that reads the snapshot's ground truth
MAX_IDLE_SKIPS = 250  # simulated time: steps run back to back without a trip through the loop, at most (1 s)


class FakeAutopilot:
    """A PX4 stand-in on one UDP port; see the module docstring."""

    def __init__(
        self, vehicle: Vehicle, config: FakeConfig | None = None, rng: np.random.Generator | None = None
    ) -> None:
        self.vehicle = vehicle
        self.config = cfg = config or FakeConfig()
        self._rng = rng if rng is not None else np.random.default_rng(cfg.seed)
        draws = NormalDraws(self._rng)  # one stream for gusts, telemetry noise and the estimator, in step order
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
        self.airframe = Airframe(vehicle, x0, draws, cfg.gust, cfg.prop_thrust_scales)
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
            self.emit,
            self.dt_s,
            position_every,
            cfg.crash_speed_mps,
            math.radians(cfg.crash_tilt_deg),
        )
        remote = parse_hostport(cfg.remote) if cfg.remote else None
        self.frontend = Px4Frontend(self)
        self.endpoint = UdpEndpoint(self.frontend.on_message, remote, cfg.system_id)
        self.mavlink = self.endpoint.mavlink
        rates = dict(cfg.stream_rates_hz)
        self.telemetry = Telemetry(self.mavlink, vehicle, self.home, cfg.noise, draws, rates, cfg.esc_telemetry)
        self.telemetry.bind(self.endpoint.tx)
        self._faults: list[ScheduledFault] = sorted(cfg.faults, key=lambda f: f.at_s)
        self.motor_change_source = "param"
        self.params.subscribe(self._on_param)
        for i in range(self.airframe.n_motors):
            e = float(self.airframe.effectiveness[i])
            if e < 1.0:
                self.emit(0.0, "fault", {"motor": i + 1, "effectiveness": e, "law": self._law(i), "source": "config"})

        self.steps = 0
        self._est: NedState | None = None
        self._estimator = EstimatorModel(cfg.estimator, draws)
        self.port = 0
        self._task: asyncio.Task[None] | None = None
        self._record_every = max(1, round(cfg.physics_rate_hz / cfg.record_rate_hz))
        self._battery_every = max(1, round(cfg.physics_rate_hz / 10.0))
        self.busy_s = 0.0
        self.wall_start_s = 0.0
        self.overruns = 0

        if cfg.spawn_enu_m is not None and cfg.spawn_enu_m[2] > 0.0:
            hover_cmd = hover_command(vehicle)
            self.airframe.rpm = rpm_from_command(np.full(self.airframe.n_motors, hover_cmd), vehicle)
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
        self.emit(0.0, "started", {"port": self.port})
        self._task = asyncio.get_running_loop().create_task(self._run(), name=f"fake-px4-{self.port}")
        self.send_heartbeat()
        return self

    async def stop(self) -> None:
        """Stop the loop and close the socket and the record; idempotent. Re-raises a crash of the loop."""
        task, self._task = self._task, None
        try:
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
                self.emit(self.sim_time_s, "stopped", {})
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
            self.emit(self.sim_time_s, "link", {"up": up})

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
        self.motor_change_source = "api"
        try:
            self.params.set(f"SIM_MOT{motor}_LAW", 0 if law == "cap" else 1)
            self.params.set(f"SIM_MOT{motor}_EFF", effectiveness)
        finally:
            self.motor_change_source = "param"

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

    def emit(self, t_s: float, kind: str, data: dict[str, Any]) -> None:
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
            self.emit(self.sim_time_s, "param", {"name": name, "value": value})
            return
        if name.startswith("SIM_MOT") and (name.endswith("_EFF") or name.endswith("_LAW")):
            i = int(name[7]) - 1
            e = min(max(self.params.get(f"SIM_MOT{i + 1}_EFF"), 0.0), 1.0)
            old = float(self.airframe.effectiveness[i])
            self.airframe.set_motor(i, e, self._law(i))
            kind = "fault" if e < 1.0 and old >= 1.0 else "motor"
            self.emit(
                self.sim_time_s,
                kind,
                {"motor": i + 1, "effectiveness": e, "law": self._law(i), "source": self.motor_change_source},
            )
        else:
            self.commander.on_params_changed()
            self.emit(self.sim_time_s, "param", {"name": name, "value": value})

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
        virtual = loop if isinstance(loop, VirtualTimeLoop) else None
        idle_skips = 0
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
            delay = max(0.0, t0 + self.steps * dt - loop.time())
            if virtual is not None and idle_skips < MAX_IDLE_SKIPS and virtual.skip_idle(delay):
                idle_skips += 1  # simulated time, nobody else due before the next step: no trip through the loop
                continue
            idle_skips = 0
            await asyncio.sleep(delay)

    def _step(self) -> None:
        dt = self.dt_s
        now = self.steps * dt
        if self._faults and self._faults[0].at_s <= now:
            self._apply_faults(now)
        airframe, commander = self.airframe, self.commander
        est = self._est if self._est is not None else airframe.ned_state()
        touchdown = airframe.step(commander.control(est, now), commander.armed, dt)
        self.steps = steps = self.steps + 1
        t = steps * dt
        if not airframe.is_finite():
            self._diverged(t)
        # PX4's estimate, shared by telemetry now and the controller next step (PX4 flies on its estimate)
        self._est = self._estimator.step(airframe.ned_state(), dt)
        if touchdown is not None:
            commander.on_touchdown(touchdown, t)
        if steps % self._battery_every == 0:
            currents = self.battery.esc_currents(airframe.motor_state().rpm, self.vehicle.max_rpm)
            # numpy's order of additions, not sum()'s (the battery's figures stay as they were)
            self.battery.step(numpy_order_sum(currents), self._battery_every * dt)
        if commander.changed:
            commander.changed = False
            if self.config.heartbeat_on_change:
                self.send_heartbeat()
        due = self.telemetry.due(t)
        if due:
            self._send_streams(due, t)
        if self._recorder is not None and steps % self._record_every == 0:
            self._record_state(t)

    def _apply_faults(self, now: float) -> None:
        """The scheduled faults due at ``now``, as parameter changes."""
        while self._faults and self._faults[0].at_s <= now:
            f = self._faults.pop(0)
            self.motor_change_source = "scheduled"
            try:
                self.params.set(f"SIM_MOT{f.motor}_LAW", 0 if f.law == "cap" else 1)
                self.params.set(f"SIM_MOT{f.motor}_EFF", f.effectiveness)
            finally:
                self.motor_change_source = "param"

    def _send_streams(self, due: list[str], t: float) -> None:
        """Build and send the ``due`` streams from one snapshot; a stream nobody reads (see
        :meth:`UdpEndpoint.readers`) is skipped, its noise still drawn (the other streams get the very draws they
        would)."""
        reads = self.endpoint.readers()
        snap: Snapshot | None = None
        for name in due:
            if reads is not None and name not in reads:
                self.telemetry.skip(name)
                continue
            if snap is None:
                snap = self.snapshot(t, truth=TRUTH_STREAM in due)
            msg = self.telemetry.build_due(name, snap)
            if msg is not None:
                self.endpoint.send(msg)

    def _diverged(self, t: float) -> None:
        """The integration blew up (e.g. absurd gains set over PARAM_SET): a crash, on the ground below."""
        x = self.airframe.x
        finite = np.where(np.isfinite(x), x, 0.0)
        self.airframe.x = hover_state((finite[S.X], finite[S.Y], 0.0), 0.0)
        self.airframe.rpm = 0.0
        self.airframe.contact = True
        self.emit(t, "diverged", {})
        self.commander.crashed = True
        self.commander.disarm(t, force=True, reason="diverged")

    def snapshot(self, t: float, truth: bool = True) -> Snapshot:
        """What the streams report at ``t``; ``truth`` False leaves out the ground truth (only the truth stream
        reads it)."""
        est = self._est if self._est is not None else self.airframe.ned_state()
        ms = self.airframe.motor_state()
        currents = self.battery.esc_currents(ms.rpm, self.vehicle.max_rpm)
        commander = self.commander
        return Snapshot(
            time_s=t,
            pos_ned=est.pos,
            vel_ned=est.vel,
            euler_ned=est.euler,
            q=est.q,
            rates_frd=est.rates,
            accel_frd=self.airframe.specific_force_frd(),
            armed=self.commander.armed,
            mode=self.commander.mode,
            landed_state=self.commander.landed_state,
            prearm_ok=self.commander.prearm_ok,
            thrust=self.cascade.last_thrust,
            motors=ms,
            esc_online=tuple(self.esc_online),
            esc_current_a=currents,
            battery_voltage_v=self.battery.voltage_v,
            battery_current_a=self.battery.current_a,
            battery_consumed_mah=self.battery.consumed_mah,
            battery_remaining=self.battery.remaining,
            truth=self.airframe.ned_state() if truth else None,
            att_sp_q=commander.attitude_setpoint.q,
            rate_sp_frd=self.cascade.last_rate_sp,
            pos_sp=commander.position_target,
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

    def send_heartbeat(self) -> None:
        self.endpoint.send(self.telemetry.heartbeat(self.snapshot(self.sim_time_s, truth=False)))


    def deliver(self, msg: Any, addr: Address) -> None:
        """A message from an in-process peer, handled as if it had arrived on the socket."""
        if not self.endpoint.link_up:
            return
        self.endpoint.rx_packets += 1
        try:
            self.frontend.on_message(msg, addr)
        except Exception:
            self.endpoint.handler_errors += 1
            log.exception("error handling %s from %s", msg.get_type(), addr)
