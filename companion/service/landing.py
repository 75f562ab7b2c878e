"""Planning a landing for the service: sites, envelopes, the worker process and its deadlines.

The planner is pure and CPU-bound; here it runs in a separate process (a thread would hold the GIL against the
setpoint loop) with a deadline, from the measured state, to the best-ranked sites. The result is a
:class:`Landing`: the plan, the envelope it was made for and when its start state was sampled.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import logging
import math
import multiprocessing
import signal
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from companion import frames
from companion.control.yaw import YawDecision
from companion.detect import DetectionReport
from companion.envelope import Envelope, YawMode, compute_envelope
from companion.errors import CompanionError, InfeasibleError
from companion.planner import Plan, PlannerTuning, PlanRequest, plan_landing
from companion.planner.memory import keep_freed_memory
from companion.planner.zones import KeepOutZone
from companion.profile import Vehicle
from companion.service.config import ServiceConfig
from companion.service.sites import Site, landing_candidates
from companion.workers import die_with_parent

log = logging.getLogger(__name__)

WORKER_GRACE_S = 2.0  # beyond the planner's own deadline: the worker process is wedged
HOVER_RESERVE = 1.05  # plans leave at least this x weight of thrust to the tracker on a marginal vehicle
MAX_PLAN_THRUST_FRACTION = 0.95  # the planner never plans with more of the envelope than this
# A thin envelope (T/W below this) spins the vehicle fast and leaves little authority for feedback: on PX4 SITL a
# min-time plan at 12 m/s diverged 4 m within 2 s at a cap of 0.5, and at a cap of 0.4 a plan that dived at 3 m/s
# could not be braked (touchdown 6.8 m/s). Transits are flown slower there, and descents much slower.
GENTLE_MARGIN = 1.25
GENTLE_SPEED_MPS = 6.0
GENTLE_DESCENT_MPS = 1.0
# Without a plan the descent goes only as fast as the thrust beyond the weight can still brake to the final
# descent's speed within this share of the final descent's height (a vehicle 2 % above hover: ~0.8 m/s), and no
# slower than NO_PLAN_MIN_SPEED_MPS: a vehicle the conservative estimate cannot hover may still just hover, and
# creeping down at the final descent's speed from 20 m would take over a minute and a half at full thrust.
NO_PLAN_BRAKE_SHARE = 0.5
NO_PLAN_MIN_SPEED_MPS = 0.5
WARM_UP_START_M = (0.0, 0.0, 5.0)
WARM_UP_TARGET_M = (2.0, 0.0, 0.0)
WARM_UP_DEADLINE_S = 0.2


class FallbackError(CompanionError):
    """Leave the landing: hand the vehicle to PX4 (``stand_down`` = the pilot has it, command nothing;
    ``link_lost`` = the link to PX4 was lost: the landing may be resumed when it returns)."""

    def __init__(self, reason: str, stand_down: bool = False, link_lost: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.stand_down = stand_down
        self.link_lost = link_lost


@dataclass(frozen=True)
class Landing:
    """A plan, the envelope it was made for, and when its start state was sampled (service clock)."""

    plan: Plan
    envelope: Envelope
    sampled_at_s: float
    ground_z_m: float  # ENU altitude of the landing surface; the plan ends final_descent_height_m above it
    thrust_ceiling_n: float  # what the tracker may ask for: the point estimate's envelope, if above the plan's
    vehicle: Vehicle  # the (calibrated) vehicle it was planned for


@dataclass(frozen=True)
class StartState:
    """The measured state a plan starts from (ENU, the planner's frame)."""

    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    yaw_rad: float

    @staticmethod
    def from_ned(
        position_ned_m: Sequence[float], velocity_ned_mps: Sequence[float], euler_ned_rad: Sequence[float]
    ) -> StartState:
        p = frames.ned_to_enu(position_ned_m)
        v = frames.ned_to_enu(velocity_ned_mps)
        yaw = float(frames.euler_ned_to_enu(euler_ned_rad)[2])
        return StartState((float(p[0]), float(p[1]), float(p[2])), (float(v[0]), float(v[1]), float(v[2])), yaw)


def planning_limits(report: DetectionReport) -> tuple[float, ...]:
    """Per-motor limits to plan with: the conservative end of each weak motor's interval, 1.0 when healthy."""
    return tuple(1.0 if m.kind == "healthy" else min(m.limit_estimate, m.e_lower_bound) for m in report.motors)


def estimated_limits(report: DetectionReport) -> tuple[float, ...]:
    """The detector's point estimates (the fallback when the conservative limits admit no landing)."""
    return tuple(m.limit_estimate for m in report.motors)


def sharp(report: DetectionReport, max_interval: float, motors: frozenset[int] | None = None) -> bool:
    """Every weak motor's interval (of ``motors``, 1-based, if given) is narrower than ``max_interval``, or will
    not narrow: without rpm evidence it keeps the outputs' own uncertainty, and waiting only lets it sink."""
    return all(
        m.e_upper_bound - m.e_lower_bound <= max_interval or "rpm" not in m.evidence
        for i, m in enumerate(report.motors, start=1)
        if m.kind != "healthy" and (motors is None or i in motors)
    )


def planning_vehicle(vehicle: Vehicle, envelope: Envelope) -> Vehicle:
    """The vehicle the planner plans for: the profile, with lower speed limits when the envelope is thin (the
    tracker needs the authority the plan does not use)."""
    if envelope.thrust_margin >= GENTLE_MARGIN:
        return vehicle
    lim = vehicle.limits
    return dataclasses.replace(vehicle, limits=dataclasses.replace(
        lim, max_horizontal_speed_mps=min(lim.max_horizontal_speed_mps, GENTLE_SPEED_MPS),
        max_descent_speed_mps=min(lim.max_descent_speed_mps, GENTLE_DESCENT_MPS),
    ))


def no_plan_descent_speed(envelope: Envelope, final_speed_mps: float, final_height_m: float,
                          gravity_mps2: float) -> float:
    """How fast to descend with no plan (see NO_PLAN_BRAKE_SHARE): between ``NO_PLAN_MIN_SPEED_MPS`` (or the
    final descent's speed, if faster) and ``GENTLE_DESCENT_MPS``."""
    excess_mps2 = max(envelope.thrust_margin - 1.0, 0.0) * gravity_mps2
    brakeable = math.sqrt(final_speed_mps**2 + 2.0 * excess_mps2 * NO_PLAN_BRAKE_SHARE * final_height_m)
    return min(GENTLE_DESCENT_MPS, max(final_speed_mps, NO_PLAN_MIN_SPEED_MPS, brakeable))


def _plan_in_worker(vehicle: Vehicle, request: PlanRequest, tuning: PlannerTuning) -> Plan:
    return plan_landing(vehicle, request, tuning)


def _warm_up_worker(vehicle: Vehicle) -> None:
    """Import and exercise the planner once, so the first real plan does not pay for it."""
    plan_landing(vehicle, PlanRequest(start_m=WARM_UP_START_M, target_m=WARM_UP_TARGET_M,
                                      deadline_s=WARM_UP_DEADLINE_S))


def _init_worker() -> None:
    die_with_parent()  # a service killed outright leaves no planner behind
    # Ctrl-C reaches the whole process group; the service decides what to do, the worker just keeps quiet
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    keep_freed_memory()  # the planner's many small arrays: ~1.7x faster with freed memory kept for reuse


def process_pool() -> concurrent.futures.Executor:
    # "spawn" because forking a process that runs MAVSDK's threads is unsafe
    return concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                                  initializer=_init_worker)


