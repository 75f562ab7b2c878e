"""Every escape from the landing sequence ends in a defined, recorded landing: fast tests in simulated time.

Two drivers: the :class:`~companion.service.scripted_link.ScriptedLink` on its own (a PX4 that answers what the
test scripts; the fault comes from scripted actuator outputs: the weak motor saturated, its partner low) where a
link failure must be forced at an exact call, and the in-process fake autopilot (real physics) where the outcome
depends on the flight.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import gc
import json
import logging
from collections.abc import Callable, Coroutine
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_e2e_simtime import (
    DEFAULTS,
    LOW_START,
    SimFlight,
    assert_landed_at_site,
    assert_setpoints_in_envelope,
    fly_virtual,
)

from companion.errors import LinkError
from companion.model.motor import pwm_from_command
from companion.profile import Vehicle
from companion.service.config import LandingSite, ServiceConfig, with_overrides
from companion.service.landing import LandingPlanner
from companion.service.link import Connector
from companion.service.machine import State
from companion.service.scripted_link import DEFAULT_PARAMS, ScriptedLink, scripted_connector
from companion.service.service import CompanionService, ServiceResult
from companion.service.telemetry import Kinematics, RawMessage
from companion.sim.config import ScheduledFault
from companion.sim.modes import FlightMode
from companion.sim.vehicle import hover_command
from companion.sim.virtual_time import InlineExecutor, run_virtual

FAULT_AT_S = 3.0  # the outputs' trim is learned in the healthy hover before
ALTITUDE_M = 20.0
WEAK, PARTNER = 1, 0  # 0-based: motor 2 saturated, its diagonal partner 1 commanded down
PARTNER_COMMAND = 0.36  # what PX4 SIH shows for the partner of a motor capped at 0.6
YAW_PARAMS = ("MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAW_P", "MC_YR_INT_LIM", "MC_YAWRATE_FF")
During = Callable[[ScriptedLink, CompanionService, asyncio.Event], Coroutine[Any, Any, None]]


def outputs_pwm(vehicle: Vehicle, faulty: bool) -> tuple[float, ...]:
    commands = np.full(4, hover_command(vehicle))
    if faulty:
        commands[WEAK], commands[PARTNER] = 1.0, PARTNER_COMMAND
    return tuple(float(p) for p in pwm_from_command(commands, vehicle))


@dataclass
class Scripted:
    result: ServiceResult
    link: ScriptedLink
    leftover_tasks: list[asyncio.Task[Any]]

    def states(self) -> list[State]:
        return [t.new for t in self.result.transitions]

    def methods(self) -> list[str]:
        return [c.method for c in self.link.calls if c.method != "send_setpoint"]

    def first(self, method: str) -> float:
        return next(c.t_s for c in self.link.calls if c.method == method)


def run_scripted(
    vehicle: Vehicle, script: Callable[[ScriptedLink], None] = lambda link: None, *, during: During | None = None,
    pool: Callable[[asyncio.AbstractEventLoop], concurrent.futures.Executor] | None = None,
    overrides: dict[str, Any] | None = None, timeout_s: float = 120.0,
) -> Scripted:
    """The service against a standalone scripted PX4 hovering at 20 m; motor 2 fails at 3 s."""

    async def scenario() -> Scripted:
        loop = asyncio.get_running_loop()
        link = ScriptedLink(loop.time)
        link.airborne(ALTITUDE_M)
        link.outputs(outputs_pwm(vehicle, faulty=False))
        script(link)
        cfg = with_overrides(ServiceConfig(landing_sites=[LandingSite(name="home", north_m=0.0, east_m=0.0)]),
                             overrides or {})
        svc = CompanionService(cfg, vehicle, clock=loop.time, connect=scripted_connector(link),
                               planner_pool=(pool or InlineExecutor)(loop))

        async def fault() -> None:
            await asyncio.sleep(FAULT_AT_S)
            link.outputs(outputs_pwm(vehicle, faulty=True))

        stop = asyncio.Event()
        sides = [asyncio.create_task(fault())]
        if during is not None:
            sides.append(asyncio.create_task(during(link, svc, stop)))
        result = await asyncio.wait_for(svc.run(stop), timeout_s)
        leftover = [t for t in asyncio.all_tasks() if t is not asyncio.current_task() and t not in sides]
        for t in sides:
            t.cancel()
        await asyncio.gather(*sides, return_exceptions=True)
        return Scripted(result, link, leftover)

    out = run_virtual(scenario())
    gc.collect()  # a task or future dropped with an unretrieved exception reports it now (caplog sees it)
    return out


def assert_fell_back_to_land(s: Scripted, caplog: pytest.LogCaptureFixture) -> None:
    assert s.result.outcome == "fallback", (s.result.reason, s.states())
    assert s.states()[-2:] == [State.FALLBACK, State.DONE]
    assert s.methods().count("land") == 1
    t_land = s.first("land")
    # nothing commands the vehicle after the hand-over: no OFFBOARD request, no setpoint beyond the one in flight
    assert [c for c in s.link.calls if c.method == "start_offboard" and c.t_s > t_land] == []
    assert [t for t, _ in s.link.setpoints if t > t_land + 0.05] == []
    assert s.leftover_tasks == []
    logged = caplog.text
    for leak in ("never retrieved", "destroyed but it is pending", "ExceptionGroup"):
        assert leak not in logged


def assert_params_confirmed(s: Scripted) -> None:
    """True restore: every changed parameter written back and read back at its original value."""
    assert s.result.params_restored
    for name in YAW_PARAMS:
        assert s.link.params[name] == pytest.approx(DEFAULT_PARAMS[name]), name
        writes = [c for c in s.link.calls if c.method == "set_param" and c.args[0] == name and c.error is None]
        reads = [c for c in s.link.calls if c.method == "get_param" and c.args[0] == name]
        assert writes and reads[-1].t_s >= writes[-1].t_s, name


# ---------------------------------------------------------------------------------------- the scripted PX4


async def stop_after_dry_run(link: ScriptedLink, svc: CompanionService, stop: asyncio.Event) -> None:
    while State.PLAN not in [t.new for t in svc.result.transitions] or svc.machine.state is not State.MONITOR:
        await asyncio.sleep(0.05)
    stop.set()


def test_the_scripted_fault_is_detected(s500: Vehicle) -> None:
    """The harness itself: the scripted outputs trip the detector on motor 2, soon after the fault."""
    s = run_scripted(s500, during=stop_after_dry_run, overrides={"dry_run": True}, timeout_s=10.0)
    assert s.result.outcome == "dry_run"
    assert s.result.report is not None and s.result.report.degraded_motors == (WEAK + 1,)
    assert s.result.detected_s is not None and FAULT_AT_S < s.result.detected_s < FAULT_AT_S + 1.0
    assert s.link.setpoints == [] and "start_offboard" not in s.methods()


def test_param_write_error_while_relaxing_yaw_lands(s500: Vehicle, caplog: pytest.LogCaptureFixture) -> None:
    s = run_scripted(s500, lambda link: link.fail("set_param", "MC_YAWRATE_P", times=1))
    assert_fell_back_to_land(s, caplog)
    assert s.result.reason.startswith("link error")
    assert s.result.error is None  # handled, not an escape
    assert_params_confirmed(s)  # the failed write counts as a change (PX4 may have applied it): undone too


def test_failed_restore_write_is_reported(s500: Vehicle, caplog: pytest.LogCaptureFixture) -> None:
    def script(link: ScriptedLink) -> None:
        link.fail("set_param", "MC_YAWRATE_I", times=1)  # the fallback
        link.fail("set_param", "MC_YAW_P", skip=1)  # the relaxation goes through, every restore fails

    s = run_scripted(s500, script)
    assert_fell_back_to_land(s, caplog)
    assert s.link.params["MC_YAW_P"] == 0.0
    assert not s.result.params_restored


def test_restore_read_back_disagreeing_is_reported(s500: Vehicle, caplog: pytest.LogCaptureFixture) -> None:
    def script(link: ScriptedLink) -> None:
        link.fail("start_offboard", error=LinkError("offboard rejected by the scripted PX4"))
        link.keep("MC_YAW_P", 0.0)  # PX4 acknowledges the restore but keeps the relaxed value

    s = run_scripted(s500, script)
    assert_fell_back_to_land(s, caplog)
    assert s.result.reason.startswith("offboard rejected")
    assert not s.result.params_restored


def test_offboard_refused_lands(s500: Vehicle, caplog: pytest.LogCaptureFixture) -> None:
    s = run_scripted(s500, lambda link: link.fail("start_offboard"))
    assert_fell_back_to_land(s, caplog)
    assert s.result.reason.startswith("offboard rejected")
    assert_params_confirmed(s)


def test_offboard_accepted_but_never_reported_lands(s500: Vehicle, caplog: pytest.LogCaptureFixture) -> None:
    def script(link: ScriptedLink) -> None:
        link.offboard_switches_mode = False

    s = run_scripted(s500, script)
    assert_fell_back_to_land(s, caplog)
    assert "never reported OFFBOARD" in s.result.reason


def test_land_command_failing_still_ends_done(s500: Vehicle, caplog: pytest.LogCaptureFixture) -> None:
    def script(link: ScriptedLink) -> None:
        link.fail("start_offboard")
        link.fail("land")

    async def failsafe(link: ScriptedLink, svc: CompanionService, stop: asyncio.Event) -> None:
        while not link.calls_of("land"):
            await asyncio.sleep(0.05)
        link.set_mode("LAND")  # PX4's offboard-loss failsafe: no setpoints any more
        await asyncio.sleep(10.0)
        link.on_ground()

    s = run_scripted(s500, script, during=failsafe)
    assert s.result.outcome == "fallback"
    assert s.states()[-2:] == [State.FALLBACK, State.DONE]
    assert [c.error is not None for c in s.link.calls_of("land")] == [True]
    assert "offboard-loss failsafe will act" in caplog.text
    assert s.leftover_tasks == []
    assert_params_confirmed(s)


def test_setpoint_send_error_mid_flight_lands(s500: Vehicle, caplog: pytest.LogCaptureFixture) -> None:
    # 50 Hz: the 80th setpoint is ~1.6 s after the detection, in TRACK
    s = run_scripted(s500, lambda link: link.fail("send_setpoint", skip=80))
    assert_fell_back_to_land(s, caplog)
    assert State.TRACK in s.states()
    assert s.result.reason.startswith("setpoint stream stopped")
    assert_params_confirmed(s)


def test_a_silent_link_is_ridden_out_then_handed_over(s500: Vehicle, caplog: pytest.LogCaptureFixture) -> None:
    """PX4's LAND could not hold this vehicle: streaming goes on for ride_out_s, then LAND."""
    went_silent: list[float] = []

    async def silence(link: ScriptedLink, svc: CompanionService, stop: asyncio.Event) -> None:
        while svc.machine.state is not State.TRACK:
            await asyncio.sleep(0.01)
        went_silent.append(asyncio.get_running_loop().time())
        link.silent = True

    s = run_scripted(s500, during=silence, overrides={"connection.ride_out_s": 3.0})
    assert_fell_back_to_land(s, caplog)
    assert s.result.reason.startswith("link lost")
    t_land = s.first("land")
    assert 3.0 + 1.5 <= t_land - went_silent[0] <= 3.0 + 1.5 + 0.5  # link_lost_s, then the ride-out
    assert any(t > t_land - 0.5 for t, _ in s.link.setpoints)  # still streaming while riding it out
    assert_params_confirmed(s)


