"""End to end in simulated time: a building between the faulty vehicle and its landing site.

The service's configuration names a 40 m tall building on the straight line from the start (100, 100, 20) to
the site at home; the fake flies the S500 with motor 2 capped at 0.6. The ground truth of the whole flight
(sampled at 20 Hz from the fake) must stay clear of the building by its margin less the tracking error, and the
vehicle must still land softly at the site.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
from test_e2e_simtime import CAP_0_6, SimFlight, assert_landed_at_site, fly_virtual

from companion.model import S
from companion.planner.zones import clearance_m, zones_from_config
from companion.profile import Vehicle
from companion.service.config import ServiceConfig

BUILDING = {"name": "building", "shape": "prism", "ceiling_m": 40.0, "margin_m": 5.0,
            "vertices_ne_m": [[40.0, 40.0], [40.0, 60.0], [60.0, 60.0], [60.0, 40.0]]}
TRACKING_ALLOWANCE_M = 3.0  # of the 5 m margin the flown path may use up
SAMPLE_S = 0.05


def test_the_landing_flies_around_a_building_in_the_way(s500: Vehicle) -> None:
    truth: list[tuple[float, float, float]] = []

    async def sample(f: SimFlight) -> None:
        while True:
            x = f.fake.state_enu
            truth.append((float(x[S.X]), float(x[S.Y]), float(x[S.Z])))
            await asyncio.sleep(SAMPLE_S)

    f = fly_virtual(s500, CAP_0_6, overrides={"keep_out": [BUILDING]}, during=sample)
    assert_landed_at_site(f, s500, ("torque", "zero_feedback", "none"))
    (zone,) = zones_from_config(ServiceConfig.model_validate({"keep_out": [BUILDING]}).keep_out, None)
    path = np.array(truth)
    # the straight line would cut through it: the clearance is real, not a coincidence of the route
    straight = np.linspace(path[0], [0.0, 0.0, 3.0], 200)
    assert float(np.min(clearance_m(zone, straight))) < 0.0
    assert float(np.min(clearance_m(zone, path))) >= BUILDING["margin_m"] - TRACKING_ALLOWANCE_M  # type: ignore[operator]
    assert f.result.plan is not None and f.result.plan.request.keep_out == (zone,)
    assert math.hypot(path[-1][0], path[-1][1]) <= 1.0
