"""End to end in simulated time: the real service against the fake PX4 in the same process.

The same service code as in production, talking MAVLink message objects to the fake autopilot
(:mod:`companion.sim.inprocess`) on a virtual-time event loop (:mod:`companion.sim.virtual_time`); the planner
runs inline and its result arrives after its real CPU time. A 30 s landing takes a few seconds of CPU.

Every scenario starts airborne at the paper's point (100, 100, 20) m about the landing site at home. Ground truth
(touchdown time and speed, crash, final position, parameters) comes from the fake. The scenarios that need the
real MAVSDK library (discovery, UDP, a subprocess) stay in ``test_e2e.py``.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import math
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from companion.envelope import compute_envelope
from companion.model import S
from companion.profile import Vehicle
from companion.service.config import LandingSite, ServiceConfig, with_overrides
from companion.service.link import Connector
from companion.service.machine import State
from companion.service.record import FlightRecord
from companion.service.service import STOP_MARGIN_S, TICK_S, CompanionService, ServiceResult
from companion.sim import FakeAutopilot, FakeConfig
from companion.sim.config import NoiseConfig, ScheduledFault
from companion.sim.inprocess import inprocess_connector
from companion.sim.modes import FlightMode
from companion.sim.params import PARAM_SPECS
from companion.sim.vehicle import GustConfig
from companion.sim.virtual_time import InlineExecutor, run_virtual

START = (100.0, 100.0, 20.0)
# where only the hand-over to PX4 is under test: its LAND takes half as long from here
LOW_START = (100.0, 100.0, 10.0)
# where only the real-time path is under test (the paper's start is flown by the demo): a third of the flight
NEAR_START = (20.0, 20.0, 12.0)
DEFAULTS = {p.name: p.default for p in PARAM_SPECS}
YAW_PARAMS = ("MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAW_P", "MC_YR_INT_LIM", "MC_YAWRATE_FF")
CONTACT_LATENCY_S = 0.5  # the fake's touchdown to the service noticing it
GROUND_THRUST = 0.1  # never more than this to a vehicle on the ground ...
GROUND_GRACE_S = 0.5  # ... this long after the touchdown
ENGAGE_LATENCY_S = 0.3  # detection to OFFBOARD confirmed
HEARTBEAT_PERIOD_S = 1.0  # PX4 shows a mode change on its next heartbeat
CAP_0_6 = (ScheduledFault(2.0, 2, 0.6, "cap"),)
SCALE_0_8 = (ScheduledFault(2.0, 3, 0.8, "scale"),)


@dataclass
class SimFlight:
    """One flight: the service's result, the fake (ground truth) and the flight record's lines."""

    service: CompanionService
    fake: FakeAutopilot
    stop: asyncio.Event
    result: ServiceResult = field(default_factory=ServiceResult)
    records: list[dict[str, Any]] = field(default_factory=list)
    record_path: Path | None = None
    touchdown_seen_s: float | None = None  # the fake's first touchdown, on the service's clock

    def states(self) -> list[State]:
        return [t.new for t in self.result.transitions]

    def transition_s(self, state: State) -> float:
        return next(t.t_s for t in self.result.transitions if t.new is state)

    def touchdown_speed(self) -> float:
        return float(self.fake.events_of("touchdown")[0].data["speed_mps"])

    async def watch_touchdown(self) -> None:
        """Note when the fake touches down, on the service's clock (the fake's own time may lag in real time)."""
        await self.fake.wait_for_event("touchdown", math.inf)
        self.touchdown_seen_s = self.service.now()

    def setpoints(self) -> list[dict[str, Any]]:
        return [r for r in self.records if r["type"] == "setpoint"]

    async def in_state(self, state: State, timeout_s: float = 60.0) -> None:
        async with asyncio.timeout(timeout_s):
            while self.service.machine.state is not state:
                await asyncio.sleep(0.01)


def fly_virtual(
    vehicle: Vehicle, faults: tuple[ScheduledFault, ...] = (), *, overrides: dict[str, Any] | None = None,
    during: Callable[[SimFlight], Coroutine[Any, Any, None]] | None = None, timeout_s: float = 120.0,
    fake_params: dict[str, float] | None = None, record_path: Path | None = None,
    planner_pool: Callable[[asyncio.AbstractEventLoop], concurrent.futures.Executor] | None = None,
    wrap: Callable[[Connector], Connector] | None = None, start: tuple[float, float, float] = START,
    flown: Vehicle | None = None, **fake_kw: Any,
) -> SimFlight:
    """Fly one scenario in simulated time (``timeout_s`` simulated seconds at most, then stop is set); ``wrap``
    puts a link of the test's between the service and the in-process one; ``flown`` is the vehicle the fake
    flies when it is not the profile the service is given."""

    async def scenario() -> SimFlight:
        loop = asyncio.get_running_loop()
        fake = FakeAutopilot(flown or vehicle, FakeConfig(
            spawn_enu_m=start, faults=faults, seed=3, params={"COM_OBL_RC_ACT": 4.0, **(fake_params or {})}, **fake_kw
        ))
        await fake.start(udp=False)
        cfg = with_overrides(ServiceConfig(landing_sites=[LandingSite(name="home", north_m=0.0, east_m=0.0)]),
                             overrides or {})
        try:
            with FlightRecord(record_path) as record:
                svc = CompanionService(cfg, vehicle, clock=loop.time, record=record,
                                       planner_pool=(planner_pool or InlineExecutor)(loop),
                                       connect=(wrap or (lambda c: c))(inprocess_connector(fake, loop.time)))
                f = SimFlight(svc, fake, asyncio.Event(), record_path=record_path)
                f.result = await run_flight(f, during, timeout_s)
        finally:
            await fake.stop()
        if record_path is not None:
            f.records = [json.loads(line) for line in record_path.read_text().splitlines()]
        return f

    return run_virtual(scenario())


async def run_flight(
    f: SimFlight, during: Callable[[SimFlight], Coroutine[Any, Any, None]] | None, timeout_s: float
) -> ServiceResult:
    """Run the service (with ``during`` beside it) until it ends, or set stop after ``timeout_s``."""
    task = asyncio.create_task(f.service.run(f.stop))
    sides = [asyncio.create_task(f.watch_touchdown())]
    if during is not None:
        sides.append(asyncio.create_task(during(f)))
    done, _ = await asyncio.wait({task}, timeout=timeout_s)
    if not done:
        f.stop.set()
        await task
    for side in sides:
        side.cancel()
    await asyncio.gather(*sides, return_exceptions=True)
    return task.result()


def assert_landed_at_site(f: SimFlight, vehicle: Vehicle, yaw_levels: tuple[str, ...]) -> None:
    assert f.result.outcome == "landed", (f.result.reason, f.states())
    assert f.states() == [State.DEGRADED, State.ENGAGE, State.PLAN, State.TRACK, State.TOUCHDOWN, State.DONE]
    assert f.result.yaw_level in yaw_levels
    assert f.fake.events_of("crash") == []
    assert f.touchdown_speed() <= vehicle.limits.touchdown_speed_mps
    x = f.fake.state_enu
    assert math.hypot(x[S.X], x[S.Y]) <= 1.0
    assert not f.fake.armed
    for name in YAW_PARAMS:  # PX4's parameters are back to what they were
        assert f.fake.params.get(name) == pytest.approx(DEFAULTS[name], abs=1e-6), name
    assert f.result.params_restored
    assert_timely(f)


def assert_timely(f: SimFlight) -> None:
    """Engaged soon after the detection; contact noticed soon after the touchdown; idle thrust on the ground."""
    assert f.result.detected_s is not None and f.result.engaged_s is not None
    assert f.result.engaged_s - f.result.detected_s <= ENGAGE_LATENCY_S
    touchdown = f.touchdown_seen_s
    assert touchdown is not None
    assert 0.0 <= f.transition_s(State.TOUCHDOWN) - touchdown <= CONTACT_LATENCY_S
    if f.records:
        late = [sp for sp in f.setpoints() if sp["t_s"] > touchdown + GROUND_GRACE_S and sp["thrust"] > GROUND_THRUST]
        assert late == []


def assert_setpoints_in_envelope(f: SimFlight, vehicle: Vehicle) -> None:
    assert f.result.plan is not None
    env = compute_envelope(vehicle, f.result.plan.request.motor_limits, f.result.plan.request.yaw_mode)
    sps = f.setpoints()
    assert len(sps) > 100
    for sp in sps:
        values = [sp["roll_rad"], sp["pitch_rad"], sp["yaw_rad"], sp["thrust"]]
        assert all(v is not None and math.isfinite(v) for v in values)
        assert 0.0 <= sp["thrust"] <= 1.0
        assert math.acos(math.cos(sp["roll_rad"]) * math.cos(sp["pitch_rad"])) <= env.max_tilt_rad + 1e-6
        if sp["yaw_torque"] is not None:
            assert abs(sp["yaw_torque"]) <= 0.7 + 1e-9


def stop_after(delay_s: float) -> Callable[[SimFlight], Coroutine[Any, Any, None]]:
    async def stop(f: SimFlight) -> None:
        await asyncio.sleep(delay_s)
        f.stop.set()

    return stop


def test_healthy_noisy_flight_is_left_alone(s500: Vehicle, tmp_path: Path) -> None:
    # ESC rpm noise of 5 % (twice the default) and gusts: still no false alarm
    f = fly_virtual(s500, during=stop_after(10.0), record_path=tmp_path / "flight.jsonl",
                    noise=NoiseConfig(rpm_fraction=0.05), gust=GustConfig(std_mps2=1.0))
    assert f.result.outcome == "idle"
    assert f.result.transitions == []
    assert f.fake.commander.offboard is None  # not a single setpoint
    assert abs(f.fake.state_enu[S.Z] - 20.0) < 0.5
    assert [r for r in f.records if r["type"] == "report"] == []


def test_cap_0_4_needs_the_yaw_torque(s500: Vehicle, tmp_path: Path) -> None:
    """T/W 1.11 with yaw relaxed: too little margin to fly to the site, so it lands below, softly."""
    f = fly_virtual(s500, (ScheduledFault(2.0, 2, 0.4, "cap"),), record_path=tmp_path / "flight.jsonl")
    assert f.result.outcome == "landed", (f.result.reason, f.states())
    assert f.result.yaw_level == "torque"
    assert f.fake.events_of("crash") == [] and f.touchdown_speed() <= s500.limits.touchdown_speed_mps
    assert f.result.plan is not None
    target = f.result.plan.request.target_m
    assert math.hypot(target[0] - START[0], target[1] - START[1]) < 2.0  # the spot below, not home
    x = f.fake.state_enu
    assert math.hypot(x[S.X] - target[0], x[S.Y] - target[1]) <= 1.0
    assert_setpoints_in_envelope(f, s500)
    assert_timely(f)
    torques = [sp["yaw_torque"] for sp in f.setpoints() if sp["yaw_torque"] is not None]
    assert min(torques) < -0.2  # motor 2 is ccw: the torque pushes the spin (negative in NED)
    assert f.result.params_restored


def test_scale_0_8_weak_motor(s500: Vehicle, tmp_path: Path) -> None:
    f = fly_virtual(s500, SCALE_0_8, record_path=tmp_path / "flight.jsonl")
    # held yaw leaves T/W 1.23 at e = 0.8 but 1.14 at e = 0.77: where the conservative end of the interval falls
    # decides between yaw held and zero yaw feedback (or torque, if planned while the interval is still wide)
    assert_landed_at_site(f, s500, ("none", "zero_feedback", "torque"))
    assert f.result.plan is not None
    assert 0.7 <= f.result.plan.request.motor_limits[2] <= 0.8 + 0.03


def test_second_motor_degrading_during_the_descent(s500: Vehicle, tmp_path: Path) -> None:
    # motor 1 (motor 2's diagonal partner) weakens halfway: a new fault, a new plan, still a soft landing, where the
    # last plan said (the site, or below when the weaker vehicle cannot make the transit or diverged on it)
    faults = (*CAP_0_6, ScheduledFault(8.0, 1, 0.75, "scale"))
    f = fly_virtual(s500, faults, record_path=tmp_path / "flight.jsonl")
    assert f.result.outcome == "landed", (f.result.reason, f.states())
    assert f.fake.events_of("crash") == [] and f.touchdown_speed() <= s500.limits.touchdown_speed_mps
    assert f.result.replans >= 1 and f.result.params_restored
    plan = f.result.plan
    assert plan is not None and plan.request.motor_limits[0] <= 0.78
    x = f.fake.state_enu
    target = plan.request.target_m
    assert math.hypot(x[S.X] - target[0], x[S.Y] - target[1]) <= 1.0
    reports = [r for r in f.records if r["type"] == "report"]
    assert any(1 in r["report"]["degraded_motors"] and 2 in r["report"]["degraded_motors"] for r in reports)


class HungPlanner(concurrent.futures.Executor):
    """An executor whose work never finishes (a wedged worker process)."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.futures: list[concurrent.futures.Future[Any]] = []

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> concurrent.futures.Future[Any]:
        self.futures.append(concurrent.futures.Future())
        return self.futures[-1]