class LandingPlanner:
    """Plans landings in an executor (a worker process by default) with deadlines."""

    def __init__(
        self, cfg: ServiceConfig, vehicle: Vehicle, now: Callable[[], float], clock: Callable[[], float],
        pool: concurrent.futures.Executor,
    ) -> None:
        self._cfg = cfg
        self._vehicle = vehicle
        self._now = now
        self._clock = clock
        self._pool = pool

    def warm_up(self) -> asyncio.Future[None]:
        return asyncio.get_running_loop().run_in_executor(self._pool, _warm_up_worker, self._vehicle)

    def tuning(self, vehicle: Vehicle, envelope: Envelope) -> PlannerTuning:
        """The tracker needs thrust beyond the plan's to correct drift (and, with yaw torque, to keep the healthy
        pair out of saturation): plans use ``planner.thrust_fraction`` of the envelope's thrust, or as much more
        (up to the planner's own 95 %) as it takes to keep 5 % above hover on a marginal vehicle."""
        need = HOVER_RESERVE * vehicle.weight_n / max(envelope.max_thrust_n, 1e-9)
        return PlannerTuning(thrust_margin=min(MAX_PLAN_THRUST_FRACTION, max(self._cfg.planner.thrust_fraction, need)))

    async def plan(
        self, vehicle: Vehicle, limits: tuple[float, ...], estimate: tuple[float, ...], decision: YawDecision,
        start: Callable[[], StartState], sites: Sequence[Site], keep_out: Sequence[KeepOutZone] = (),
        below_allowed: bool = True,
    ) -> Landing:
        """Plan for ``vehicle`` (the calibrated one) with the conservative limits, else with the point estimates if
        those differ and can land."""
        estimate = tuple(min(max(a, b), 1.0) for a, b in zip(estimate, limits, strict=True))
        zones = tuple(keep_out)
        try:
            return await self._plan_with(vehicle, limits, decision, estimate, start, sites, zones, below_allowed)
        except FallbackError:
            if estimate == limits:
                raise
            log.warning("no landing with the conservative limits %s; planning with the estimates %s", limits, estimate)
            return await self._plan_with(vehicle, estimate, decision, estimate, start, sites, zones, below_allowed)

    async def _plan_with(
        self, vehicle: Vehicle, limits: tuple[float, ...], decision: YawDecision, estimate: tuple[float, ...],
        start: Callable[[], StartState], configured: Sequence[Site], keep_out: tuple[KeepOutZone, ...],
        below_allowed: bool = True,
    ) -> Landing:
        """Plan to the best-ranked sites (at most three) in the worker; keep the cheapest feasible, or land below
        when none is."""
        cfg = self._cfg
        yaw_mode = decision.yaw_mode
        envelope = compute_envelope(vehicle, limits, yaw_mode)
        best_envelope = compute_envelope(vehicle, estimate, yaw_mode)
        ceiling = max(envelope.max_thrust_n, best_envelope.max_thrust_n)
        sites = list(configured)
        # Too little thrust beyond hover to tilt, brake and keep attitude authority on a transit: land below. Judged
        # on the point estimate (the plan itself keeps to the conservative limits): on SITL the conservative end of
        # a cap of 0.5 read 1.14 and sent the vehicle below, the estimate 1.17.
        best_margin = best_envelope.thrust_margin
        if best_margin < cfg.safety.min_transit_margin:
            log.warning("thrust margin %.2f < %.2f: landing below instead of at a configured site",
                        best_margin, cfg.safety.min_transit_margin)
            sites = []
        here = start()
        try:
            candidates = landing_candidates(sites, frames.enu_to_ned(here.position_m).tolist(), cfg.planner.cost,
                                            envelope, vehicle, keep_out=keep_out)
        except InfeasibleError as e:
            raise FallbackError(f"no landing spot clear of the keep-out zones: {e}") from None
        if not below_allowed and sites and len(candidates) > 1:
            # a replan for a tracking error on a vehicle that can make the transit: the sites or nothing (the
            # current plan goes on); the spot below is for thin envelopes, new faults and divergences
            candidates = candidates[:-1]
        best: Landing | None = None
        t_start = self._clock()
        for site in candidates:
            if best is not None and (site is candidates[-1] or self._clock() - t_start > cfg.planner.deadline_s):
                break
            sampled_at = self._now()
            plan = await self._plan_to(vehicle, site, limits, yaw_mode, envelope, start(), keep_out)
            if plan.feasible and (best is None or plan.cost < best.plan.cost):
                best = Landing(plan, envelope, sampled_at, -site.position_ned_m[2], ceiling, vehicle)
        if best is None:
            raise FallbackError("planner: no feasible landing plan to any site")
        return best

    async def _plan_to(
        self, vehicle: Vehicle, site: Site, limits: tuple[float, ...], yaw_mode: YawMode, envelope: Envelope,
        here: StartState, keep_out: tuple[KeepOutZone, ...],
    ) -> Plan:
        cfg = self._cfg
        target = frames.ned_to_enu(site.position_ned_m)
        # the plan ends above the site; the tracker flies the last metres straight down, slowly
        hover_z = float(target[2]) + cfg.tracking.final_descent_height_m
        start = here.position_m
        request = PlanRequest(
            start_m=(start[0], start[1], max(start[2], hover_z)),
            target_m=(float(target[0]), float(target[1]), hover_z),
            start_velocity_mps=here.velocity_mps, start_yaw_rad=here.yaw_rad, cost=cfg.planner.cost,
            algorithm=cfg.planner.algorithm, strategy="horizon",
            motor_limits=(limits[0], limits[1], limits[2], limits[3]),
            yaw_mode=yaw_mode,
            seed=cfg.planner.seed, deadline_s=cfg.planner.deadline_s, keep_out=keep_out,
        )
        loop = asyncio.get_running_loop()
        try:
            async with asyncio.timeout(cfg.planner.deadline_s + WORKER_GRACE_S):
                plan = await loop.run_in_executor(self._pool, _plan_in_worker,
                                                  planning_vehicle(vehicle, envelope), request,
                                                  self.tuning(vehicle, envelope))
        except TimeoutError:
            raise FallbackError(f"planner missed its deadline ({cfg.planner.deadline_s} s)") from None
        except concurrent.futures.BrokenExecutor as e:
            raise FallbackError(f"planner worker died: {e}") from None
        log.info("plan to %s: feasible=%s cost=%.2f (%d evaluations)", site.name, plan.feasible, plan.cost,
                 plan.stats.evaluations)
        return plan