class BrokenAfterWarmUp(concurrent.futures.Executor):
    """A planner pool whose worker process dies after the warm-up plan."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._inline = InlineExecutor(loop)
        self.submitted = 0

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> concurrent.futures.Future[Any]:
        self.submitted += 1
        if self.submitted == 1:
            return self._inline.submit(fn, *args, **kwargs)
        fut: concurrent.futures.Future[Any] = concurrent.futures.Future()
        fut.set_exception(BrokenProcessPool("A child process terminated abruptly"))
        return fut


def test_dead_planner_worker_descends_where_px4_could_not_hold(s500: Vehicle) -> None:
    # PX4's LAND could not hold this vehicle (outputs say motor 2 is down to ~0.5-0.6): with no plan to fly, the
    # service brings it straight down itself instead of handing it over
    track_at: list[float] = []

    async def pilot_takes_it_later(link: ScriptedLink, svc: CompanionService, stop: asyncio.Event) -> None:
        while svc.machine.state is not State.TRACK:
            await asyncio.sleep(0.05)
        track_at.append(asyncio.get_running_loop().time())
        await asyncio.sleep(3.0)
        link.set_mode("POSCTL")  # the service stands down ...
        await asyncio.sleep(1.0)
        link.on_ground()  # ... and the pilot lands it

    s = run_scripted(s500, pool=BrokenAfterWarmUp, during=pilot_takes_it_later)
    track = next(t for t in s.result.transitions if t.new is State.TRACK)
    assert "straight down" in track.reason
    assert "land" not in s.methods()
    t0 = track_at[0]
    streamed = [sp for t, sp in s.link.setpoints if t0 + 0.5 < t < t0 + 2.5]
    assert len(streamed) >= 90  # 50 Hz on, under the service's control
    assert all(0.0 < sp.thrust <= 1.0 for sp in streamed)
    assert s.result.outcome == "stood_down"
    assert_params_confirmed(s)


def test_a_bug_in_a_detector_feed_is_logged_and_counted(
    s500: Vehicle, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*args: Any) -> None:
        raise ZeroDivisionError("a detector bug")

    monkeypatch.setattr("companion.detect.adapters.TelemetryAdapter.esc_status_fields", broken)
    esc = json.dumps({"message_name": "ESC_STATUS", "index": 0, "time_usec": 1, "rpm": [5000] * 4})

    async def esc_stream(link: ScriptedLink, svc: CompanionService, stop: asyncio.Event) -> None:
        for _ in range(200):
            await asyncio.sleep(0.02)
            svc.hub.esc_status.publish(RawMessage(esc))
        await stop_after_dry_run(link, svc, stop)

    s = run_scripted(s500, during=esc_stream, overrides={"dry_run": True}, timeout_s=10.0)
    assert s.result.outcome == "dry_run"  # alive: it still detected the fault on the outputs and planned
    failures = [r for r in caplog.records if "handling a sample failed" in r.getMessage()]
    assert 1 <= len(failures) <= 2  # logged, rate-limited
    assert "ZeroDivisionError" in caplog.text
    assert "(1 so far)" in failures[0].getMessage()


def test_a_bug_in_the_sequence_lands_with_internal_error(
    s500: Vehicle, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    async def broken(*args: Any, **kwargs: Any) -> Any:
        raise KeyError("a planner bug")

    monkeypatch.setattr(LandingPlanner, "plan", broken)
    s = run_scripted(s500)
    assert_fell_back_to_land(s, caplog)
    assert s.result.reason.startswith("internal error")
    assert s.result.error is not None and "a planner bug" in s.result.error
    assert_params_confirmed(s)


class SlowReplans(concurrent.futures.Executor):
    """Warm-up and first plan at once; every later plan never finishes (a worker stuck on a replan)."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._inline = InlineExecutor(loop)
        self.served = 0
        self.pending: list[concurrent.futures.Future[Any]] = []

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> concurrent.futures.Future[Any]:
        if self.served < 2:
            self.served += 1
            return self._inline.submit(fn, *args, **kwargs)
        fut: concurrent.futures.Future[Any] = concurrent.futures.Future()
        self.pending.append(fut)
        return fut


