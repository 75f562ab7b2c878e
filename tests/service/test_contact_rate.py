"""The accelerometer comes fast only where a touchdown can come: the landing asks the link for the contact cue's
IMU rate once, near the ground, and the jolt is still seen (the reference landing, in simulated time)."""

from __future__ import annotations

import asyncio

from test_e2e_simtime import CAP_0_6, CONTACT_LATENCY_S, SimFlight, fly_virtual

from companion.control.touchdown import TOUCH_NOISE_TIME_S
from companion.model import S
from companion.profile import Vehicle
from companion.service.config import TrackingConfig
from companion.service.flight import CONTACT_WATCH_HEIGHT_M
from companion.service.link import CONTACT_IMU_RATE_HZ, Connector
from companion.service.machine import State
from companion.service.scripted_link import ScriptedLink, scripted_connector
from companion.sim.inprocess import MSG_HIGHRES_IMU

POLL_S = 0.05
US_PER_S = 1e6


def test_the_imu_speeds_up_near_the_ground_only(s500: Vehicle) -> None:
    links: list[ScriptedLink] = []
    seen: list[tuple[float, float, int]] = []  # (fake's time, true height, HIGHRES_IMU interval)

    def wrap(inner: Connector) -> Connector:
        links.append(ScriptedLink(asyncio.get_running_loop().time, inner=inner))
        return scripted_connector(links[0])

    async def sample(f: SimFlight) -> None:
        while True:
            imu_us = f.fake.telemetry.interval_us(MSG_HIGHRES_IMU)
            seen.append((f.fake.sim_time_s, float(f.fake.state_enu[S.Z]), imu_us))
            await asyncio.sleep(POLL_S)

    f = fly_virtual(s500, CAP_0_6, wrap=wrap, during=sample)
    assert f.result.outcome == "landed", f.result.reason
    assert len(links[0].calls_of("watch_contact")) == 1
    fast_us = round(US_PER_S / CONTACT_IMU_RATE_HZ)
    tracking_from = f.transition_s(State.TRACK)
    # the approach down to the final descent at the telemetry rate, the final descent's last metre or so down to
    # the ground at the contact rate, and that long enough before the touchdown for the touch cue's noise estimate
    # to settle
    high = [us for t, z, us in seen if t > tracking_from and z > TrackingConfig().final_descent_height_m]
    assert high and all(us > fast_us for us in high)
    low = [us for t, z, us in seen if t > tracking_from and z < CONTACT_WATCH_HEIGHT_M]
    assert low and all(us == fast_us for us in low)
    assert f.touchdown_seen_s is not None
    fast_from = min(t for t, _, us in seen if t > tracking_from and us == fast_us)
    assert f.touchdown_seen_s - fast_from >= TOUCH_NOISE_TIME_S
    assert f.result.contact_cue == "touch"  # the jolt itself, in the fast stream
    assert f.transition_s(State.TOUCHDOWN) - f.touchdown_seen_s <= CONTACT_LATENCY_S
