"""The companion service: watch, detect, plan, fly the landing offboard, hand back safely.

One ``TaskGroup`` wires it: one consumer per MAVSDK stream (in the link), three detector feeders, the watchdog
pinger and the decision sequence. Stages exchange frozen values; the planner runs in a separate process with a
deadline, so it never blocks the event loop. Every way out of an active landing goes through :meth:`_fallback`
(PX4's own LAND or the configured action, with the reason logged and recorded), except a pilot's mode change,
which stands down at once without commanding anything.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import logging
import math
import multiprocessing
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np

from companion import frames
from companion.detect import DetectionReport, DetectorConfig, MotorDetector, TelemetryAdapter
from companion.envelope import Envelope, YawMode, compute_envelope
from companion.errors import CompanionError, LinkError
from companion.planner import Plan, PlannerTuning, PlanRequest, plan_landing, plan_to_dict
from companion.profile import Vehicle
from companion.service.config import ServiceConfig
from companion.service.hub import Topic
from companion.service.link import MavsdkLink, TelemetryHub
from companion.service.machine import State, StateMachine, Transition
from companion.service.notify import SystemdNotifier
from companion.service.record import FlightRecord
from companion.service.sites import Site, landing_candidates, resolve_sites
from companion.service.streamer import SetpointStreamer
from companion.service.telemetry import ActuatorOutputs, FlightStatus, HomePosition, Kinematics, RawMessage
from companion.service.tracker import AttitudeSetpoint, Reference, Tracker, TrackerGains, TrackingStatus
from companion.service.yaw import YawDecision, YawLevel, YawTorqueSizer, choose_level, param_changes

log = logging.getLogger(__name__)
T = TypeVar("T")

TICK_S = 0.05
# Offboard-loss actions that leave a companion without RC in trouble (0 Position, 1 Altitude, 2 Manual ...).
SAFE_OFFBOARD_LOSS_ACTIONS = {4: "Land", 5: "Hold", 3: "Return"}


class FallbackError(CompanionError):
    """Leave the landing: hand the vehicle to PX4 (``stand_down`` = the pilot has it, command nothing)."""

    def __init__(self, reason: str, stand_down: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.stand_down = stand_down


@dataclass(frozen=True)
class Landing:
    """A plan, the envelope it was made for, and when its start state was sampled (service clock)."""

    plan: Plan
    envelope: Envelope
    sampled_at_s: float
    ground_z_m: float  # ENU altitude of the landing surface; the plan ends final_descent_height_m above it
    thrust_ceiling_n: float  # what the tracker may ask for: the point estimate's envelope, if above the plan's


@dataclass
class ServiceResult:
    """What happened, for the demo's summary and for tests (times on the service's clock)."""

    outcome: str = "idle"  # idle (no fault), landed, fallback, stood_down, dry_run, aborted
    reason: str = ""
    transitions: list[Transition] = field(default_factory=list)
    report: DetectionReport | None = None
    detected_s: float | None = None
    plan: Plan | None = None
    plan_start_s: float | None = None  # when the flown plan's start state was sampled (its t = 0)
    planning_time_s: float | None = None
    engaged_s: float | None = None
    touchdown_s: float | None = None
    yaw_level: str = "none"
    setpoints_sent: int = 0
    setpoint_interval_p50_s: float = math.nan
    setpoint_interval_p99_s: float = math.nan
    replans: int = 0
    replans_failed: int = 0
    params_restored: bool = True
    max_setpoint_tilt_rad: float = 0.0


def planning_limits(report: DetectionReport) -> tuple[float, ...]:
    """Per-motor limits to plan with: the conservative end of each weak motor's interval, 1.0 when healthy."""
    return tuple(1.0 if m.kind == "healthy" else min(m.limit_estimate, m.e_lower_bound) for m in report.motors)


def sharp(report: DetectionReport, max_interval: float) -> bool:
    """Every weak motor's interval is narrower than ``max_interval``, or will not narrow: without rpm evidence
    it keeps the outputs' own uncertainty, and waiting only lets the vehicle sink."""
    return all(
        m.e_upper_bound - m.e_lower_bound <= max_interval or "rpm" not in m.evidence
        for m in report.motors
        if m.kind != "healthy"
    )