def test_pending_replan_is_cancelled_on_fallback(s500: Vehicle, caplog: pytest.LogCaptureFixture) -> None:
    # the scripted vehicle never moves: the tracking error grows past replan_error_m (a replan, stuck in the
    # worker); a shutdown then ends the landing in PX4's LAND (it does not fit the stop budget) while the replan
    # is still pending
    pools: list[SlowReplans] = []

    def pool(loop: asyncio.AbstractEventLoop) -> SlowReplans:
        pools.append(SlowReplans(loop))
        return pools[-1]

    async def shutdown_while_replanning(link: ScriptedLink, svc: CompanionService, stop: asyncio.Event) -> None:
        while not (pools and pools[0].pending):
            await asyncio.sleep(0.05)
        stop.set()

    s = run_scripted(s500, pool=pool, during=shutdown_while_replanning,
                     overrides={"planner.deadline_s": 30.0, "safety.stop_timeout_s": 10.0})
    assert_fell_back_to_land(s, caplog)
    assert s.result.reason.startswith("shutdown requested")
    assert "replanning" in caplog.text
    assert pools[0].pending and all(f.cancelled() for f in pools[0].pending)


def test_pilot_mode_change_stands_down_without_a_command(s500: Vehicle, caplog: pytest.LogCaptureFixture) -> None:
    switched: list[float] = []

    async def pilot(link: ScriptedLink, svc: CompanionService, stop: asyncio.Event) -> None:
        while svc.machine.state is not State.TRACK:
            await asyncio.sleep(0.01)
        await asyncio.sleep(0.5)
        switched.append(asyncio.get_running_loop().time())
        link.set_mode("POSCTL")
        await asyncio.sleep(5.0)
        link.on_ground()

    s = run_scripted(s500, during=pilot)
    assert s.result.outcome == "stood_down"
    assert "POSCTL" in s.result.reason
    assert s.states()[-2:] == [State.FALLBACK, State.DONE]
    assert "land" not in s.methods() and "hold" not in s.methods()
    assert [t for t, _ in s.link.setpoints if t > switched[0] + 0.05] == []
    assert s.leftover_tasks == []
    assert_params_confirmed(s)