def test_planner_deadline_missed_falls_back_to_land(s500: Vehicle) -> None:
    f = fly_virtual(s500, SCALE_0_8, planner_pool=HungPlanner, start=LOW_START)
    assert f.result.outcome == "fallback"
    assert "deadline" in f.result.reason
    assert f.states()[:3] == [State.DEGRADED, State.ENGAGE, State.PLAN]  # held offboard while it planned
    assert f.fake.events_of("crash") == [] and not f.fake.armed
    assert any(e.data["mode"] == "LAND" for e in f.fake.events_of("mode"))
    assert f.result.params_restored


def test_offboard_rejected_falls_back_to_land(s500: Vehicle) -> None:
    f = fly_virtual(s500, SCALE_0_8, fake_params={"SIM_OFFB_REJECT": 1.0}, start=LOW_START)
    assert f.result.outcome == "fallback"
    assert f.result.reason.startswith("offboard rejected")
    assert f.fake.events_of("crash") == [] and not f.fake.armed
    assert f.result.params_restored


def test_pilot_mode_change_stands_down_at_once(s500: Vehicle, tmp_path: Path) -> None:
    switched: list[float] = []

    async def pilot(f: SimFlight) -> None:
        await f.in_state(State.TRACK)
        await asyncio.sleep(2.0)
        switched.append(f.service.now())
        f.fake.pilot_mode(FlightMode.LAND)

    f = fly_virtual(s500, SCALE_0_8, during=pilot, record_path=tmp_path / "flight.jsonl", start=LOW_START)
    assert f.result.outcome == "stood_down"
    assert "LAND" in f.result.reason
    # PX4 reports the mode on its next 1 Hz HEARTBEAT; from then on, no setpoint beyond the one in flight
    stood_down = f.transition_s(State.FALLBACK)
    assert 0.0 < stood_down - switched[0] <= HEARTBEAT_PERIOD_S + TICK_S
    assert [sp for sp in f.setpoints() if sp["t_s"] > stood_down + TICK_S] == []
    assert [e.data["reason"] for e in f.fake.events_of("mode") if e.data["mode"] == "LAND"] == ["pilot"]
    assert f.fake.events_of("crash") == [] and not f.fake.armed


