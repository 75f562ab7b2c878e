"""The campaign's simulated-time flight against the real-time path through the real MAVSDK library.

Same case both ways (S500, motor 2 capped at 0.6 three seconds after a start 8 m up and 14 m from the site): once
in simulated time through the in-process link (what a campaign flies), once in real time, the fake on UDP and
the service through MAVSDK with the planner in its worker process (what ``companion demo`` flies). Same outcome,
touchdown speeds within 0.1 m/s (issue 14); about 25 s of wall time. The fake's estimator biases are off on both
sides: their random walk is drawn in a different order in real time (message timing), and it alone moves a
touchdown by up to ~0.15 m/s; this test is about the code path, the campaign keeps them.
"""

from __future__ import annotations

import asyncio
import dataclasses
from typing import Any

import pytest

from companion.campaign.flight import TOUCHDOWN_GRACE_S, Case, fake_config, fly
from companion.profile import Vehicle
from companion.service.config import LandingSite, ServiceConfig, with_overrides
from companion.service.landing import process_pool
from companion.service.record import FlightRecord
from companion.service.service import CompanionService
from companion.sim import FakeAutopilot, FakeConfig
from companion.sim.estimator import EstimatorConfig
from companion.sim.testing import quiet_mavsdk

__all__ = ["quiet_mavsdk"]

CASE = Case("s500", 2, "cap", 0.6, 8.0, "esc", 1, onset_s=3.0, start_east_m=10.0, start_north_m=10.0)
TOUCHDOWN_SPEED_TOLERANCE_MPS = 0.1
REAL_TIME_LIMIT_S = 60.0


async def _fly_real_time(vehicle: Vehicle, fake_cfg: FakeConfig) -> dict[str, Any]:
    """The real-time path: UDP, MAVSDK, the planner's worker process; the first touchdown's ground truth.

    The worker process is started before the fake's clock (and so the fault's) starts: on a loaded machine its
    start-up alone can outlast the onset, and a plan that misses its deadline is not what is compared here.
    """
    with process_pool() as pool:
        await asyncio.get_running_loop().run_in_executor(pool, abs, 0)
        async with FakeAutopilot(vehicle, fake_cfg) as fa:
            cfg = with_overrides(ServiceConfig(landing_sites=[LandingSite(name="home", north_m=0.0, east_m=0.0)]),
                                 {"connection.url": fa.url})
            with FlightRecord(None) as record:
                service = CompanionService(cfg, vehicle, record=record, planner_pool=pool)
                task = asyncio.create_task(service.run(asyncio.Event()))
                try:
                    touchdown = await fa.wait_for_event("touchdown", REAL_TIME_LIMIT_S)
                    await asyncio.sleep(TOUCHDOWN_GRACE_S)
                finally:
                    task.cancel()
                    await asyncio.gather(task, return_exceptions=True)
            return {"crash": bool(fa.events_of("crash")), "reason": service.result.reason, **touchdown.data}


@pytest.mark.slow(seconds=27)
def test_simulated_time_flight_matches_real_time_mavsdk(s500: Vehicle) -> None:
    fake_cfg = dataclasses.replace(fake_config(CASE), estimator=EstimatorConfig.off())
    real = asyncio.run(_fly_real_time(s500, fake_cfg))
    sim = fly(CASE, "companion", s500, fake_cfg)
    assert sim["outcome"] == "landed" and not real["crash"], (sim, real)
    assert abs(sim["impact_vertical_mps"] - real["speed_mps"]) <= TOUCHDOWN_SPEED_TOLERANCE_MPS, (
        sim["impact_vertical_mps"], real["speed_mps"])