# ---------------------------------------------------------------------------------------- real physics


CAP_0_6 = (ScheduledFault(2.0, 2, 0.6, "cap"),)
SCALE_0_8 = (ScheduledFault(2.0, 3, 0.8, "scale"),)


def assert_soft_landing(f: SimFlight, vehicle: Vehicle) -> None:
    assert f.fake.events_of("crash") == []
    assert f.touchdown_speed() <= vehicle.limits.touchdown_speed_mps
    assert not f.fake.armed


def test_setpoint_send_error_mid_landing_hands_the_real_vehicle_to_land(s500: Vehicle) -> None:
    """The scripted link wrapped around the in-process fake: the 150th setpoint (in TRACK) fails."""
    links: list[ScriptedLink] = []

    def wrap(inner: Connector) -> Connector:
        links.append(ScriptedLink(asyncio.get_running_loop().time, inner=inner))
        links[0].fail("send_setpoint", skip=150)
        return scripted_connector(links[0])

    f = fly_virtual(s500, SCALE_0_8, wrap=wrap, start=LOW_START)
    assert f.result.outcome == "fallback"
    assert f.result.reason.startswith("setpoint stream stopped")
    assert f.states()[-3:] == [State.TRACK, State.FALLBACK, State.DONE]
    assert links[0].calls_of("land") and links[0].calls_of("land")[0].error is None
    assert [e.data["reason"] for e in f.fake.events_of("mode") if e.data["mode"] == "LAND"] == ["command"]
    assert f.fake.events_of("crash") == [] and not f.fake.armed
    assert f.result.params_restored
    for name in YAW_PARAMS:
        assert f.fake.params.get(name) == pytest.approx(DEFAULTS[name]), name