def estimated_limits(report: DetectionReport) -> tuple[float, ...]:
    """The detector's point estimates (the fallback when the conservative limits admit no landing)."""
    return tuple(m.limit_estimate for m in report.motors)


WORSE_BY = 0.05  # a motor estimate must drop this much below the handled one to count as a new fault


def worse(new: tuple[float, ...], old: tuple[float, ...]) -> bool:
    return any(n < o - WORSE_BY for n, o in zip(new, old, strict=True))


def _plan_in_worker(vehicle: Vehicle, request: PlanRequest, tuning: PlannerTuning) -> Plan:
    return plan_landing(vehicle, request, tuning)


def _warm_up_worker(vehicle: Vehicle) -> None:
    """Import and exercise the planner once, so the first real plan does not pay for it."""
    plan_landing(vehicle, PlanRequest(start_m=(0.0, 0.0, 5.0), target_m=(2.0, 0.0, 0.0), deadline_s=0.2))


class CompanionService:
    def __init__(
        self,
        cfg: ServiceConfig,
        vehicle: Vehicle,
        *,
        clock: Callable[[], float] = time.monotonic,
        notifier: SystemdNotifier | None = None,
        record: FlightRecord | None = None,
        detector_config: DetectorConfig | None = None,
        tracker_gains: TrackerGains | None = None,
        planner_pool: concurrent.futures.Executor | None = None,
    ) -> None:
        self.cfg = cfg
        self.vehicle = vehicle
        self._clock = clock
        self._t0 = clock()
        self._notifier = notifier or SystemdNotifier({})
        self._record = record or FlightRecord(None)
        self._detector = MotorDetector(vehicle, detector_config or DetectorConfig())
        self._adapter = TelemetryAdapter(vehicle)
        self._gains = tracker_gains or TrackerGains(
            final_descent_height_m=cfg.tracking.final_descent_height_m,
            final_descent_speed_mps=cfg.tracking.final_descent_speed_mps,
        )
        self._pool = planner_pool
        self._own_pool = planner_pool is None

        self.result = ServiceResult()
        self.machine = StateMachine(self.now, self._on_transition)
        self._changed_params: dict[str, float] = {}  # name -> value before we changed it
        self._hover_thrust = 0.5
        self._offboard_loss_action: int | None = None
        self._link: MavsdkLink | None = None
        self._hub: TelemetryHub | None = None
        self._home_lat_lon: tuple[float, float] | None = None

    # ----------------------------------------------------------------------------------------- plumbing
    def now(self) -> float:
        """Seconds since the service started, on its (injected) clock: the time base of results and records."""
        return self._clock() - self._t0

    def _on_transition(self, tr: Transition) -> None:
        self.result.transitions.append(tr)
        self._record.write("state", tr.t_s, old=tr.old.value, new=tr.new.value, reason=tr.reason)
        self._notifier.status(f"{tr.new.value}: {tr.reason}")

    @property
    def link(self) -> MavsdkLink:
        assert self._link is not None, "service not running"
        return self._link

    @property
    def hub(self) -> TelemetryHub:
        assert self._hub is not None, "service not running"
        return self._hub

    async def run(self, stop: asyncio.Event) -> ServiceResult:
        """Connect, then monitor and act until ``stop`` is set or a landing has finished."""
        hub = TelemetryHub.create(self._clock)
        self._hub = hub
        if self._own_pool:
            # a process, not a thread: planning is CPU-bound and must not hold the GIL against the setpoint loop;
            # "spawn" because forking a process that runs MAVSDK's threads is unsafe
            self._pool = concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
        assert self._pool is not None
        warm_up = asyncio.get_running_loop().run_in_executor(self._pool, _warm_up_worker, self.vehicle)
        try:
            async with MavsdkLink(self.cfg.connection.url, hub, self.cfg.connection.autopilot_timeout_s,
                                  self._clock) as link:
                self._link = link
                async with asyncio.TaskGroup() as tg:
                    helpers = [tg.create_task(c) for c in link.stream_coroutines()]
                    helpers += [
                        tg.create_task(self._feed(hub.actuators, self._on_actuators)),
                        tg.create_task(self._feed(hub.esc_status, self._on_esc_status)),
                        tg.create_task(self._feed(hub.esc_info, self._on_esc_info)),
                        tg.create_task(self._feed(hub.kinematics, self._on_kinematics)),
                        tg.create_task(self._feed(hub.home, self._on_home)),
                        tg.create_task(self._watchdog_pings()),
                    ]
                    try:
                        await self._main(stop)
                    finally:
                        for t in helpers:
                            t.cancel()
        finally:
            warm_up.cancel()
            if self._own_pool and self._pool is not None:
                self._pool.shutdown(wait=False, cancel_futures=True)
            self._notifier.stopping()
        return self.result

    async def _watchdog_pings(self) -> None:
        interval = self._notifier.watchdog_interval_s
        if interval is None:
            return
        while True:
            self._notifier.watchdog()
            await asyncio.sleep(interval)

    async def _feed(self, topic: Topic[T], handle: Callable[[T, float], None]) -> None:
        seq = 0
        while True:
            stamped = await topic.next_after(seq, 1.0)
            if stamped is None:
                continue
            seq = stamped.seq
            handle(stamped.value, stamped.t_s - self._t0)

    def _on_actuators(self, value: ActuatorOutputs, t_s: float) -> None:
        sample = self._adapter.actuator_outputs(value, t_s)
        if sample is not None:
            self._detector.update_actuators(sample)
            self._record.write("actuator_outputs", t_s, active=value.active, actuator=list(value.actuator))

    def _on_esc_status(self, value: RawMessage, t_s: float) -> None:
        fields = self._adapter.parse_fields("esc_status", value.fields_json, "ESC_STATUS")
        sample = None if fields is None else self._adapter.esc_status_fields(fields, t_s)
        if sample is not None:
            self._detector.update_esc(sample)
            self._record.write("esc_status", t_s, fields=dict(fields or {}))

    def _on_esc_info(self, value: RawMessage, t_s: float) -> None:
        fields = self._adapter.parse_fields("esc_info", value.fields_json, "ESC_INFO")
        sample = None if fields is None else self._adapter.esc_info_fields(fields, t_s)
        if sample is not None:
            self._detector.update_esc_info(sample)
            self._record.write("esc_info", t_s, fields=dict(fields or {}))

    def _on_home(self, home: HomePosition, t_s: float) -> None:
        self._home_lat_lon = (home.lat_deg, home.lon_deg)

    def _on_kinematics(self, k: Kinematics, t_s: float) -> None:
        att = self.hub.attitude.value
        self._record.write(
            "telemetry", t_s, position_ned_m=list(k.position_ned_m), velocity_ned_mps=list(k.velocity_ned_mps),
            euler_ned_rad=list(att.euler_ned_rad) if att is not None else None,
        )

    # ----------------------------------------------------------------------------------------- sequence
    async def _main(self, stop: asyncio.Event) -> None:
        # lets a reader line this record up with other clocks (the service's own clock is monotonic)
        self._record.write("event", self.now(), what="start", wall_time_s=time.time() - self.now())
        await self._preflight()
        self._notifier.ready("monitoring")
        handled: tuple[float, ...] = (1.0,) * len(self.vehicle.yaw_sign)
        while not stop.is_set():
            report = await self._monitor(stop, handled)
            if report is None:
                return
            handled = planning_limits(report)
            try:
                finished = await self._act(report, stop)
            except FallbackError as fb:
                await self._fallback(fb)
                return
            if finished:
                return

    async def _preflight(self) -> None:
        """Read the parameters the service relies on and warn where PX4 would fight it."""
        link = self.link
        try:
            self._hover_thrust = float(np.clip(await link.get_param("MPC_THR_HOVER"), 0.1, 0.8))
            loss_t = await link.get_param("COM_OF_LOSS_T")
            action = int(await link.get_param("COM_OBL_RC_ACT"))
            act_fail = int(await link.get_param("COM_ACT_FAIL_ACT"))
        except LinkError as e:
            log.warning("could not read PX4 parameters (%s); using defaults", e)
            return
        self._offboard_loss_action = action
        if action not in SAFE_OFFBOARD_LOSS_ACTIONS:
            log.warning(
                "COM_OBL_RC_ACT=%d: on offboard loss PX4 would switch to a manual-pilot mode; a companion without "
                "RC needs 4 (Land)", action,
            )
        if act_fail != 0:
            log.warning("COM_ACT_FAIL_ACT=%d: PX4 will take over on its own motor-failure flag", act_fail)
        log.info("PX4: MPC_THR_HOVER=%.2f COM_OF_LOSS_T=%.1f s COM_OBL_RC_ACT=%d", self._hover_thrust, loss_t, action)
        self._record.write("event", self.now(), what="preflight", hover_thrust=self._hover_thrust,
                           offboard_loss_s=loss_t, offboard_loss_action=action, actuator_failure_action=act_fail)
        await link.request_rates(self.cfg.setpoints.rate_hz, self.cfg.setpoints.rate_hz)

    def _airborne(self) -> bool:
        st, kin = self.hub.status.value, self.hub.kinematics.value
        if st is None or kin is None or not st.armed or not st.in_air:
            return False
        return -kin.position_ned_m[2] >= self.cfg.safety.min_altitude_to_act_m

    def _acting_report(self) -> DetectionReport | None:
        report = self._detector.report(self.now())
        c = self.cfg.detection
        weak = [m for m in report.motors if m.kind in ("degraded", "failed")
                and m.limit_estimate < c.act_below_e and m.confidence >= c.min_confidence]
        return report if weak else None

    async def _monitor(self, stop: asyncio.Event, handled: tuple[float, ...]) -> DetectionReport | None:
        """Wait for an airborne vehicle with a fault worth acting on (worse than one already handled)."""
        while not stop.is_set():
            report = self._acting_report() if self._airborne() else None
            if report is not None and worse(planning_limits(report), handled):
                self.result.report = report
                self.result.detected_s = self.now()
                self._record.write("report", self.now(), report=report.to_dict())
                return report
            try:
                async with asyncio.timeout(TICK_S):
                    await stop.wait()
            except TimeoutError:
                pass
        return None

    async def _act(self, report: DetectionReport, stop: asyncio.Event) -> bool:
        """DEGRADED -> PLAN -> (dry run: MONITOR) or ENGAGE -> TRACK -> TOUCHDOWN -> DONE."""
        limits = planning_limits(report)
        self.machine.go(State.DEGRADED, f"motors {list(report.degraded_motors)} limits {[round(e, 2) for e in limits]}")
        decision = self._yaw_decision(limits)
        if not self.cfg.dry_run:
            await self._relax_yaw(decision)
        report = await self._settled_report(report)
        limits = planning_limits(report)
        decision = self._yaw_decision(limits)
        if not self.cfg.dry_run:
            await self._relax_yaw(decision)
        self.result.yaw_level = decision.level.value
        self.machine.go(State.PLAN, f"limits {[round(e, 2) for e in limits]}: {decision.reason}")
        landing = await self._plan(limits, decision)
        plan = landing.plan
        if self.cfg.dry_run:
            self.machine.go(State.MONITOR, f"dry run: would fly a {plan.landing_time_s:.1f} s landing")
            self.result.outcome = "dry_run"
            return False
        self.machine.go(State.ENGAGE, f"plan to {plan.request.target_m} in {plan.landing_time_s:.1f} s")
        await self._fly(landing, decision, stop)
        return True

    async def _settled_report(self, report: DetectionReport) -> DetectionReport:
        """Give the estimate a moment to narrow: at the trip a slowing rotor fits several hypotheses.

        Waits at most ``detection.settle_s`` (the vehicle may be sinking) for every weak motor's interval to be
        narrower than ``detection.max_interval``; the conservative end of the latest interval is planned with.
        """
        deadline = self._clock() + self.cfg.detection.settle_s
        while True:
            if sharp(report, self.cfg.detection.max_interval) or self._clock() >= deadline:
                break
            await asyncio.sleep(TICK_S / 2)
            report = self._detector.report(self.now())
        self.result.report = report
        self._record.write("report", self.now(), report=report.to_dict())
        return report

    def _yaw_decision(self, limits: tuple[float, ...]) -> YawDecision:
        if not self.cfg.yaw_relaxation.enabled:
            env = compute_envelope(self.vehicle, limits, "held")
            return YawDecision(YawLevel.NONE, env.max_thrust_n, "yaw relaxation disabled in the config")
        return choose_level(self.vehicle, limits, self.cfg.yaw_relaxation.min_margin)

    async def _relax_yaw(self, decision: YawDecision) -> None:
        changes = param_changes(decision.level)
        for name, value in changes.items():
            if name in self._changed_params:
                continue
            old = await self.link.get_param(name)
            await self.link.set_param(name, value)
            self._changed_params[name] = old
            log.warning("set %s: %g -> %g", name, old, value)
            self._record.write("param", self.now(), name=name, old=old, new=value)
        if changes:
            # No waiting for PX4's rate controller to pick the change up (~1 s on PX4): every second in PX4's own
            # mode costs 2-4 m of sink with a weak motor; the tracker's feedback covers the transition.
            self.result.params_restored = False

    async def _restore_params(self) -> None:
        for name, old in list(self._changed_params.items()):
            try:
                await self.link.set_param(name, old)
            except LinkError as e:
                log.error("could not restore %s to %g: %s", name, old, e)
                continue
            log.warning("restored %s to %g", name, old)
            self._record.write("param", self.now(), name=name, old=None, new=old, restored=True)
            del self._changed_params[name]
        self.result.params_restored = not self._changed_params

    # ----------------------------------------------------------------------------------------- planning
    def _state_enu(self) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
        kin, att = self.hub.kinematics.value, self.hub.attitude.value
        if kin is None or att is None:
            raise FallbackError("no position or attitude estimate to plan from")
        p = frames.ned_to_enu(kin.position_ned_m)
        v = frames.ned_to_enu(kin.velocity_ned_mps)
        yaw_enu = float(frames.euler_ned_to_enu(att.euler_ned_rad)[2])
        return (float(p[0]), float(p[1]), float(p[2])), (float(v[0]), float(v[1]), float(v[2])), yaw_enu

    async def _plan(self, limits: tuple[float, ...], decision: YawDecision) -> Landing:
        """Plan with the conservative limits, else with the point estimates if those differ and can land."""
        estimate = estimated_limits(self.result.report) if self.result.report is not None else limits
        estimate = tuple(min(max(a, b), 1.0) for a, b in zip(estimate, limits, strict=True))
        try:
            return await self._plan_with(limits, decision, estimate)
        except FallbackError:
            if estimate == limits:
                raise
            log.warning("no landing with the conservative limits %s; planning with the estimates %s", limits, estimate)
            return await self._plan_with(estimate, decision, estimate)

    async def _plan_with(
        self, limits: tuple[float, ...], decision: YawDecision, estimate: tuple[float, ...]
    ) -> Landing:
        """Plan to the best-ranked sites (at most three) in the worker process; keep the cheapest feasible, or
        land below when none is."""
        yaw_mode = decision.yaw_mode
        envelope = compute_envelope(self.vehicle, limits, yaw_mode)
        ceiling = max(envelope.max_thrust_n, compute_envelope(self.vehicle, estimate, yaw_mode).max_thrust_n)
        kin = self.hub.kinematics.value
        if kin is None:
            raise FallbackError("no position estimate to plan from")
        configured = resolve_sites(self.cfg.landing_sites, self._home_lat_lon)
        if envelope.thrust_margin < self.cfg.safety.min_transit_margin:
            # Too little thrust beyond hover to tilt, brake and keep attitude authority on a transit: land below.
            log.warning("thrust margin %.2f < %.2f: landing below instead of at a configured site",
                        envelope.thrust_margin, self.cfg.safety.min_transit_margin)
            configured = []
        sites = landing_candidates(configured, kin.position_ned_m, self.cfg.planner.cost, envelope, self.vehicle)
        best: Landing | None = None
        t_start = self._clock()
        for site in sites:
            if best is not None and (site is sites[-1] or self._clock() - t_start > self.cfg.planner.deadline_s):
                break
            sampled_at = self.now()
            plan = await self._plan_to(site, limits, yaw_mode, envelope)
            if plan.feasible and (best is None or plan.cost < best.plan.cost):
                best = Landing(plan, envelope, sampled_at, -site.position_ned_m[2], ceiling)
        self.result.planning_time_s = self._clock() - t_start
        if best is None:
            raise FallbackError("planner: no feasible landing plan to any site")
        self.result.plan = best.plan
        self.result.plan_start_s = best.sampled_at_s
        self._record.write("plan", self.now(), plan=plan_to_dict(best.plan))
        return best

    def _tuning(self, envelope: Envelope) -> PlannerTuning:
        """The tracker needs thrust beyond the plan's to correct drift (and, with yaw torque, to keep the healthy
        pair out of saturation): plans use ``planner.thrust_fraction`` of the envelope's thrust, or as much more
        (up to the planner's own 95 %) as it takes to keep 5 % above hover on a marginal vehicle."""
        need = 1.05 * self.vehicle.weight_n / max(envelope.max_thrust_n, 1e-9)
        return PlannerTuning(thrust_margin=min(0.95, max(self.cfg.planner.thrust_fraction, need)))

    async def _plan_to(self, site: Site, limits: tuple[float, ...], yaw_mode: YawMode, envelope: Envelope) -> Plan:
        start, velocity, yaw = self._state_enu()
        target = frames.ned_to_enu(site.position_ned_m)
        # the plan ends above the site; the tracker flies the last metres slowly (PX4's EKF is noisy there)
        hover_z = float(target[2]) + self.cfg.tracking.final_descent_height_m
        request = PlanRequest(
            start_m=(start[0], start[1], max(start[2], hover_z)),
            target_m=(float(target[0]), float(target[1]), hover_z),
            start_velocity_mps=velocity, start_yaw_rad=yaw, cost=self.cfg.planner.cost,
            algorithm=self.cfg.planner.algorithm, strategy="horizon",
            motor_limits=(limits[0], limits[1], limits[2], limits[3]),
            yaw_mode=yaw_mode,
            seed=self.cfg.planner.seed, deadline_s=self.cfg.planner.deadline_s,
        )
        tuning = self._tuning(envelope)
        loop = asyncio.get_running_loop()
        try:
            async with asyncio.timeout(self.cfg.planner.deadline_s + 2.0):
                plan = await loop.run_in_executor(self._pool, _plan_in_worker, self.vehicle, request, tuning)
        except TimeoutError:
            raise FallbackError(f"planner missed its deadline ({self.cfg.planner.deadline_s} s)") from None
        log.info("plan to %s: feasible=%s cost=%.2f (%d evaluations)", site.name, plan.feasible, plan.cost,
                 plan.stats.evaluations)
        return plan

    # ----------------------------------------------------------------------------------------- flying
    async def _fly(self, landing: Landing, decision: YawDecision, stop: asyncio.Event) -> None:
        flight = _Flight(self, landing, decision)
        streamer = SetpointStreamer(self.link.send_setpoint, self.cfg.setpoints.rate_hz,
                                    self.cfg.setpoints.max_age_s, self._clock)
        stream_stop = asyncio.Event()
        stream = asyncio.create_task(streamer.run(flight.setpoint, stream_stop))
        try:
            await self._engage(stream)
            self.result.engaged_s = self.now()
            self.machine.go(State.TRACK, "offboard engaged")
            await self._track(flight, stream, stop)
            self.machine.go(State.TOUCHDOWN, "ground contact")
            self.result.touchdown_s = self.now()
            flight.touching_down = True
            await asyncio.sleep(0.4)  # a few idle-thrust setpoints so the land detector settles
        finally:
            stream_stop.set()
            with_exc = await asyncio.gather(stream, return_exceptions=True)
            self.result.setpoints_sent = streamer.stats.sent
            self.result.setpoint_interval_p50_s = streamer.stats.percentile(50)
            self.result.setpoint_interval_p99_s = streamer.stats.percentile(99)
            self.result.max_setpoint_tilt_rad = flight.max_tilt_rad
            if isinstance(with_exc[0], BaseException) and not isinstance(with_exc[0], asyncio.CancelledError):
                log.error("setpoint stream ended with %s", with_exc[0])
        await self._finish_landing()

    async def _engage(self, stream: asyncio.Task[None]) -> None:
        """Setpoints first (PX4 needs them streaming), then OFFBOARD, then wait for the heartbeat to show it."""
        await asyncio.sleep(0.25)
        if stream.done():
            raise FallbackError(f"setpoint stream failed before engaging: {stream.exception()}")
        try:
            await self.link.start_offboard()
        except LinkError as e:
            raise FallbackError(f"offboard rejected: {e}") from None
        ok = await self.hub.status.wait_for(lambda s: s.flight_mode == "OFFBOARD", 2.0)
        if ok is None:
            raise FallbackError("offboard accepted but PX4 never reported OFFBOARD")

    async def _track(self, flight: _Flight, stream: asyncio.Task[None], stop: asyncio.Event) -> None:
        """Watch the flight until touchdown; raise FallbackError on anything wrong."""
        cfg = self.cfg
        replan: asyncio.Task[Landing] | None = None
        while True:
            if stop.is_set():
                raise FallbackError("shutdown requested while flying")
            if stream.done():
                exc = stream.exception()
                raise FallbackError(f"setpoint stream stopped: {exc}" if exc else "setpoint stream stopped")
            status = self.hub.status.value
            if status is not None and status.flight_mode != "OFFBOARD":
                raise FallbackError(f"pilot or PX4 switched to {status.flight_mode}", stand_down=True)
            if self.hub.kinematics.age_s() > cfg.connection.link_lost_s:
                raise FallbackError(f"link lost: no position for {self.hub.kinematics.age_s():.1f} s")
            ts = flight.status
            if ts is not None:
                if ts.position_error_m > cfg.tracking.abort_error_m:
                    raise FallbackError(f"tracking diverged: {ts.position_error_m:.1f} m off the plan")
                if self._touched_down(ts, status, flight.ground_z_m):
                    return
            new_fault = self._new_fault(flight.limits)
            need_replan = new_fault is not None or (
                ts is not None and ts.position_error_m > cfg.tracking.replan_error_m and not ts.final_descent
            )
            if replan is None and need_replan:
                limits = new_fault or flight.limits
                decision = self._yaw_decision(limits)
                await self._relax_yaw(decision)
                flight.limits = limits
                flight.decision = decision
                log.warning("replanning: %s", "new fault" if new_fault else "tracking error")
                replan = asyncio.create_task(self._plan(limits, decision))
            if replan is not None and replan.done():
                exc = replan.exception()
                if isinstance(exc, FallbackError):
                    # PX4's LAND would do worse with these motors than the current plan inside the new envelope
                    log.error("replan failed (%s): continuing the current plan within the new envelope", exc)
                    self._record.write("event", self.now(), what="replan_failed", reason=str(exc))
                    flight.limit_envelope(compute_envelope(self.vehicle, flight.limits, flight.yaw_mode))
                    self.result.replans_failed += 1
                elif exc is not None:
                    raise exc
                else:
                    flight.switch(replan.result())
                    self.result.replans += 1
                replan = None
            await asyncio.sleep(TICK_S)

    def _new_fault(self, limits: tuple[float, ...]) -> tuple[float, ...] | None:
        """Limits worse than those flown with, once the estimate behind them is sharp; else None."""
        report = self._acting_report()
        if report is None:
            return None
        if not sharp(report, self.cfg.detection.max_interval):
            return None
        new = planning_limits(report)
        if worse(new, limits):
            self.result.report = report
            merged = tuple(min(n, old) for n, old in zip(new, limits, strict=True))
            self._record.write("report", self.now(), report=report.to_dict())
            return merged
        return None

    def _touched_down(self, ts: TrackingStatus, status: FlightStatus | None, ground_z_m: float) -> bool:
        if not ts.final_descent:
            return False
        if status is not None and status.landed_state == "ON_GROUND":
            return True
        kin = self.hub.kinematics.value
        if kin is None:
            return False
        height = -kin.position_ned_m[2] - ground_z_m
        return height < 0.08 and abs(kin.velocity_ned_mps[2]) < 0.1

    async def _finish_landing(self) -> None:
        """On the ground: PX4 LAND (it disarms on the ground), wait for disarm, restore parameters."""
        try:
            await self.link.land()
        except LinkError as e:
            log.warning("LAND after touchdown not accepted (%s)", e)
        disarmed = await self.hub.status.wait_for(lambda s: not s.armed, 15.0)
        if disarmed is None:
            log.warning("vehicle still armed 15 s after touchdown")
        await self._restore_params()
        self.result.outcome = "landed"
        self.machine.go(State.DONE, "landed and disarmed" if disarmed else "landed (still armed)")

    async def _fallback(self, fb: FallbackError) -> None:
        """Hand the vehicle to PX4: LAND (or Hold), or nothing at all if the pilot took over; then restore."""
        self.machine.go(State.FALLBACK, fb.reason)
        self.result.reason = fb.reason
        self.result.outcome = "stood_down" if fb.stand_down else "fallback"
        if not fb.stand_down:
            try:
                await (self.link.land() if self.cfg.safety.fallback == "land" else self.link.hold())
            except LinkError as e:
                # a dead link: PX4's own offboard-loss failsafe (COM_OBL_RC_ACT) takes over, setpoints stopped
                log.error("fallback command failed (%s); PX4's offboard-loss failsafe will act", e)
        disarmed = await self.hub.status.wait_for(lambda s: not s.armed, 120.0)
        await self._restore_params()
        self.machine.go(State.DONE, "disarmed" if disarmed else "gave up waiting for disarm")


