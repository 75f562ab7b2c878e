"""The campaign's simulated-time flight against the real-time path through the real MAVSDK library.

Same case both ways (S500, motor 2 capped at 0.6 two seconds after a start 5 m up and 8.5 m from the site):
once in simulated time through the in-process link (what a campaign flies), once as ``companion demo`` flies
it, in real time over UDP through MAVSDK with the planner in its worker process. Same outcome, and touchdown
speeds within 0.1 m/s (issue 14); about 20 s of wall time. Where it lands is not compared: in real time a
late ESC sample can make the first estimate weaker and the landing go to the spot below instead of the site.
"""

from __future__ import annotations

import asyncio

from companion.campaign.flight import Case, fly
from companion.demo import DemoSpec, run_demo
from companion.profile import Vehicle
from companion.sim.testing import quiet_mavsdk

__all__ = ["quiet_mavsdk"]

START_ENU_M = (6.0, 6.0, 5.0)
ONSET_S = 2.0
TOUCHDOWN_SPEED_TOLERANCE_MPS = 0.1


def test_simulated_time_flight_matches_real_time_mavsdk(s500: Vehicle) -> None:
    case = Case("s500", 2, "cap", 0.6, START_ENU_M[2], "esc", 1, onset_s=ONSET_S,
                start_east_m=START_ENU_M[0], start_north_m=START_ENU_M[1])
    real = asyncio.run(run_demo(s500, DemoSpec(motor_limits=(1.0, 0.6, 1.0, 1.0), fault_at_s=ONSET_S, seed=case.seed,
                                         start_enu_m=START_ENU_M, timeout_s=60.0)))
    sim = fly(case, "companion", s500)
    assert real.summary["outcome"] == "landed", real.summary
    assert sim["outcome"] == "landed", sim
    assert abs(sim["impact_vertical_mps"] - real.summary["touchdown_speed_mps"]) <= TOUCHDOWN_SPEED_TOLERANCE_MPS, (
        sim["impact_vertical_mps"], real.summary["touchdown_speed_mps"])