def test_absurd_position_mid_landing_is_dropped(s500: Vehicle, tmp_path: Path) -> None:
    """The reference landing (cap 0.6, PX4 cannot survive it) with a valid-CRC 3e38 m position every 0.5 s."""
    async def spoof(f: SimFlight) -> None:
        await f.in_state(State.TRACK)
        for _ in range(20):
            await asyncio.sleep(0.5)
            f.service.hub.kinematics.publish(Kinematics((3e38, 3e38, 3e38), (0.0, 0.0, 0.0)))

    f = fly_virtual(s500, CAP_0_6, during=spoof, record_path=tmp_path / "flight.jsonl")
    assert_landed_at_site(f, s500, ("torque",))
    assert_setpoints_in_envelope(f, s500)
    assert f.result.setpoint_interval_p99_s < 0.1
    assert f.result.rejected_samples.get("kinematics", 0) >= 20


def test_spoofed_old_esc_frames_do_not_reset_the_adapters(s500: Vehicle, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="companion.detect.adapters")

    async def spoof(f: SimFlight) -> None:
        await asyncio.sleep(1.0)
        for k in range(300):
            await asyncio.sleep(0.02)
            latest = f.service.hub.esc_status.value
            if latest is None:
                continue
            fields = json.loads(latest.fields_json)
            fields["time_usec"] = 1_000 + k  # a replayed frame from long ago, the right system's
            f.service.hub.esc_status.publish(RawMessage(json.dumps(fields)))
        f.stop.set()

    f = fly_virtual(s500, (), during=spoof, timeout_s=30.0)
    assert f.result.outcome == "idle"
    resets = [r for r in caplog.records if "jumped back" in r.getMessage()]
    assert len(resets) <= 5, f"{len(resets)} adapter resets"


