"""One campaign flight in simulated time: the real service (or nobody: PX4 alone) against the fake PX4.

The same wiring as the simulated-time end-to-end tests: :class:`~companion.sim.FakeAutopilot` without a socket,
the service through :func:`~companion.sim.inprocess.inprocess_connector`, everything on a
:class:`~companion.sim.virtual_time.VirtualTimeLoop`; the planner runs inline and its result arrives after a
fixed simulated latency, so a case gives the same row on any worker and any load.

A flight ends 1 s after its first touchdown (the service's outcome column then holds its state, e.g.
``touchdown``), when nobody acted by ``observe_s`` after the onset, or at ``max_flight_s``. Ground truth decides
the outcome: ``crashed`` (the fake's crash event: touchdown faster than its crash speed or
tilted beyond 60 deg), ``landed`` (a touchdown below that), ``flying`` (still airborne when the flight ended:
PX4 held it, or the service saw nothing to do).
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Literal

from companion.model.layout import S
from companion.model.motor import DegradationLaw
from companion.profile import Vehicle, load_profile
from companion.service.config import LandingSite, ServiceConfig
from companion.service.machine import State
from companion.service.record import FlightRecord
from companion.service.service import CompanionService, ServiceResult
from companion.sim import FakeAutopilot, FakeConfig, GustConfig, ScheduledFault
from companion.sim.inprocess import inprocess_connector
from companion.sim.virtual_time import InlineExecutor, run_virtual

log = logging.getLogger(__name__)

Pilot = Literal["companion", "px4"]
Telemetry = Literal["esc", "outputs"]
PILOTS: tuple[Pilot, Pilot] = ("companion", "px4")
OUTCOMES = ("landed", "flying", "crashed")
SAMPLE_PERIOD_S = 0.02  # ground-truth tilt and spin sampled at 50 Hz
TOUCHDOWN_GRACE_S = 1.0  # a flight ends this long after its first touchdown (a bounce still shows)
_ROLL, _PITCH, _R = int(S.ROLL), int(S.PITCH), int(S.R)  # plain ints index a tuple ten times faster
COM_OBL_RC_ACT_LAND = 4.0  # a companion without RC: offboard loss -> Land (as the demo and SITL sessions)


@dataclass(frozen=True)
class Case:
    """The inputs of one case (flown twice: by the companion and by PX4 alone)."""

    profile: str
    motor: int  # PX4 numbering, 1-4
    law: DegradationLaw
    fraction: float  # the motor's limit (fraction of its max rotor speed, or of its thrust command for scale)
    altitude_m: float
    telemetry: Telemetry
    seed: int
    onset_s: float = 2.0
    gust_mps2: float = 0.0
    start_east_m: float = 100.0  # the paper's start, about the landing site at home
    start_north_m: float = 100.0
    planner_latency_s: float = 0.1
    observe_s: float = 15.0  # after the onset: a vehicle nobody has to land is "flying" after this long
    max_flight_s: float = 150.0

    @property
    def case_id(self) -> str:
        """Stable id of the inputs (resume key)."""
        text = json.dumps(asdict(self), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class _Truth:
    """Ground truth sampled while flying: the worst tilt and spin after the onset, before the first touchdown."""

    max_tilt_rad: float = 0.0
    max_spin_radps: float = 0.0


async def _sample(fake: FakeAutopilot, onset_s: float, truth: _Truth) -> None:
    while not fake.events_of("touchdown"):
        if fake.sim_time_s >= onset_s:
            x = fake.airframe.state
            tilt = math.acos(max(-1.0, min(1.0, math.cos(x[_ROLL]) * math.cos(x[_PITCH]))))
            truth.max_tilt_rad = max(truth.max_tilt_rad, tilt)
            truth.max_spin_radps = max(truth.max_spin_radps, abs(x[_R]))
        await asyncio.sleep(SAMPLE_PERIOD_S)


def fake_config(case: Case) -> FakeConfig:
    """The fake PX4 of a case: airborne in Hold at the start, the fault scheduled, offboard loss -> Land."""
    fault = ScheduledFault(case.onset_s, case.motor, case.fraction, case.law)
    return FakeConfig(
        spawn_enu_m=(case.start_east_m, case.start_north_m, case.altitude_m), faults=(fault,), seed=case.seed,
        esc_telemetry=case.telemetry == "esc", gust=GustConfig(std_mps2=case.gust_mps2),
        params={"COM_OBL_RC_ACT": COM_OBL_RC_ACT_LAND},
    )


def _touched_down(fake: FakeAutopilot) -> bool:
    """The first touchdown is at least ``TOUCHDOWN_GRACE_S`` old: the outcome is known."""
    touchdowns = fake.events_of("touchdown")
    return bool(touchdowns) and fake.sim_time_s >= touchdowns[0].t_s + TOUCHDOWN_GRACE_S


async def _until_settled(fake: FakeAutopilot, case: Case, done: Callable[[], bool], idle: Callable[[], bool]) -> None:
    """Until the flight has an outcome (the first touchdown, or ``done``), or nobody acted (``idle``) by
    ``onset + observe_s``, or ``max_flight_s``."""
    observe_until = case.onset_s + case.observe_s
    while fake.sim_time_s < case.max_flight_s and not done() and not _touched_down(fake):
        if fake.sim_time_s >= observe_until and idle():
            return
        await asyncio.sleep(SAMPLE_PERIOD_S)


async def _fly(
    case: Case, pilot: Pilot, vehicle: Vehicle, fake_cfg: FakeConfig, flown: Vehicle | None = None
) -> dict[str, Any]:
    loop = asyncio.get_running_loop()
    fake = FakeAutopilot(flown or vehicle, fake_cfg)
    await fake.start(udp=False)
    t0 = loop.time()
    truth = _Truth()
    sampler = asyncio.create_task(_sample(fake, case.onset_s, truth))
    service: _ServiceView | None = None
    try:
        if pilot == "companion":
            cfg = ServiceConfig(landing_sites=[LandingSite(name="home", north_m=0.0, east_m=0.0)])
            with FlightRecord(None) as record:
                svc = CompanionService(cfg, vehicle, clock=loop.time, record=record,
                                       planner_pool=InlineExecutor(loop, fixed_latency_s=case.planner_latency_s),
                                       connect=inprocess_connector(fake, loop.time))
                task = asyncio.create_task(svc.run(asyncio.Event()))
                await _until_settled(fake, case, task.done, lambda: svc.machine.state is State.MONITOR)
                service = _ServiceView.of(svc, task)
                if not task.done():  # on the ground (or nothing to do): what the service does next is moot
                    task.cancel()
                await asyncio.gather(task, return_exceptions=True)
        else:
            await _until_settled(fake, case, lambda: False, lambda: True)
    finally:
        sampler.cancel()
        await asyncio.gather(sampler, return_exceptions=True)
        await fake.stop()
    return _row(case, pilot, fake, service, truth, t0)


@dataclass(frozen=True)
class _ServiceView:
    """The service's side of a flight when it ended: its outcome (or its state, when still running)."""

    outcome: str
    reason: str
    detected_s: float | None
    engaged_s: float | None
    calibrated_thrust_to_weight: float | None  # the vehicle as the service measured it before the fault

    @classmethod
    def of(cls, svc: CompanionService, task: asyncio.Task[ServiceResult]) -> _ServiceView:
        r = svc.result
        outcome = r.outcome if task.done() else svc.machine.state.value.lower()
        tw = None if r.calibration is None else r.calibration.thrust_to_weight
        return cls(outcome, r.reason, r.detected_s, r.engaged_s, tw)


