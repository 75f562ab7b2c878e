"""End to end through the real MAVSDK library: the service against the fake PX4 over loopback UDP, in real time.

Only what needs MAVSDK is flown here (discovery of the autopilot's ids, the UDP link, a ``companion run``
subprocess); every other scenario flies the same service code in simulated time (``test_e2e_simtime.py``), with
the same assertions. Each fake binds a free port.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from test_e2e_simtime import (
    CAP_0_6,
    DEFAULTS,
    LOW_START,
    NEAR_START,
    SCALE_0_8,
    START,
    SimFlight,
    assert_landed_at_site,
    assert_setpoints_in_envelope,
    run_flight,
)
from typer.testing import CliRunner

from companion.cli import app
from companion.profile import Vehicle
from companion.service.config import LandingSite, ServiceConfig, with_overrides
from companion.service.record import FlightRecord
from companion.service.service import CompanionService
from companion.sim import FakeAutopilot, FakeConfig
from companion.sim.testing import quiet_mavsdk

__all__ = ["quiet_mavsdk"]

During = Callable[[SimFlight], Coroutine[Any, Any, None]]


async def fly(
    vehicle: Vehicle, tmp_path: Path, faults: tuple[Any, ...], during: During | None = None, timeout_s: float = 60.0,
    start: tuple[float, float, float] = START, overrides: dict[str, Any] | None = None, **fake_kw: Any,
) -> SimFlight:
    loop = asyncio.get_running_loop()
    fake_cfg = FakeConfig(spawn_enu_m=start, faults=faults, seed=3, params={"COM_OBL_RC_ACT": 4.0}, **fake_kw)
    record_path = tmp_path / "flight.jsonl"
    async with FakeAutopilot(vehicle, fake_cfg) as fa:
        cfg = with_overrides(ServiceConfig(landing_sites=[LandingSite(name="home", north_m=0.0, east_m=0.0)]),
                             {"connection.url": fa.url, **(overrides or {})})
        with FlightRecord(record_path) as record:
            service = CompanionService(cfg, vehicle, clock=loop.time, record=record)
            f = SimFlight(service, fa, asyncio.Event(), record_path=record_path)
            f.result = await run_flight(f, during, timeout_s)
        f.records = [json.loads(line) for line in record_path.read_text().splitlines()]
        return f


@dataclass
class Subprocess:
    fake: FakeAutopilot
    returncode: int | None
    out: bytes
    err: bytes


async def link_loss(vehicle: Vehicle, tmp_path: Path) -> SimFlight:
    async def cut(f: SimFlight) -> None:
        await f.fake.wait_for_event("mode", 30.0, lambda e: e.data["mode"] == "OFFBOARD")
        await asyncio.sleep(3.0)
        f.fake.set_link(False)
        await asyncio.sleep(4.0)
        f.fake.set_link(True)

    return await fly(vehicle, tmp_path, SCALE_0_8, during=cut, timeout_s=90.0, start=LOW_START)


async def sigterm_while_flying(vehicle: Vehicle, tmp_path: Path) -> Subprocess:
    fake_cfg = FakeConfig(spawn_enu_m=LOW_START, faults=SCALE_0_8, seed=5, params={"COM_OBL_RC_ACT": 4.0})
    config = tmp_path / "companion.toml"
    async with FakeAutopilot(vehicle, fake_cfg) as fa:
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
        return Subprocess(fa, proc.returncode, out, err)


@pytest.mark.slow(seconds=25)
async def test_cap_0_6_on_system_5_lands_at_the_site(s500: Vehicle, tmp_path: Path) -> None:
    """The case PX4 cannot survive, with the autopilot on system id 5: every id comes from discovery."""
    # what is under test is the real-time path: a quicker straight descent at the end (10 s, not 15 s)
    quick_end = {"tracking.final_descent_speed_mps": 0.3}
    f = await fly(s500, tmp_path, CAP_0_6, system_id=5, start=NEAR_START, overrides=quick_end)
    assert_landed_at_site(f, s500, ("torque",))
    assert_setpoints_in_envelope(f, s500)
    assert f.result.setpoint_interval_p99_s < 0.1
    # the flight record replays through the detector offline
    replay = CliRunner().invoke(app, ["detect", str(f.record_path), "--json", "-"])
    assert replay.exit_code == 0, replay.output
    assert 2 in json.loads(replay.output)["final"]["degraded_motors"]


@pytest.mark.slow(seconds=28)
async def test_link_loss_mid_landing_ends_in_px4_land(s500: Vehicle, tmp_path: Path) -> None:
    f = await link_loss(s500, tmp_path)
    assert f.result.outcome == "fallback"
    assert f.result.reason.startswith("link lost")
    assert [e.data["action"] for e in f.fake.events_of("failsafe")] == ["land"]  # PX4's own offboard-loss LAND
    assert f.fake.events_of("crash") == [] and not f.fake.armed
    assert f.result.params_restored


@pytest.mark.slow(seconds=22)
async def test_sigterm_while_flying_hands_over_to_land(s500: Vehicle, tmp_path: Path) -> None:
    p = await sigterm_while_flying(s500, tmp_path)
    assert b"shutdown requested while flying" in p.out, p.err.decode()[-2000:]
    assert p.returncode == 1
    modes = [e.data for e in p.fake.events_of("mode")]
    assert modes[-1]["mode"] == "LAND" and modes[-1]["reason"] == "command"
    assert p.fake.events_of("crash") == [] and not p.fake.armed
    assert p.fake.params.get("MC_YAWRATE_P") == pytest.approx(DEFAULTS["MC_YAWRATE_P"])