STALL_AFTER_TRACK_S = 1.0  # early in the descent: a cap-0.6 vehicle 2 s into a plan that drops fast from the start
# (13 m up when the fallback came) hits the ground before a resumed landing can take it; with the planner's faster
# starts, 2-3 s into the plan a 3 s stall under PX4's LAND (which cannot hold this vehicle) leaves it coasting at up
# to 7 m/s a few metres up when the link returns: it touches down before the resumed landing has braked


def test_link_stall_mid_landing_is_ridden_out(s500: Vehicle) -> None:
    async def stall(f: SimFlight) -> None:
        await f.in_state(State.TRACK)
        await asyncio.sleep(STALL_AFTER_TRACK_S)
        f.fake.set_link(False)
        await asyncio.sleep(3.0)
        f.fake.set_link(True)

    f = fly_virtual(s500, CAP_0_6, during=stall)
    assert f.result.outcome == "landed", (f.result.reason, f.states())
    assert [e.data["action"] for e in f.fake.events_of("failsafe")] == ["land"]  # PX4's offboard-loss failsafe
    assert f.result.reengaged >= 1  # taken back from PX4's LAND, which cannot hold this vehicle
    assert_soft_landing(f, s500)


def stall_into_the_fallback(pilot_mode: FlightMode | None = None) -> Callable[[SimFlight], Coroutine[Any, Any, None]]:
    """The link goes down in TRACK for longer than the ride-out (0.5 s here): the service falls back; the link
    returns as it does, with the vehicle in PX4's failsafe LAND (after a pilot chose ``pilot_mode``, if given)."""

    async def stall(f: SimFlight) -> None:
        await f.in_state(State.TRACK)
        await asyncio.sleep(STALL_AFTER_TRACK_S)
        f.fake.set_link(False)
        if pilot_mode is not None:
            await asyncio.sleep(1.5)
            f.fake.pilot_mode(pilot_mode)
        await f.in_state(State.FALLBACK)
        f.fake.set_link(True)

    return stall


RIDE_OUT_0_5 = {"connection.ride_out_s": 0.5}


PLAN_LATENCY_S = 0.1  # what campaigns assume for the worker process