class _Flight:
    """The active landing: current plan, tracker, yaw torque, and the setpoint function the streamer calls."""

    def __init__(self, svc: CompanionService, landing: Landing, decision: YawDecision) -> None:
        self._svc = svc
        self.limits: tuple[float, ...] = landing.plan.request.motor_limits
        self.decision = decision
        self.status: TrackingStatus | None = None
        self.touching_down = False
        self.max_tilt_rad = 0.0
        self._last_t: float | None = None
        self._sizer: YawTorqueSizer | None = None
        self._tracker: Tracker
        self._plan_t0 = 0.0
        self.switch(landing, hover_thrust=svc._hover_thrust)

    def switch(self, landing: Landing, hover_thrust: float | None = None) -> None:
        """Follow a new plan; its t = 0 is when its start state was sampled."""
        tr = landing.plan.trajectory
        ref = Reference.from_states(tr.t_s, tr.position_m, tr.velocity_mps, tr.euler_rad, tr.thrust_n,
                                    self._svc.vehicle)
        hover = hover_thrust if hover_thrust is not None else self._tracker.hover_thrust
        self._sizer = None
        if self.decision.level is YawLevel.TORQUE:
            weak = int(np.argmin(self.limits)) + 1
            self._sizer = YawTorqueSizer(self._svc.vehicle, weak, float(min(self.limits)))
        self._tracker = Tracker(
            self._svc.vehicle, landing.envelope, ref, hover, self._svc._gains, ground_z_m=landing.ground_z_m,
            max_thrust_n=landing.thrust_ceiling_n,
            max_thrust_norm=1.0 if self._sizer is None else self._sizer.max_collective,
        )
        self.ground_z_m = landing.ground_z_m
        self._plan_t0 = landing.sampled_at_s

    @property
    def yaw_mode(self) -> YawMode:
        return self.decision.yaw_mode

    def limit_envelope(self, envelope: Envelope) -> None:
        self._tracker.set_envelope(envelope)

    def setpoint(self, _t_stream_s: float) -> AttitudeSetpoint | None:
        hub = self._svc.hub
        kin, att = hub.kinematics.value, hub.attitude.value
        if kin is None or att is None:
            return None
        now = self._svc.now()
        dt = 0.0 if self._last_t is None else now - self._last_t
        self._last_t = now
        sp, self.status = self._tracker.update(
            now - self._plan_t0, np.asarray(kin.position_ned_m), np.asarray(kin.velocity_ned_mps), att.euler_ned_rad[2]
        )
        if self.touching_down:
            sp = dataclasses.replace(sp, roll_rad=0.0, pitch_rad=0.0, thrust=0.05)
        if self._sizer is not None:
            sp = dataclasses.replace(sp, yaw_torque=self._sizer.update(sp.thrust, dt))
        self.max_tilt_rad = max(self.max_tilt_rad, math.acos(math.cos(sp.roll_rad) * math.cos(sp.pitch_rad)))
        self._svc._record.write(
            "setpoint", now, roll_rad=sp.roll_rad, pitch_rad=sp.pitch_rad, yaw_rad=sp.yaw_rad, thrust=sp.thrust,
            yaw_torque=sp.yaw_torque, reference_enu_m=list(self.status.reference_m),
            position_error_m=self.status.position_error_m, hover_thrust=self.status.hover_thrust,
        )
        return sp
