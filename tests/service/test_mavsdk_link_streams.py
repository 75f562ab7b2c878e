"""The exclusive MAVSDK link against the fake autopilot through real MAVSDK: the unread streams go off while it
is open and back to the intervals they had when it closes."""

from __future__ import annotations

import time

from companion.profile import bundled_profile_path, load_profile
from companion.service.hub import TelemetryHub
from companion.service.mavsdk_link import UNREAD_STREAMS, MavsdkLink
from companion.sim import FakeAutopilot, FakeConfig

RATE_HZ = 50.0
OFF_US = -1  # the fake's interval for a stream it does not send
CHANGED_INTERVAL_US = 200_000


async def test_exclusive_link_quiets_the_unread_streams_and_restores_their_intervals() -> None:
    vehicle = load_profile(bundled_profile_path("s500"))
    async with FakeAutopilot(vehicle, FakeConfig(spawn_enu_m=(0.0, 0.0, 10.0))) as fa:
        # a rate someone set before (not the autopilot's default): closing must restore this one
        fa.telemetry.set_interval(UNREAD_STREAMS["VFR_HUD"], CHANGED_INTERVAL_US, fa.sim_time_s)
        before = {i: fa.telemetry.interval_us(i) for i in UNREAD_STREAMS.values()}
        assert all(us > 0 for us in before.values())
        async with MavsdkLink(fa.url, TelemetryHub.create(time.monotonic), exclusive=True) as link:
            await link.request_rates(RATE_HZ, RATE_HZ)
            assert {i: fa.telemetry.interval_us(i) for i in UNREAD_STREAMS.values()} == dict.fromkeys(before, OFF_US)
        assert {i: fa.telemetry.interval_us(i) for i in UNREAD_STREAMS.values()} == before