def test_pilot_mode_change_while_held_before_the_plan_stands_down(s500: Vehicle, tmp_path: Path) -> None:
    """The pilot takes the vehicle while it is held offboard and the estimate settles: no LAND, no setpoints."""

    async def pilot(f: SimFlight) -> None:
        await f.in_state(State.ENGAGE)
        f.fake.pilot_mode(FlightMode.POSITION)

    # the pilot hovers on: the service waits for the disarm until stopped (then within its stop budget)
    overrides = {"detection.settle_s": 2.0, "detection.settle_held_s": 5.0, "detection.max_interval": 0.001,
                 "safety.stop_timeout_s": 20.0}
    f = fly_virtual(s500, SCALE_0_8, during=pilot, record_path=tmp_path / "flight.jsonl", start=LOW_START,
                    overrides=overrides, timeout_s=10.0)
    assert f.result.outcome == "stood_down", (f.result.reason, f.states())
    assert f.transition_s(State.DONE) == pytest.approx(10.0 + 20.0 - STOP_MARGIN_S, abs=1.0)
    assert f.result.params_restored
    assert State.TRACK not in f.states()
    stood_down = f.transition_s(State.FALLBACK)
    assert [sp for sp in f.setpoints() if sp["t_s"] > stood_down + TICK_S] == []
    assert [e.data["reason"] for e in f.fake.events_of("mode") if e.data["mode"] == "LAND"] == []


def test_dry_run_never_sends_a_setpoint(s500: Vehicle, tmp_path: Path) -> None:
    # the configured cost reaches the planner (a landing with it flies like any other: not flown again here)
    f = fly_virtual(s500, SCALE_0_8, overrides={"dry_run": True, "planner.cost": "min-distance"},
                    during=stop_after(6.0), record_path=tmp_path / "flight.jsonl")
    assert f.result.outcome == "dry_run"
    assert f.states() == [State.DEGRADED, State.PLAN, State.MONITOR]
    assert f.result.plan is not None and f.result.plan.feasible
    assert f.result.plan.request.cost == "min-distance"
    assert f.fake.commander.offboard is None
    assert f.fake.params.get("MC_YAWRATE_P") == pytest.approx(DEFAULTS["MC_YAWRATE_P"])
    assert f.setpoints() == []
