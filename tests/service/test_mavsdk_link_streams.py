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
NOT_STREAMED_US = 0  # PX4's and the fake's answer for a stream it has not got at all
CHANGED_INTERVAL_US = 200_000


async def test_exclusive_link_quiets_the_unread_streams_and_restores_their_intervals() -> None:
    vehicle = load_profile(bundled_profile_path("s500"))
    async with FakeAutopilot(vehicle, FakeConfig(spawn_enu_m=(0.0, 0.0, 10.0))) as fa:
        # a rate someone set before (not the autopilot's default): closing must restore this one
        fa.telemetry.set_interval(UNREAD_STREAMS["VFR_HUD"], CHANGED_INTERVAL_US, fa.sim_time_s)
        before = {i: fa.telemetry.interval_us(i) for i in UNREAD_STREAMS.values()}
        sent = {i for i, us in before.items() if us != NOT_STREAMED_US}
        assert {UNREAD_STREAMS[n] for n in ("VFR_HUD", "GLOBAL_POSITION_INT", "ATTITUDE_QUATERNION")} <= sent
        assert all(us > 0 for i, us in before.items() if i in sent)
        async with MavsdkLink(fa.url, TelemetryHub.create(time.monotonic), exclusive=True) as link:
            # every stream is answered, as PX4 does (interval 0 for one not streamed): none waits for the timeout
            assert await link._intervals_us(UNREAD_STREAMS.values()) == before
            await link.request_rates(RATE_HZ, RATE_HZ)
            during = {i: fa.telemetry.interval_us(i) for i in UNREAD_STREAMS.values()}
            assert during == {i: OFF_US if i in sent else NOT_STREAMED_US for i in before}
        assert {i: fa.telemetry.interval_us(i) for i in UNREAD_STREAMS.values()} == before
