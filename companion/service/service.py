"""The companion service: watch, detect, arrest the sink, plan, fly the landing offboard, hand back safely.

One ``TaskGroup`` wires it: the link's stream consumers, the detector feeders, the watchdog pinger and the
decision sequence. The link comes through a :class:`~companion.service.link.Connector` (MAVSDK by default), so a
scripted or in-process link drives the same code in tests and campaigns.

The sequence, in one place (:meth:`CompanionService._act`)::

    MONITOR --fault--> DEGRADED: yaw relaxation + a hold setpoint at the envelope's limits, streaming at once
            --------> ENGAGE: OFFBOARD requested within a few setpoints of the detection
            --------> PLAN: the estimate settles and the landing is planned from the measured state, while flying
            --------> TRACK: the plan is flown (replans in flight), contact detected from the vehicle's motion
            --------> TOUCHDOWN: idle thrust, LAND (disarms on the ground), parameters restored -> DONE

Every way out after MONITOR -- a fallback decision, a link error, a dead planner worker, a bug -- ends in
:meth:`CompanionService._fallback` (PX4's LAND or the configured action, reason recorded, parameters restored),
except a pilot's mode change, which stands down at once without commanding anything.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import math
import time
from collections.abc import Awaitable, Callable
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass, field
from typing import TypeVar

from companion.calibration import Calibration
from companion.control.touchdown import ContactConfig
from companion.control.tracker import TrackerGains
from companion.control.yaw import YawDecision, YawLevel, choose_level, param_changes
from companion.detect import DetectionReport, DetectorConfig, MotorDetector, MotorReport, TelemetryAdapter
from companion.envelope import compute_envelope
from companion.errors import InputError, LinkError
from companion.planner import Plan, plan_to_dict
from companion.planner.zones import zones_from_config
from companion.profile import Vehicle
from companion.service.calibrated import REFRESH_S, CalibratedVehicle
from companion.service.config import ServiceConfig
from companion.service.flight import CONTINUE as CONTINUE_VERDICT
from companion.service.flight import STALE_FOR_DECISIONS_S, ActiveFlight, FlightSpec, WatchInputs, verdict
from companion.service.hub import TelemetryHub
from companion.service.landing import (
    FallbackError,
    Landing,
    LandingPlanner,
    StartState,
    estimated_limits,
    no_plan_descent_speed,
    planning_limits,
    process_pool,
    sharp,
)
from companion.service.link import Connector, Link
from companion.service.machine import State, StateMachine, Transition
from companion.service.monitoring import SampleFeeds
from companion.service.notify import SystemdNotifier
from companion.service.params import ParamGuard
from companion.service.px4_settings import Px4Settings, read_px4_settings
from companion.service.record import FlightRecord
from companion.service.sites import resolve_sites
from companion.service.streamer import SetpointStreamer

log = logging.getLogger(__name__)
T = TypeVar("T")


TICK_S = 0.05  # the decision loop's period
# monitoring a vehicle the detector finds healthy, the loop sleeps until the evidence turns (the feeds wake it) or
# this long (the calibration's refresh period): 20 wakeups a second fewer, and a fault acted on without a tick's wait
IDLE_CHECK_S = REFRESH_S
SETTLE_POLL_S = 0.025
# Offboard-loss actions that leave a companion without RC in trouble (0 Position, 1 Altitude, 2 Manual ...).
# the fallback's own command: a vehicle found in it (or in PX4's offboard-loss failsafe mode) when the link returns
# is still PX4's automatic handling, not a pilot's choice
FALLBACK_MODES = {"land": "LAND", "hold": "HOLD"}
MAX_RESUMES = 3  # link-loss fallbacks resumed per landing; a link flapping more often leaves it to PX4
HOLDING_SINK_MPS = 0.5  # the hold keeps the vehicle: waiting for a sharper estimate costs no height
PARAM_REFRESH_S = 30.0  # re-read the PX4 parameters the service relies on this often while monitoring
ENGAGE_MIN_SETPOINTS = 2  # PX4 wants setpoints streaming before OFFBOARD
ENGAGE_STREAM_TIMEOUT_S = 0.5
OFFBOARD_CONFIRM_S = 2.5  # PX4 must report OFFBOARD within this after accepting it (its heartbeat is 1 Hz)
CONTACT_IDLE_S = 0.3  # idle setpoints after contact before LAND (PX4's land detector sees low thrust)
DISARM_AFTER_TOUCHDOWN_S = 15.0
FALLBACK_DISARM_WAIT_S = 120.0
MAX_DIVERGED_REPLANS = 3  # divergence replans (sites, then below) flown in turn before handing over to PX4
REENGAGE_RETRY_S = 1.5  # a re-engage request not yet shown by a heartbeat is not repeated sooner
REENGAGE_WINDOW_S = 3.0  # a mode change seen this soon after the link came back was PX4's offboard-loss failsafe
WORSE_BY = 0.05  # a motor estimate must drop this much below the handled one to count as a new fault
PX4_HOLD_MARGIN = 1.05  # PX4's own LAND needs this x weight with yaw held to hold a weak vehicle
STOP_POLL_S = 0.5  # how often a wait for disarm looks for a stop request
MIN_STOP_DISARM_WAIT_S = 1.0  # a wait for disarm after a stop request, however late, gives PX4 this long
STOP_MARGIN_S = 15.0  # of the stop budget kept for LAND, disarm and restoring parameters


async def _first_set(events: tuple[asyncio.Event, ...], timeout_s: float) -> None:
    """Until one of ``events`` is set, or ``timeout_s``."""
    waiters = [asyncio.ensure_future(e.wait()) for e in events]
    try:
        await asyncio.wait(waiters, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for w in waiters:
            w.cancel()
        await asyncio.gather(*waiters, return_exceptions=True)


def motor_summary(report: DetectionReport | None) -> str:
    """The motors in one short string for a status line: ``ok`` or the estimated speed fraction."""
    if report is None:
        return "-"
    return " ".join("ok" if m.kind == "healthy" else f"{m.limit_estimate:.2f}" for m in report.motors)


def worse(new: tuple[float, ...], old: tuple[float, ...]) -> bool:
    return any(n < o - WORSE_BY for n, o in zip(new, old, strict=True))


@dataclass
class ServiceResult:
    """What happened, for the demo's summary and for tests (times on the service's clock)."""

    outcome: str = "idle"  # idle (no fault), landed, fallback, stood_down, dry_run, aborted
    reason: str = ""
    transitions: list[Transition] = field(default_factory=list)
    report: DetectionReport | None = None
    calibration: Calibration | None = None  # the vehicle as measured before the fault (None: none yet)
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
    contact_cue: str | None = None  # how the contact was recognised: stall, impact, upset
    contact_vertical_speed_mps: float | None = None  # the service's estimate at contact
    contact_horizontal_speed_mps: float | None = None
    crash: bool = False
    reengaged: int = 0  # times offboard was taken back after PX4's offboard-loss failsafe
    rejected_samples: dict[str, int] = field(default_factory=dict)
    error: str | None = None  # an unexpected exception that ended the run (it still ended in the fallback)


@dataclass
class _HeldWatch:
    """What the service saw while holding the vehicle before the plan."""

    mode_before: str  # PX4's mode when the service asked for OFFBOARD
    offboard_seen: bool = False


@dataclass
class _Watch:
    """What the watch loop of a landing remembers from tick to tick."""

    replan: asyncio.Task[Landing] | None = None
    link_lost_since: float | None = None
    link_back_at: float | None = None
    offboard_seen: bool = False
    after_divergence: bool = False  # the pending replan follows a tracking divergence
    diverged_replans: int = 0
    planless: bool = False  # flying straight down without a plan: tracking errors replan nothing
    contact_watch: asyncio.Task[None] | None = None  # the link raising the IMU rate (the touchdown near)


def mavsdk_connector(cfg: ServiceConfig, clock: Callable[[], float]) -> Connector:
    """The production link: PX4 through MAVSDK at ``cfg.connection.url``."""

    def connect(hub: TelemetryHub) -> AbstractAsyncContextManager[Link]:
        from companion.service.mavsdk_link import MavsdkLink

        c = cfg.connection
        return MavsdkLink(c.url, hub, c.autopilot_timeout_s, clock, exclusive=c.exclusive)

    return connect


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
        connect: Connector | None = None,
    ) -> None:
        self.cfg = cfg
        self.vehicle = vehicle
        self._clock = clock
        self._t0 = clock()
        self._notifier = notifier or SystemdNotifier({})
        self._record = record or FlightRecord(None)
        self._detector = MotorDetector(vehicle, detector_config or DetectorConfig())
        self._calibrated = CalibratedVehicle(vehicle, cfg.calibration, self._record, self.now)
        t = cfg.tracking
        self._gains = tracker_gains or TrackerGains(
            final_descent_height_m=t.final_descent_height_m, final_descent_speed_mps=t.final_descent_speed_mps,
            final_horizontal_speed_mps=t.final_horizontal_speed_mps, altitude_error_m=t.altitude_error_m,
        )
        self._pool = planner_pool
        self._connect = connect or mavsdk_connector(cfg, clock)

        self.result = ServiceResult()
        self.machine = StateMachine(self.now, self._on_transition)
        self._px4 = Px4Settings()  # until read
        self._can_hold: dict[tuple[Vehicle, tuple[float, ...]], bool] = {}  # see _px4_can_hold
        self._link: Link | None = None
        self._hub: TelemetryHub | None = None
        self._feeds: SampleFeeds | None = None
        self._params: ParamGuard | None = None
        self._planner: LandingPlanner | None = None
        self._stop_requested_at: float | None = None
        self._reengage_requested_at = -math.inf
        self._resumes = 0
        self._ground_z_m = 0.0  # the ground level of the latest landing flown (home's until a plan names a site)

    # ----------------------------------------------------------------------------------------- plumbing
    def now(self) -> float:
        """Seconds since the service started, on its (injected) clock: the time base of results and records."""
        return self._clock() - self._t0

    def _on_transition(self, tr: Transition) -> None:
        self.result.transitions.append(tr)
        self._record.write("state", tr.t_s, old=tr.old.value, new=tr.new.value, reason=tr.reason)
        self._notifier.status(f"{tr.new.value}: {tr.reason}")

    def status_line(self) -> str:
        """One line for an operator: the state, PX4's altitude and sink estimate, the motor estimates."""
        hub = self._hub
        kin = None if hub is None else hub.kinematics.value
        alt = "    -" if kin is None else f"{-kin.position_ned_m[2]:5.1f}"
        sink = "    -" if kin is None else f"{kin.velocity_ned_mps[2]:5.2f}"
        motors = motor_summary(self.result.report)
        return f"t={self.now():7.1f} s  {self.machine.state.value:<9} alt {alt} m  sink {sink} m/s  motors {motors}"

    @property
    def link(self) -> Link:
        assert self._link is not None, "service not running"
        return self._link

    @property
    def hub(self) -> TelemetryHub:
        assert self._hub is not None, "service not running"
        return self._hub

    @property
    def feeds(self) -> SampleFeeds:
        assert self._feeds is not None, "service not running"
        return self._feeds

    @property
    def params(self) -> ParamGuard:
        assert self._params is not None, "service not running"
        return self._params

    @property
    def planner(self) -> LandingPlanner:
        assert self._planner is not None, "service not running"
        return self._planner

    async def run(self, stop: asyncio.Event) -> ServiceResult:
        """Connect, then monitor and act until ``stop`` is set or a landing has finished."""
        hub = TelemetryHub.create(self._clock)
        self._hub = hub
        self._feeds = SampleFeeds(hub, self._detector, TelemetryAdapter(self.vehicle), self._calibrated, self._record,
                                  self.cfg.detection, self._clock, self._t0, 1.0 / self.cfg.setpoints.rate_hz)
        self._suspected = asyncio.Event()
        self._feeds.on_suspicion = self._suspected.set
        own_pool = self._pool is None
        pool = self._pool or process_pool()
        self._planner = LandingPlanner(self.cfg, self.vehicle, self.now, self._clock, pool)
        warm_up = self._planner.warm_up()
        try:
            async with self._connect(hub) as link:
                self._link = link
                link.pace_evidence(self._feeds.evidence_pace)
                self._params = ParamGuard(link, self._record, self.now)
                try:
                    await self._supervised(link, hub, stop)
                except Exception as e:  # a helper task or the sequence itself failed: still end in a defined state
                    await self._emergency_exit(e)
        finally:
            warm_up.cancel()
            if own_pool:
                pool.shutdown(wait=False, cancel_futures=True)
            self.result.rejected_samples = hub.rejections()
            self._notifier.stopping()
        return self.result

    async def _supervised(self, link: Link, hub: TelemetryHub, stop: asyncio.Event) -> None:
        async with asyncio.TaskGroup() as tg:
            self.feeds.subscribe()
            helpers = [tg.create_task(c) for c in link.stream_coroutines()]
            helpers.append(tg.create_task(self._watchdog_pings()))
            try:
                await self._main(stop)
            finally:
                for t in helpers:
                    t.cancel()

    async def _emergency_exit(self, error: BaseException) -> None:
        """An exception escaped: log it, fall back if a landing was in progress, restore the parameters."""
        log.error("service failed: %r", error, exc_info=error)
        self.result.error = repr(error)
        state = self.machine.state
        if state not in (State.MONITOR, State.DONE, State.FALLBACK):
            await self._fallback(FallbackError(f"internal error: {error!r}"))
        elif self.params.changed:
            self.result.params_restored = await self.params.restore()
        if self.result.outcome == "idle":
            self.result.outcome = "aborted"
            self.result.reason = f"internal error: {error!r}"

    async def _watchdog_pings(self) -> None:
        interval = self._notifier.watchdog_interval_s
        if interval is None:
            return
        while True:
            self._notifier.watchdog()
            await asyncio.sleep(interval)

    # ----------------------------------------------------------------------------------------- sequence
    async def _main(self, stop: asyncio.Event) -> None:
        # lets a reader line this record up with other clocks (the service's own clock is monotonic)
        self._record.write("event", self.now(), what="start", wall_time_s=time.time() - self.now())
        await self._read_px4_params(first=True)
        await self.link.request_rates(self.cfg.setpoints.rate_hz, self.cfg.setpoints.rate_hz)
        self._notifier.ready("monitoring")
        log.info("monitoring %s (autopilot system %d)", self.vehicle.name, self.link.identity.system_id)
        handled: tuple[float, ...] = (1.0,) * len(self.vehicle.yaw_sign)
        while not stop.is_set():
            report = await self._monitor(stop, handled)
            if report is None:
                return
            handled = planning_limits(report)
            if await self._act_or_fall_back(report, stop):
                return

    async def _act_or_fall_back(self, report: DetectionReport, stop: asyncio.Event) -> bool:
        """:meth:`_act`, every exception ending in the fallback; a link-loss fallback may be resumed (the landing
        flown again from where the vehicle is) when the link returns. True when it ended the run."""
        resuming = False
        while True:
            try:
                return await (self._resume(stop) if resuming else self._act(report, stop))
            except FallbackError as fb:
                failure = fb
            except LinkError as e:
                failure = FallbackError(f"link error: {e}")
            except Exception as e:
                log.exception("unexpected error while acting")
                self.result.error = repr(e)
                failure = FallbackError(f"internal error: {e!r}")
            resuming = await self._fallback(failure, stop)
            if not resuming:
                return True

    async def _resume(self, stop: asyncio.Event) -> bool:
        """Fly the landing again after a link-loss fallback: hold where the vehicle is, then plan from there."""
        report = self._acting_report() or self.result.report
        assert report is not None  # a fallback only follows a detection
        limits = self._calibrated.limits(planning_limits(report))
        await self._fly(limits, self._yaw_decision(limits), report, stop)
        return True

    async def _read_px4_params(self, first: bool = False) -> None:
        """Read the parameters the service relies on; warn where PX4 would fight it (again every 30 s)."""
        try:
            px4 = await read_px4_settings(self.link)
        except LinkError as e:
            log.warning("could not read PX4 parameters (%s); using %s", e, "defaults" if first else "the last values")
            return
        try:  # the values to restore, read now so that relaxing yaw after a fault costs writes only
            await self.params.prefetch(param_changes(YawLevel.TORQUE))
        except LinkError as e:
            log.warning("could not read PX4's yaw parameters (%s); they will be read when needed", e)
        changed = first or px4 != self._px4
        self._px4 = px4
        if changed:
            for warning in px4.warnings():
                log.warning("%s", warning)
            log.info("PX4: MPC_THR_HOVER=%.2f COM_OF_LOSS_T=%.1f s COM_OBL_RC_ACT=%d", px4.hover_thrust,
                     px4.offboard_loss_s, px4.offboard_loss_action)
            self._record.write("event", self.now(), what="preflight" if first else "params_refreshed",
                               hover_thrust=px4.hover_thrust, offboard_loss_s=px4.offboard_loss_s,
                               offboard_loss_action=px4.offboard_loss_action,
                               actuator_failure_action=px4.actuator_failure_action)

    def _airborne(self) -> bool:
        st, kin = self.hub.status.value, self.hub.kinematics.value
        if st is None or kin is None or not st.armed or not st.in_air:
            return False
        return -kin.position_ned_m[2] >= self.cfg.safety.min_altitude_to_act_m

    def _acting_report(self) -> DetectionReport | None:
        if not self._detector.suspects_fault():  # every tick: a healthy vehicle costs no report
            return None
        report = self._detector.report(self.now())
        c = self.cfg.detection
        sinking = self.feeds.sinking()

        def acts(m: MotorReport) -> bool:
            if m.kind not in ("degraded", "failed") or m.limit_estimate >= c.act_below_e:
                return False
            corroborated = sinking and "rpm" not in m.evidence and m.confidence >= c.corroborated_confidence
            return m.confidence >= c.min_confidence or corroborated

        return report if any(acts(m) for m in report.motors) else None

    async def _monitor(self, stop: asyncio.Event, handled: tuple[float, ...]) -> DetectionReport | None:
        """Wait for an airborne vehicle with a fault worth acting on (worse than one already handled)."""
        refresh_at = self._clock() + PARAM_REFRESH_S
        refresh: asyncio.Task[None] | None = None
        try:
            while not stop.is_set():
                suspected = self._detector.suspects_fault()
                if not suspected:  # the vehicle's healthy flight only: the landing is planned with this estimate
                    self._calibrated.refresh()
                report = self._acting_report() if self._airborne() else None
                if report is not None and worse(planning_limits(report), handled):
                    self.result.calibration = self._calibrated.freeze(estimated_limits(report))
                    self.result.report = report
                    self.result.detected_s = self.now()
                    self._record.write("report", self.now(), report=report.to_dict())
                    log.warning("fault: motors %s below their speed (estimates %s)", list(report.degraded_motors),
                                [round(e, 2) for e in estimated_limits(report)])
                    return report
                if self._clock() >= refresh_at and (refresh is None or refresh.done()):
                    refresh_at = self._clock() + PARAM_REFRESH_S
                    refresh = asyncio.create_task(self._read_px4_params())
                if suspected:  # a fault in the making: decide every tick
                    await _first_set((stop,), TICK_S)
                else:  # a healthy vehicle: sleep until the evidence turns (the feeds say so) or a refresh is due
                    self._suspected.clear()
                    await _first_set((stop, self._suspected), IDLE_CHECK_S)
            return None
        finally:
            if refresh is not None and not refresh.done():
                refresh.cancel()

    def _yaw_decision(self, limits: tuple[float, ...]) -> YawDecision:
        if not self.cfg.yaw_relaxation.enabled:
            env = compute_envelope(self._calibrated.flown, limits, "held")
            return YawDecision(YawLevel.NONE, env.max_thrust_n, "yaw relaxation disabled in the config")
        return choose_level(self._calibrated.flown, limits, self.cfg.yaw_relaxation.min_margin)

    async def _relax_yaw(self, decision: YawDecision) -> None:
        """Set PX4's yaw parameters for the decision's level; a lower level than before reverts the extras."""
        changes = param_changes(decision.level)
        extra = self.params.changed_names - set(changes)
        if extra:
            await self.params.revert(extra)
        if changes:
            # No waiting for PX4's rate controller to pick the change up (~1 s on PX4): every second in PX4's own
            # mode costs metres of sink with a weak motor; the tracker's feedback covers the transition.
            self.result.params_restored = False
            await self.params.apply(changes)
        elif not self.params.changed:
            self.result.params_restored = True

    def _px4_can_hold(self, limits: tuple[float, ...]) -> bool:
        """Whether PX4's own LAND (yaw held) could hold this vehicle up: then handing over is a sane end (asked
        every watch tick: the answer is kept per vehicle and limits)."""
        key = (self._calibrated.flown, limits)
        can = self._can_hold.get(key)
        if can is None:
            can = compute_envelope(self._calibrated.flown, limits, "held").thrust_margin >= PX4_HOLD_MARGIN
            self._can_hold[key] = can
        return can

    def _holding(self) -> bool:
        kin = self.hub.kinematics.value
        return kin is not None and abs(kin.velocity_ned_mps[2]) < HOLDING_SINK_MPS

    async def _settled_report(self, report: DetectionReport, held: bool = False) -> DetectionReport:
        """Give the estimate a moment to narrow: at the trip a slowing rotor fits several hypotheses.

        Waits at most ``detection.settle_s`` for every weak motor's interval to be narrower than
        ``detection.max_interval``, and up to ``detection.settle_held_s`` while the hold setpoints keep the vehicle
        (``held``): a wide interval's conservative end would have the service spin a vehicle that did not need it.
        The conservative end of the latest interval is planned with.
        """
        c = self.cfg.detection
        start = self._clock()
        while not sharp(report, c.max_interval):
            waited = self._clock() - start
            if waited >= c.settle_s and not (held and waited < c.settle_held_s and self._holding()):
                break
            await asyncio.sleep(SETTLE_POLL_S)
            report = self._detector.report(self.now())
        self.result.report = report
        self._record.write("report", self.now(), report=report.to_dict())
        return report

    def _start_state(self) -> StartState:
        kin, att = self.hub.kinematics.value, self.hub.attitude.value
        if kin is None or att is None:
            raise FallbackError("no position or attitude estimate to plan from")
        return StartState.from_ned(kin.position_ned_m, kin.velocity_ned_mps, att.euler_ned_rad)

    async def _plan(
        self, limits: tuple[float, ...], decision: YawDecision, below: bool = False, below_allowed: bool = True
    ) -> Landing:
        estimate = estimated_limits(self.result.report) if self.result.report is not None else limits
        sites = [] if below else resolve_sites(self.cfg.landing_sites, self.feeds.home_lat_lon)
        try:
            zones = zones_from_config(self.cfg.keep_out, self.feeds.home_lat_lon)
        except InputError as e:  # geodetic zones but no home position yet: no plan may ignore them
            raise FallbackError(f"keep-out zones unusable: {e}") from None
        t_start = self._clock()
        landing = await self.planner.plan(self._calibrated.flown, limits, estimate, decision, self._start_state, sites,
                                          zones, below_allowed)
        self.result.planning_time_s = self._clock() - t_start
        self.result.plan = landing.plan
        self.result.plan_start_s = landing.sampled_at_s
        self._record.write("plan", self.now(), plan=plan_to_dict(landing.plan))
        return landing

    async def _act(self, report: DetectionReport, stop: asyncio.Event) -> bool:
        """The sequence after a detection; True when it ended the run (landed or fell back)."""
        limits = self._calibrated.limits(planning_limits(report))
        decision = self._yaw_decision(limits)
        self.machine.go(State.DEGRADED, f"motors {list(report.degraded_motors)} limits {[round(e, 2) for e in limits]}")
        if self.cfg.dry_run:
            report = await self._settled_report(report)
            limits = self._calibrated.limits(planning_limits(report))
            decision = self._yaw_decision(limits)
            self.result.yaw_level = decision.level.value
            self.machine.go(State.PLAN, f"limits {[round(e, 2) for e in limits]}: {decision.reason}")
            landing = await self._plan(limits, decision)
            self.machine.go(State.MONITOR, f"dry run: would fly a {landing.plan.landing_time_s:.1f} s landing")
            self.result.outcome = "dry_run"
            return False
        await self._fly(limits, decision, report, stop)
        return True

    # ----------------------------------------------------------------------------------------- flying
    def _contact_config(self) -> ContactConfig:
        t = self.cfg.tracking
        return ContactConfig(
            window_height_m=t.final_descent_height_m + t.altitude_error_m,
            floor_m=t.altitude_error_m,
            touchdown_limit_mps=self.vehicle.limits.touchdown_speed_mps,
            gravity_mps2=self.vehicle.gravity_mps2,
        )

    async def _fly(
        self, limits: tuple[float, ...], decision: YawDecision, report: DetectionReport, stop: asyncio.Event
    ) -> None:
        """Arrest the sink at once (hold setpoints + yaw relaxation + OFFBOARD), then plan, track and land."""
        kin = self.hub.kinematics.value
        if kin is None:
            raise FallbackError("no position estimate to hold")
        vehicle = self._calibrated.flown
        envelope = compute_envelope(vehicle, limits, decision.yaw_mode)
        ceiling = max(envelope.max_thrust_n,
                      compute_envelope(vehicle, estimated_limits(report), decision.yaw_mode).max_thrust_n)
        hover = self._calibrated.hover_command or self._px4.hover_thrust
        # until the first plan names a site, the ground is taken at home's level (the EKF origin)
        flight = ActiveFlight(
            FlightSpec(vehicle, self._gains, self._contact_config()), self.hub, self._record, self.now,
            envelope, decision, limits, hover, 0.0, ceiling,
        )
        streamer = SetpointStreamer(self.link.send_setpoint, self.cfg.setpoints.rate_hz,
                                    self.cfg.setpoints.max_age_s, self._clock)
        stream_stop = asyncio.Event()
        stream = asyncio.create_task(streamer.run(flight.setpoint, stream_stop))
        replan: asyncio.Task[Landing] | None = None
        relax = asyncio.create_task(self._relax_yaw(decision))  # parameters and setpoints in the same instant
        status = self.hub.status.value
        mode_before = "UNKNOWN" if status is None else status.flight_mode
        self.feeds.contact_imu = flight.on_imu
        try:
            self.result.yaw_level = decision.level.value
            await self._engage(stream, streamer)
            self.result.engaged_s = self.now()
            self.machine.go(State.ENGAGE, f"holding at the envelope's limits ({decision.reason})")
            held = _HeldWatch(mode_before)
            report = await self._while_held(self._settled_report(report, held=True), held)
            await self._while_held(relax, held)
            # the settled estimate decides, weaker or stronger than the first one: a benign fault must not be
            # flown spinning because the first, wide interval's conservative end said so
            settled = self._calibrated.limits(planning_limits(report))
            if settled != limits:
                limits = settled
                decision = self._yaw_decision(limits)
                await self._relax_yaw(decision)
                flight.retune(limits, decision)
                self.result.yaw_level = decision.level.value
            self.machine.go(State.PLAN, f"limits {[round(e, 2) for e in limits]}: {decision.reason}")
            landing = await self._plan_or_descend(limits, decision, held)
            if landing is None:
                t = self.cfg.tracking
                best = compute_envelope(self._calibrated.flown, estimated_limits(report), decision.yaw_mode)
                speed = no_plan_descent_speed(best, t.final_descent_speed_mps, t.final_descent_height_m,
                                              self.vehicle.gravity_mps2)
                flight.descend_here(speed, t.final_descent_height_m, estimated_limits(report))
                self.machine.go(State.TRACK, "no plan (none feasible, or too thin an envelope), PX4's LAND could "
                                             "not hold the vehicle: straight down where it is")
            else:
                flight.switch(landing)
                self.machine.go(State.TRACK, f"plan to {landing.plan.request.target_m} in "
                                             f"{landing.plan.landing_time_s:.1f} s")
            replan = await self._track(flight, stream, stop, held.offboard_seen, planless=landing is None)
            contact = flight.contact
            assert contact is not None
            self.result.touchdown_s = contact.t_s - self._t0  # the detector runs on sample stamps (hub clock)
            self.result.contact_cue = contact.cue
            self.result.contact_vertical_speed_mps = contact.vertical_speed_mps
            self.result.contact_horizontal_speed_mps = contact.horizontal_speed_mps
            self.result.crash = contact.crash
            self._record.write("event", self.now(), what="contact", cue=contact.cue, t_contact_s=contact.t_s - self._t0,
                               vertical_speed_mps=contact.vertical_speed_mps,
                               horizontal_speed_mps=contact.horizontal_speed_mps, crash=contact.crash)
            self.machine.go(State.TOUCHDOWN, f"ground contact ({contact.cue}, {contact.vertical_speed_mps:.2f} m/s"
                                             f"{', crash' if contact.crash else ''})")
            await asyncio.sleep(CONTACT_IDLE_S)  # idle setpoints: PX4's land detector sees low thrust
        finally:
            pending = [t for t in (relax, replan) if t is not None and not t.done()]
            for task in pending:
                task.cancel()
            await asyncio.gather(*pending, return_exceptions=True)
            stream_stop.set()
            self.feeds.contact_imu = None
            self._ground_z_m = flight.ground_z_m
            ended = await asyncio.gather(stream, return_exceptions=True)
            self.result.setpoints_sent = streamer.stats.sent
            self.result.setpoint_interval_p50_s = streamer.stats.percentile(50)
            self.result.setpoint_interval_p99_s = streamer.stats.percentile(99)
            self.result.max_setpoint_tilt_rad = flight.max_tilt_rad
            if isinstance(ended[0], BaseException) and not isinstance(ended[0], asyncio.CancelledError):
                log.error("setpoint stream ended with %s", ended[0])
        await self._finish_landing()

    async def _engage(self, stream: asyncio.Task[None], streamer: SetpointStreamer) -> None:
        """A few setpoints first (PX4 needs them streaming), then OFFBOARD, then wait for the heartbeat."""
        deadline = self._clock() + ENGAGE_STREAM_TIMEOUT_S
        while streamer.stats.sent < ENGAGE_MIN_SETPOINTS and not stream.done() and self._clock() < deadline:
            await asyncio.sleep(1.0 / self.cfg.setpoints.rate_hz)
        if stream.done() or streamer.stats.sent == 0:
            exc = stream.exception() if stream.done() else None
            raise FallbackError(f"setpoint stream failed before engaging: {exc or 'no setpoint sent'}")
        await self._request_offboard()

    async def _request_offboard(self) -> None:
        """OFFBOARD is in force from PX4's ACK on; its heartbeat (1 Hz on PX4) confirms it later (:meth:`_track`)."""
        try:
            await self.link.start_offboard()
        except LinkError as e:
            raise FallbackError(f"offboard rejected: {e}") from None

    def _new_fault(self, limits: tuple[float, ...]) -> tuple[float, ...] | None:
        """Limits worse than those flown with, once the estimate behind them is sharp; else None."""
        report = self._acting_report()
        if report is None:
            return None
        new = self._calibrated.limits(planning_limits(report))
        # only the motors that got worse must be sharp: one already handled may widen again in the descent
        weaker = frozenset(i for i, (n, o) in enumerate(zip(new, limits, strict=True), start=1) if n < o - WORSE_BY)
        if weaker and sharp(report, self.cfg.detection.max_interval, weaker):
            self.result.report = report
            self._record.write("report", self.now(), report=report.to_dict())
            return tuple(min(n, old) for n, old in zip(new, limits, strict=True))
        return None

    def _stop_allows_landing(self, flight: ActiveFlight) -> bool:
        """After SIGTERM: go on landing only where PX4's LAND could not hold the vehicle and it fits the budget."""
        asked = self._stop_requested_at
        if asked is None or self._px4_can_hold(flight.limits):
            return False
        left = self.cfg.safety.stop_timeout_s - STOP_MARGIN_S - (self.now() - asked)
        plan, start = self.result.plan, self.result.plan_start_s
        duration = None if plan is None else plan.landing_time_s
        remaining = 0.0 if duration is None or start is None else max(duration - (self.now() - start), 0.0)
        descent = (self.cfg.tracking.final_descent_height_m + self.cfg.tracking.altitude_error_m) / \
            self.cfg.tracking.final_descent_speed_mps
        return remaining + descent < left

    async def _while_held(self, work: Awaitable[T], held: _HeldWatch) -> T:
        """Await ``work`` (settling, planning) while the vehicle is held offboard, standing down at once if a pilot
        or PX4 takes it (the watch loop of the landing only starts with the plan)."""
        task = asyncio.ensure_future(work)
        try:
            while not task.done():
                status = self.hub.status.value
                if status is not None and status.flight_mode == "OFFBOARD":
                    held.offboard_seen = True
                elif status is not None and (held.offboard_seen or status.flight_mode != held.mode_before):
                    # after OFFBOARD, or a mode that is neither it nor the one PX4 showed before (its heartbeat
                    # lags by up to 1 s): someone else has the vehicle
                    raise FallbackError(f"pilot or PX4 switched to {status.flight_mode}", stand_down=True)
                await asyncio.wait({task}, timeout=TICK_S)
            return task.result()
        finally:
            if not task.done():
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)

    def _too_thin_for_a_plan(self, limits: tuple[float, ...], decision: YawDecision) -> float | None:
        """The envelope's thrust margin when it is below ``safety.no_plan_below_margin``, else None."""
        margin = compute_envelope(self._calibrated.flown, limits, decision.yaw_mode).thrust_margin
        return margin if margin < self.cfg.safety.no_plan_below_margin else None

    async def _plan_or_descend(
        self, limits: tuple[float, ...], decision: YawDecision, held: _HeldWatch
    ) -> Landing | None:
        """The first plan; None (descend where the vehicle is) when there is none, or the envelope is too thin for
        a plan's reserves (``safety.no_plan_below_margin``), and PX4 could not do better."""
        px4_can_hold = self._px4_can_hold(limits)
        margin = None if px4_can_hold else self._too_thin_for_a_plan(limits, decision)
        if margin is not None:
            reason = f"thrust margin {margin:.2f} < {self.cfg.safety.no_plan_below_margin:.2f}: too thin for a plan"
        else:
            try:
                return await self._while_held(self._plan(limits, decision), held)
            except FallbackError as fb:
                if fb.stand_down or px4_can_hold:
                    raise
                reason = fb.reason
        log.error("%s, and PX4's LAND could not hold this vehicle: descending straight down where it is", reason)
        self._record.write("event", self.now(), what="no_plan", reason=reason)
        return None

    async def _track(
        self, flight: ActiveFlight, stream: asyncio.Task[None], stop: asyncio.Event, offboard_seen: bool = False,
        planless: bool = False,
    ) -> asyncio.Task[Landing] | None:
        """Watch the flight until contact; raise FallbackError on anything wrong. Returns a pending replan (the
        caller cancels it); one pending when this raises is cancelled here, never left behind. A ``planless``
        descent (no plan was feasible) replans for new faults only: a tracking error would find no plan either."""
        w = _Watch(offboard_seen=offboard_seen, planless=planless)
        try:
            await self._watch(flight, stream, stop, w)
        except BaseException:
            if w.replan is not None:
                w.replan.cancel()
                await asyncio.gather(w.replan, return_exceptions=True)
            raise
        finally:
            if w.contact_watch is not None:  # a rate request still pending is of no use any more
                w.contact_watch.cancel()
                await asyncio.gather(w.contact_watch, return_exceptions=True)
        return w.replan

    async def _watch(self, flight: ActiveFlight, stream: asyncio.Task[None], stop: asyncio.Event, w: _Watch) -> None:
        cfg = self.cfg
        confirm_by = (self.result.engaged_s or self.now()) + OFFBOARD_CONFIRM_S
        while True:
            if w.contact_watch is None and flight.near_ground(cfg.tracking.altitude_error_m):
                # a task: a slow command must not hold up the watch (the setpoints stream on their own)
                w.contact_watch = asyncio.create_task(self.link.watch_contact())
            status = self.hub.status.value
            if not w.offboard_seen:
                w.offboard_seen = status is not None and status.flight_mode == "OFFBOARD"
                if not w.offboard_seen and self.now() > confirm_by:
                    raise FallbackError("offboard accepted but PX4 never reported OFFBOARD")
            if stop.is_set() and self._stop_requested_at is None:
                self._stop_requested_at = self.now()
            stop_now = stop.is_set() and not self._stop_allows_landing(flight)
            stream_error = None
            if stream.done():
                exc = stream.exception()
                stream_error = str(exc) if exc else ""
            age = self.hub.kinematics.age_s()
            # the link's state first: the tick that sees it come back must already treat a mode change as PX4's
            # offboard-loss failsafe, not as a pilot's
            if age > cfg.connection.link_lost_s:
                w.link_back_at = None
            elif w.link_lost_since is not None:
                w.link_lost_since = None
                w.link_back_at = self.now()
                log.warning("link back")
                self._record.write("event", self.now(), what="link_back")
            recovering = w.link_back_at is not None and self.now() - w.link_back_at < REENGAGE_WINDOW_S
            new_fault = None if w.replan is not None else self._new_fault(flight.limits)
            v = verdict(WatchInputs(
                stop_requested=stop_now, stream_error=stream_error, status=status,
                offboard_confirmed=w.offboard_seen and not recovering, position_age_s=age,
                link_lost_s=cfg.connection.link_lost_s, tracking=flight.status,
                abort_error_m=cfg.tracking.abort_error_m, replan_error_m=cfg.tracking.replan_error_m,
                contact=flight.contact, new_fault=new_fault is not None,
                px4_can_hold=self._px4_can_hold(flight.limits),
            ))
            if v.action == "contact":
                return
            if v.action == "fallback":
                raise FallbackError(v.reason, link_lost=age > cfg.connection.link_lost_s)
            if v.action == "stand_down":
                raise FallbackError(v.reason, stand_down=True)
            if v.action == "ride_out":
                if w.link_lost_since is None:
                    w.link_lost_since = self.now()
                    log.warning("%s: riding it out (PX4's LAND could not hold this vehicle)", v.reason)
                    self._record.write("event", self.now(), what="link_lost")
                elif self.now() - w.link_lost_since > cfg.connection.ride_out_s:
                    raise FallbackError(f"link lost for {self.now() - w.link_lost_since:.1f} s", link_lost=True)
            if recovering:  # for the whole window: PX4's heartbeat (1 Hz) shows its failsafe mode late
                w.replan = await self._recover_after_link_loss(flight, w.replan)
                if status is None or status.flight_mode != "OFFBOARD":
                    v = CONTINUE_VERDICT  # PX4 has the vehicle until it shows OFFBOARD again: nothing to replan
            if w.planless and v.action in ("replan", "replan_below"):
                if new_fault is not None and self._too_thin_for_a_plan(new_fault, flight.decision) is not None:
                    # a new (or newly flagged) fault on a vehicle already too thin for a plan: fly on, all out,
                    # within the new limits (SITL cap 0.4: a replan to the spot below, with reserves, hit at 5 m/s)
                    decision = self._yaw_decision(new_fault)
                    flight.weaken(new_fault, decision,
                                  compute_envelope(self._calibrated.flown, new_fault, decision.yaw_mode))
                    v = CONTINUE_VERDICT
                elif new_fault is None:
                    v = CONTINUE_VERDICT
            if v.action == "replan_below" and w.replan is None and w.diverged_replans >= MAX_DIVERGED_REPLANS:
                raise FallbackError(v.reason)  # landings below diverged in turn: it is PX4's turn now
            replanning = v.action in ("replan", "replan_below") and w.replan is None
            if replanning and self._in_final_approach(flight.ground_z_m):
                # too low for a plan to help (or to be feasible): straight down from where the vehicle is
                log.warning("%s in the final approach: descending where the vehicle is", v.reason)
                flight.hold_here()
                v = CONTINUE_VERDICT
            if v.action in ("replan", "replan_below") and w.replan is None:
                limits = new_fault or flight.limits
                if new_fault is None and v.action == "replan_below":  # less authority than planned for?
                    self._calibrated.reestimate()
                decision = self._yaw_decision(limits)
                flight.weaken(limits, decision, compute_envelope(self._calibrated.flown, limits, decision.yaw_mode))
                # a first divergence replans to the sites again from where the vehicle is, a second one to the spot
                # below (SITL cap 0.5: the first replan still reached the site)
                below = v.action == "replan_below" and w.diverged_replans >= 1
                log.warning("replanning%s: %s", " to the spot below" if below else "", v.reason)
                # parameters and plan in the task: a parameter write retrying over a dying link must not hold
                # up this loop's decisions
                w.replan = asyncio.create_task(self._replan(limits, decision, below,
                                                            below_allowed=new_fault is not None or below))
                w.after_divergence = v.action == "replan_below"
            if w.replan is not None and w.replan.done():
                taken = self._take_replan(flight, w.replan)
                w.planless = w.planless and not taken
                if taken and w.after_divergence:
                    w.diverged_replans += 1  # flown after a divergence; diverging every time, PX4 gets it
                w.replan = None
            await asyncio.sleep(TICK_S)

    def _in_final_approach(self, ground_z_m: float) -> bool:
        kin = self.hub.kinematics.value
        return kin is not None and -kin.position_ned_m[2] - ground_z_m < self.cfg.tracking.final_descent_height_m

    async def _replan(
        self, limits: tuple[float, ...], decision: YawDecision, below: bool, below_allowed: bool
    ) -> Landing:
        await self._relax_yaw(decision)
        return await self._plan(limits, decision, below=below, below_allowed=below_allowed)

    async def _recover_after_link_loss(
        self, flight: ActiveFlight, replan: asyncio.Task[Landing] | None
    ) -> asyncio.Task[Landing] | None:
        """The link is back: if PX4's offboard-loss failsafe took the vehicle, take it back (it cannot hold it)."""
        status = self.hub.status.value
        if status is None or status.flight_mode == "OFFBOARD" or not self._airborne():
            return replan
        if self.now() - self._reengage_requested_at < REENGAGE_RETRY_S:
            return replan  # asked already; PX4's next heartbeat will show it
        log.warning("PX4 switched to %s while the link was down: taking the vehicle back", status.flight_mode)
        self._reengage_requested_at = self.now()
        flight.hold_here()  # arrest whatever PX4's LAND left, then plan from there
        await self._request_offboard()
        self.result.reengaged += 1
        self._record.write("event", self.now(), what="reengaged", mode=status.flight_mode)
        if replan is None:
            replan = asyncio.create_task(self._plan(flight.limits, flight.decision))
        return replan

    def _take_replan(self, flight: ActiveFlight, replan: asyncio.Task[Landing]) -> bool:
        """Fly a finished replan (True), or record why it failed (then the current plan goes on in the new
        envelope)."""
        exc = replan.exception()
        if isinstance(exc, FallbackError):
            # PX4's LAND would do worse with these motors than the current plan inside the new envelope
            log.error("replan failed (%s): continuing the current plan within the new envelope", exc)
            self._record.write("event", self.now(), what="replan_failed", reason=str(exc))
            self.result.replans_failed += 1
            return False
        if exc is not None:
            raise exc
        flight.switch(replan.result())
        self.result.replans += 1
        return True

    async def _finish_landing(self) -> None:
        """On the ground: PX4 LAND (it disarms on the ground), wait for disarm, restore parameters."""
        try:
            await self.link.land()
        except LinkError as e:
            log.warning("LAND after touchdown not accepted (%s)", e)
        disarmed = await self.hub.status.wait_for(lambda s: not s.armed, DISARM_AFTER_TOUCHDOWN_S)
        if disarmed is None:
            log.warning("vehicle still armed %.0f s after touchdown", DISARM_AFTER_TOUCHDOWN_S)
        self.result.params_restored = await self.params.restore()
        self.result.outcome = "landed"
        log.info("landed%s", " (crash)" if self.result.crash else "")
        self.machine.go(State.DONE, "landed and disarmed" if disarmed else "landed (still armed)")

    async def _fallback(self, fb: FallbackError, stop: asyncio.Event | None = None) -> bool:
        """Hand the vehicle to PX4: LAND (or Hold), or nothing at all if the pilot took over; then restore. True
        (nothing restored) when a link-loss fallback is to be resumed: the link came back in time."""
        self.machine.go(State.FALLBACK, fb.reason)
        self.result.reason = fb.reason
        self.result.outcome = "stood_down" if fb.stand_down else "fallback"
        if not fb.stand_down:
            try:
                await (self.link.land() if self.cfg.safety.fallback == "land" else self.link.hold())
            except LinkError as e:
                # a dead link: PX4's own offboard-loss failsafe (COM_OBL_RC_ACT) takes over, setpoints stopped
                log.error("fallback command failed (%s); PX4's offboard-loss failsafe will act", e)
        wait = FALLBACK_DISARM_WAIT_S
        # only where PX4's LAND cannot hold the vehicle: where it can, its LAND is a soft end, and taking back a
        # vehicle it has brought down to a few metres, sinking, leaves the tracker too little to steer with
        flown = self.result.report
        resumable = (fb.link_lost and not fb.stand_down and self._stop_requested_at is None and flown is not None
                     and not self._px4_can_hold(self._calibrated.limits(planning_limits(flown)))
                     and self.cfg.connection.resume_after_link_loss and self._resumes < MAX_RESUMES)
        if resumable and stop is not None:
            started = self.now()
            if await self._link_back_to_resume(stop, wait):
                self._resumes += 1
                self.result.reengaged += 1
                self.result.outcome, self.result.reason = "idle", ""
                self._record.write("event", self.now(), what="reengaged", after="fallback", reason=fb.reason)
                return True
            wait = max(wait - (self.now() - started), 0.0)
        disarmed = await self._wait_for_disarm(wait, stop)
        self.result.params_restored = await self.params.restore()
        self.machine.go(State.DONE, "disarmed" if disarmed else "gave up waiting for disarm")
        return False

    async def _wait_for_disarm(self, timeout_s: float, stop: asyncio.Event | None) -> bool:
        """Wait for PX4 to disarm; a stop request (SIGTERM, before or during the wait) cuts the wait to what is
        left of ``safety.stop_timeout_s`` less the margin for restoring the parameters (at least
        ``MIN_STOP_DISARM_WAIT_S``)."""
        start = self.now()
        deadline = start + timeout_s
        while True:
            if stop is not None and stop.is_set() and self._stop_requested_at is None:
                self._stop_requested_at = self.now()
            asked = self._stop_requested_at
            if asked is not None:
                budget_end = asked + self.cfg.safety.stop_timeout_s - STOP_MARGIN_S
                deadline = min(deadline, max(budget_end, start + MIN_STOP_DISARM_WAIT_S))
            left = deadline - self.now()
            if left <= 0.0:
                return False
            if await self.hub.status.wait_for(lambda s: not s.armed, min(left, STOP_POLL_S)) is not None:
                return True

    def _automatic_modes(self) -> frozenset[str]:
        """The modes PX4 is in of its own accord after a link-loss fallback (the fallback's, its failsafe's)."""
        failsafe = self._px4.offboard_loss_mode
        return frozenset({FALLBACK_MODES[self.cfg.safety.fallback], *((failsafe,) if failsafe else ())})

    async def _link_back_to_resume(self, stop: asyncio.Event, timeout_s: float) -> bool:
        """Wait for the link to return while the vehicle is still airborne; True when it did and PX4 is in one of
        :meth:`_automatic_modes` (a heartbeat after the link's return shows it); False on disarm, stop, a mode a
        pilot or GCS chose, or the timeout."""
        deadline = self.now() + timeout_s
        back_at: float | None = None
        while self.now() < deadline and not stop.is_set():
            status = self.hub.status.value
            if status is not None and not status.armed:
                return False
            fresh = self.hub.kinematics.age_s() < STALE_FOR_DECISIONS_S
            if not fresh:
                back_at = None
            elif back_at is None:
                back_at = self.now()
                log.warning("link back after the fallback")
                self._record.write("event", self.now(), what="link_back")
            elif status is not None and self.hub.status.age_s() < self.now() - back_at \
                    and status.flight_mode != "OFFBOARD":  # OFFBOARD: from before the loss, or about to end
                if status.flight_mode not in self._automatic_modes():
                    log.warning("PX4 is in %s (a pilot's or GCS's choice): not taking the vehicle back",
                                status.flight_mode)
                    return False
                if not self._airborne() or self._in_final_approach(self._ground_z_m):
                    return False  # that low, PX4's LAND finishes the descent as well as a plan would
                log.warning("link back, vehicle airborne in %s: resuming the landing", status.flight_mode)
                return True
            await asyncio.sleep(TICK_S)
        return False
