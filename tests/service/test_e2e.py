"""End to end: the real service, through the real MAVSDK library, against the fake PX4 over loopback UDP.

Every scenario starts airborne at the paper's point (100, 100, 20) m about the landing site at home, each fake on
a free port. Ground truth (touchdown speed, crash, final position, parameters) comes from the fake.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import sys
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from companion.cli import app
from companion.envelope import compute_envelope
from companion.model import S
from companion.profile import Vehicle
from companion.service.config import LandingSite, ServiceConfig, with_overrides
from companion.service.machine import State
from companion.service.record import FlightRecord
from companion.service.service import CompanionService, ServiceResult
from companion.sim import FakeAutopilot, FakeConfig
from companion.sim.config import NoiseConfig, ScheduledFault
from companion.sim.modes import FlightMode
from companion.sim.params import PARAM_SPECS
from companion.sim.testing import quiet_mavsdk
from companion.sim.vehicle import GustConfig

__all__ = ["quiet_mavsdk"]

START = (100.0, 100.0, 20.0)
DEFAULTS = {p.name: p.default for p in PARAM_SPECS}
During = Callable[[FakeAutopilot, CompanionService, asyncio.Event], Awaitable[None]]


@dataclass
class Flight:
    result: ServiceResult
    fake: FakeAutopilot
    records: list[dict[str, Any]]

    def states(self) -> list[State]:
        return [t.new for t in self.result.transitions]

    def touchdown_speed(self) -> float:
        return float(self.fake.events_of("touchdown")[0].data["speed_mps"])

    def setpoints(self) -> list[dict[str, Any]]:
        return [r for r in self.records if r["type"] == "setpoint"]


async def fly(
    vehicle: Vehicle, tmp_path: Path, faults: tuple[ScheduledFault, ...] = (), overrides: dict[str, Any] | None = None,
    during: During | None = None, timeout_s: float = 60.0, fake_params: dict[str, float] | None = None,
    planner_pool: Any = None, **fake_kw: Any,
) -> Flight:
    fake_cfg = FakeConfig(
        spawn_enu_m=START, faults=faults, seed=3, params={"COM_OBL_RC_ACT": 4.0, **(fake_params or {})}, **fake_kw
    )
    record_path = tmp_path / "flight.jsonl"
    async with FakeAutopilot(vehicle, fake_cfg) as fa:
        cfg = with_overrides(
            ServiceConfig(landing_sites=[LandingSite(name="home", north_m=0.0, east_m=0.0)]),
            {"connection.url": fa.url, **(overrides or {})},
        )
        stop = asyncio.Event()
        with FlightRecord(record_path) as record:
            service = CompanionService(cfg, vehicle, record=record, planner_pool=planner_pool)
            task = asyncio.create_task(service.run(stop))
            side = asyncio.create_task(during(fa, service, stop)) if during else None
            done, _ = await asyncio.wait({task}, timeout=timeout_s)
            if not done:
                stop.set()
                await task
            if side is not None:
                side.cancel()
            result = task.result()
        records = [json.loads(line) for line in record_path.read_text().splitlines()]
        return Flight(result, fa, records)


def assert_landed_at_site(f: Flight, vehicle: Vehicle, yaw_levels: tuple[str, ...]) -> None:
    assert f.result.outcome == "landed", (f.result.reason, f.states())
    assert f.states() == [State.DEGRADED, State.ENGAGE, State.PLAN, State.TRACK, State.TOUCHDOWN, State.DONE]
    assert f.result.yaw_level in yaw_levels
    assert f.fake.events_of("crash") == []
    assert f.touchdown_speed() <= vehicle.limits.touchdown_speed_mps
    x = f.fake.state_enu
    assert math.hypot(x[S.X], x[S.Y]) <= 1.0
    assert not f.fake.armed
    # PX4's parameters are back to what they were
    for name in ("MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAW_P", "MC_YR_INT_LIM", "MC_YAWRATE_FF"):
        assert f.fake.params.get(name) == pytest.approx(DEFAULTS[name], abs=1e-6), name
    assert f.result.params_restored


def assert_setpoints_in_envelope(f: Flight, vehicle: Vehicle) -> None:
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


async def test_healthy_noisy_flight_is_left_alone(s500: Vehicle, tmp_path: Path) -> None:
    async def watch(fa: FakeAutopilot, svc: CompanionService, stop: asyncio.Event) -> None:
        await asyncio.sleep(10.0)
        stop.set()

    # ESC rpm noise of 5 % (twice the default) and gusts: still no false alarm
    f = await fly(s500, tmp_path, during=watch, noise=NoiseConfig(rpm_fraction=0.05), gust=GustConfig(std_mps2=1.0))
    assert f.result.outcome == "idle"
    assert f.result.transitions == []
    assert f.fake.commander.offboard is None  # not a single setpoint
    assert abs(f.fake.state_enu[S.Z] - 20.0) < 0.5
    assert [r for r in f.records if r["type"] == "report"] == []


async def test_cap_0_6_the_case_px4_cannot_survive(s500: Vehicle, tmp_path: Path) -> None:
    f = await fly(s500, tmp_path, faults=(ScheduledFault(2.0, 2, 0.6, "cap"),))
    assert_landed_at_site(f, s500, ("torque",))
    assert_setpoints_in_envelope(f, s500)
    assert f.result.detected_s is not None and f.result.engaged_s is not None
    assert f.result.engaged_s - 2.0 < 1.5  # fault onset to offboard engaged
    assert f.result.setpoint_interval_p99_s < 0.1
    assert any(r["type"] == "plan" for r in f.records)
    # the flight record replays through the detector offline
    replay = CliRunner().invoke(app, ["detect", str(tmp_path / "flight.jsonl"), "--json", "-"])
    assert replay.exit_code == 0, replay.output
    assert 2 in json.loads(replay.output)["final"]["degraded_motors"]


async def test_cap_0_4_needs_the_yaw_torque(s500: Vehicle, tmp_path: Path) -> None:
    """T/W 1.11 with yaw relaxed: too little margin to fly to the site, so it lands below, softly."""
    f = await fly(s500, tmp_path, faults=(ScheduledFault(2.0, 2, 0.4, "cap"),))
    assert f.result.outcome == "landed", (f.result.reason, f.states())
    assert f.result.yaw_level == "torque"
    assert f.fake.events_of("crash") == [] and f.touchdown_speed() <= s500.limits.touchdown_speed_mps
    assert f.result.plan is not None
    target = f.result.plan.request.target_m
    assert math.hypot(target[0] - START[0], target[1] - START[1]) < 2.0  # the spot below, not home
    x = f.fake.state_enu
    assert math.hypot(x[S.X] - target[0], x[S.Y] - target[1]) <= 1.0
    assert_setpoints_in_envelope(f, s500)
    torques = [sp["yaw_torque"] for sp in f.setpoints() if sp["yaw_torque"] is not None]
    assert min(torques) < -0.2  # motor 2 is ccw: the torque pushes the spin (negative in NED)
    assert f.result.params_restored


async def test_scale_0_8_weak_motor(s500: Vehicle, tmp_path: Path) -> None:
    f = await fly(s500, tmp_path, faults=(ScheduledFault(2.0, 3, 0.8, "scale"),))
    # held yaw leaves T/W 1.23 at e = 0.8 but 1.14 at e = 0.77: where the conservative end of the interval falls
    # decides between yaw held and zero yaw feedback (or torque, if planned while the interval is still wide)
    assert_landed_at_site(f, s500, ("none", "zero_feedback", "torque"))
    assert f.result.plan is not None
    assert 0.7 <= f.result.plan.request.motor_limits[2] <= 0.8 + 0.03


async def test_min_distance_cost(s500: Vehicle, tmp_path: Path) -> None:
    f = await fly(
        s500, tmp_path, faults=(ScheduledFault(2.0, 2, 0.6, "cap"),), overrides={"planner.cost": "min-distance"}
    )
    assert_landed_at_site(f, s500, ("torque",))
    assert f.result.plan is not None and f.result.plan.request.cost == "min-distance"


async def test_second_motor_degrading_during_the_descent(s500: Vehicle, tmp_path: Path) -> None:
    # motor 1 (motor 2's diagonal partner) weakens halfway: a new fault, a new plan, still a soft landing
    faults = (ScheduledFault(2.0, 2, 0.6, "cap"), ScheduledFault(8.0, 1, 0.75, "scale"))
    f = await fly(s500, tmp_path, faults=faults)
    assert_landed_at_site(f, s500, ("torque",))
    assert f.result.replans >= 1
    assert f.result.plan is not None and f.result.plan.request.motor_limits[0] <= 0.78
    reports = [r for r in f.records if r["type"] == "report"]
    assert any(1 in r["report"]["degraded_motors"] and 2 in r["report"]["degraded_motors"] for r in reports)


async def test_link_loss_mid_landing_ends_in_px4_land(s500: Vehicle, tmp_path: Path) -> None:
    async def cut(fa: FakeAutopilot, svc: CompanionService, stop: asyncio.Event) -> None:
        await fa.wait_for_event("mode", 30.0, lambda e: e.data["mode"] == "OFFBOARD")
        await asyncio.sleep(3.0)
        fa.set_link(False)
        await asyncio.sleep(4.0)
        fa.set_link(True)

    f = await fly(s500, tmp_path, faults=(ScheduledFault(2.0, 3, 0.8, "scale"),), during=cut, timeout_s=90.0)
    assert f.result.outcome == "fallback"
    assert f.result.reason.startswith("link lost")
    assert [e.data["action"] for e in f.fake.events_of("failsafe")] == ["land"]  # PX4's own offboard-loss LAND
    assert f.fake.events_of("crash") == [] and not f.fake.armed
    assert f.result.params_restored


async def test_planner_deadline_missed_falls_back_to_land(s500: Vehicle, tmp_path: Path) -> None:
    class HungPlanner:
        """An executor whose work never finishes (a wedged worker process)."""

        def submit(self, fn: Any, *args: Any) -> Any:
            import concurrent.futures

            return concurrent.futures.Future()

        def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
            return None

    f = await fly(
        s500, tmp_path, faults=(ScheduledFault(2.0, 3, 0.8, "scale"),), planner_pool=HungPlanner(), timeout_s=90.0
    )
    assert f.result.outcome == "fallback"
    assert "deadline" in f.result.reason
    assert f.states()[:3] == [State.DEGRADED, State.ENGAGE, State.PLAN]  # held offboard while it planned
    assert f.fake.events_of("crash") == [] and not f.fake.armed
    assert any(e.data["mode"] == "LAND" for e in f.fake.events_of("mode"))


async def test_offboard_rejected_falls_back_to_land(s500: Vehicle, tmp_path: Path) -> None:
    f = await fly(
        s500, tmp_path, faults=(ScheduledFault(2.0, 3, 0.8, "scale"),), fake_params={"SIM_OFFB_REJECT": 1.0},
        timeout_s=90.0,
    )
    assert f.result.outcome == "fallback"
    assert f.result.reason.startswith("offboard rejected")
    assert f.fake.events_of("crash") == [] and not f.fake.armed


async def test_pilot_mode_change_stands_down_at_once(s500: Vehicle, tmp_path: Path) -> None:
    switched: list[float] = []

    async def pilot(fa: FakeAutopilot, svc: CompanionService, stop: asyncio.Event) -> None:
        await fa.wait_for_event("mode", 30.0, lambda e: e.data["mode"] == "OFFBOARD")
        await asyncio.sleep(2.0)
        switched.append(svc.now())
        fa.pilot_mode(FlightMode.LAND)

    f = await fly(s500, tmp_path, faults=(ScheduledFault(2.0, 3, 0.8, "scale"),), during=pilot, timeout_s=90.0)
    assert f.result.outcome == "stood_down"
    assert "LAND" in f.result.reason
    # no setpoint after the switch beyond the one in flight
    late = [sp for sp in f.setpoints() if sp["t_s"] > switched[0] + 0.15]
    assert late == []
    assert [e.data["reason"] for e in f.fake.events_of("mode") if e.data["mode"] == "LAND"] == ["pilot"]
    assert f.fake.events_of("crash") == [] and not f.fake.armed


async def test_dry_run_never_sends_a_setpoint(s500: Vehicle, tmp_path: Path) -> None:
    async def watch(fa: FakeAutopilot, svc: CompanionService, stop: asyncio.Event) -> None:
        await asyncio.sleep(6.0)
        stop.set()

    f = await fly(s500, tmp_path, faults=(ScheduledFault(2.0, 3, 0.8, "scale"),), overrides={"dry_run": True},
                  during=watch)
    assert f.result.outcome == "dry_run"
    assert f.states() == [State.DEGRADED, State.PLAN, State.MONITOR]
    assert f.result.plan is not None and f.result.plan.feasible
    assert f.fake.commander.offboard is None
    assert f.fake.params.get("MC_YAWRATE_P") == pytest.approx(DEFAULTS["MC_YAWRATE_P"])
    assert f.setpoints() == []


async def test_sigterm_while_flying_hands_over_to_land(s500: Vehicle, tmp_path: Path) -> None:
    fake_cfg = FakeConfig(spawn_enu_m=START, faults=(ScheduledFault(2.0, 3, 0.8, "scale"),), seed=5,
                          params={"COM_OBL_RC_ACT": 4.0})
    config = tmp_path / "companion.toml"
    async with FakeAutopilot(s500, fake_cfg) as fa:
        config.write_text(f'[connection]\nurl = "{fa.url}"\n\n[[landing_sites]]\nnorth_m = 0.0\neast_m = 0.0\n')
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "companion", "run", "--config", str(config),
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        await fa.wait_for_event("mode", 40.0, lambda e: e.data["mode"] == "OFFBOARD")
        await asyncio.sleep(2.0)
        proc.send_signal(signal.SIGTERM)
        out, err = await asyncio.wait_for(proc.communicate(), 90.0)
        assert b"shutdown requested while flying" in out, err.decode()[-2000:]
        assert proc.returncode == 1
        modes = [e.data for e in fa.events_of("mode")]
        assert modes[-1]["mode"] == "LAND" and modes[-1]["reason"] == "command"
        assert fa.events_of("crash") == [] and not fa.armed
        assert fa.params.get("MC_YAWRATE_P") == pytest.approx(DEFAULTS["MC_YAWRATE_P"])