def fixed_latency_planner(loop: asyncio.AbstractEventLoop) -> concurrent.futures.Executor:
    """Plans delivered after a fixed simulated time, not their CPU time: a vehicle falling in PX4's LAND while
    the resumed landing is planned must not be saved or lost by the machine's load."""
    return InlineExecutor(loop, fixed_latency_s=PLAN_LATENCY_S)


def test_own_link_loss_fallback_is_resumed_when_the_link_returns(s500: Vehicle) -> None:
    # cap 0.6: PX4's LAND cannot hold this vehicle. Taken back after ~2 s in it (1 s before the ride-out ends, up
    # to 1 s more for PX4's heartbeat to show its mode), it is already falling at ~5 m/s: the landing is resumed
    # and hits slower than left in LAND, but not softly
    f = fly_virtual(s500, CAP_0_6, during=stall_into_the_fallback(), overrides=RIDE_OUT_0_5,
                    planner_pool=fixed_latency_planner)
    assert f.result.outcome == "landed", (f.result.reason, f.states())
    assert f.result.reason == ""
    states = f.states()
    assert states[states.index(State.FALLBACK):][:2] == [State.FALLBACK, State.ENGAGE]
    assert f.result.reengaged >= 1
    assert f.result.params_restored and not f.fake.armed
    left = fly_virtual(s500, CAP_0_6, during=stall_into_the_fallback(), planner_pool=fixed_latency_planner,
                       overrides={**RIDE_OUT_0_5, "connection.resume_after_link_loss": False})
    assert left.result.outcome == "fallback" and left.result.reengaged == 0
    assert left.touchdown_speed() > f.touchdown_speed() + 1.0


def test_own_link_loss_fallback_is_not_resumed_after_a_pilot_took_the_vehicle(s500: Vehicle) -> None:
    f = fly_virtual(s500, CAP_0_6, during=stall_into_the_fallback(FlightMode.POSITION), overrides=RIDE_OUT_0_5)
    assert f.result.outcome == "fallback", (f.result.reason, f.states())
    states = f.states()
    assert State.ENGAGE not in states[states.index(State.FALLBACK):]
    assert f.result.reengaged == 0
    assert f.result.params_restored


def test_own_link_loss_fallback_is_not_resumed_where_px4_lands_the_vehicle(s500: Vehicle) -> None:
    # scale 0.8: PX4's LAND holds this vehicle and lands it where it is
    f = fly_virtual(s500, SCALE_0_8, during=stall_into_the_fallback(), overrides=RIDE_OUT_0_5)
    assert f.result.outcome == "fallback", (f.result.reason, f.states())
    assert f.result.reengaged == 0
    assert f.fake.events_of("crash") == [] and not f.fake.armed


def stop_in_track(delay_s: float) -> Callable[[SimFlight], Coroutine[Any, Any, None]]:
    async def stop(f: SimFlight) -> None:
        await f.in_state(State.TRACK)
        await asyncio.sleep(delay_s)
        f.stop.set()

    return stop


def test_stop_mid_landing_at_cap_0_6_completes_it(s500: Vehicle) -> None:
    f = fly_virtual(s500, CAP_0_6, during=stop_in_track(2.0))
    assert f.result.outcome == "landed", (f.result.reason, f.states())
    assert_soft_landing(f, s500)
    assert f.result.params_restored


def test_stop_mid_landing_with_a_benign_fault_hands_over_to_land(s500: Vehicle) -> None:
    f = fly_virtual(s500, SCALE_0_8, during=stop_in_track(2.0), start=LOW_START)
    assert f.result.outcome == "fallback"
    assert f.result.reason == "shutdown requested while flying"
    modes = [e.data for e in f.fake.events_of("mode")]
    assert modes[-1]["mode"] == "LAND" and modes[-1]["reason"] == "command"
    # PX4's LAND touches down at MPC_LAND_SPEED (0.7 m/s), not the profile's limit: no crash is what counts
    assert f.fake.events_of("crash") == [] and not f.fake.armed
    assert f.result.params_restored