def _latency(t_s: float | None, onset_s: float) -> float | None:
    return None if t_s is None else t_s - onset_s


def _row(case: Case, pilot: Pilot, fake: FakeAutopilot, result: _ServiceView | None, truth: _Truth,
         t0: float) -> dict[str, Any]:
    touchdowns = fake.events_of("touchdown")
    first = touchdowns[0] if touchdowns else None
    outcome = "crashed" if fake.events_of("crash") else "landed" if first is not None else "flying"
    x = fake.state_enu
    onset = t0 + case.onset_s
    return {
        "case_id": case.case_id, "pilot": pilot, **asdict(case),
        "outcome": outcome,
        "service_outcome": result.outcome if result is not None else None,
        "service_reason": result.reason if result is not None else None,
        "detection_latency_s": _latency(result.detected_s, onset) if result is not None else None,
        "engage_latency_s": _latency(result.engaged_s, onset) if result is not None else None,
        "calibrated_thrust_to_weight": result.calibrated_thrust_to_weight if result is not None else None,
        "impact_vertical_mps": float(first.data["speed_mps"]) if first is not None else None,
        "impact_horizontal_mps": float(first.data["horizontal_speed_mps"]) if first is not None else None,
        "distance_from_site_m": math.hypot(float(x[S.X]), float(x[S.Y])),
        "max_tilt_deg": math.degrees(truth.max_tilt_rad),
        "max_spin_dps": math.degrees(truth.max_spin_radps),
        "flight_s": fake.sim_time_s,
    }


def fly(
    case: Case, pilot: Pilot, vehicle: Vehicle | None = None, fake_cfg: FakeConfig | None = None,
    flown: Vehicle | None = None,
) -> dict[str, Any]:
    """Fly ``case`` with ``pilot`` in simulated time; one results row (inputs, outcome, figures, CPU seconds).

    ``fake_cfg`` replaces the case's fake (:func:`fake_config`), e.g. for a comparison without estimator biases;
    ``flown`` is the vehicle the fake flies when it is not the profile the service is given (``vehicle``).
    """
    t_cpu = time.process_time()
    row = run_virtual(_fly(case, pilot, vehicle or load_profile(case.profile), fake_cfg or fake_config(case), flown))
    row["cpu_s"] = time.process_time() - t_cpu
    return row


def fly_case(case: Case) -> list[dict[str, Any]]:
    """Both flights of a case (the unit of work a pool or Ray worker runs): the companion's, then PX4 alone's."""
    vehicle = load_profile(case.profile)
    return [fly(case, pilot, vehicle) for pilot in PILOTS]
