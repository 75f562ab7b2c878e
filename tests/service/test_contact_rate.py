"""The accelerometer comes fast only where a touchdown can come: the landing asks the link for the contact cue's
IMU rate once, near the ground, and the jolt is still seen (the reference landing, in simulated time)."""

from __future__ import annotations

import asyncio

import pytest
from test_e2e_simtime import CAP_0_6, CONTACT_LATENCY_S, SimFlight, fly_virtual

from companion.control.touchdown import TOUCH_NOISE_TIME_S
from companion.model import S
from companion.profile import Vehicle
from companion.service.config import TrackingConfig
from companion.service.flight import CONTACT_WATCH_HEIGHT_M, CONTACT_WATCH_S, touchdown_near
from companion.service.link import CONTACT_IMU_RATE_HZ, Connector
from companion.service.machine import State
from companion.service.scripted_link import ScriptedLink, scripted_connector
from companion.service.telemetry import Kinematics
from companion.sim.inprocess import MSG_HIGHRES_IMU

POLL_S = 0.05
US_PER_S = 1e6
ROOF_CONTACT_LATENCY_S = 1.5  # by the stall or carried cue (the touch cue, at the fast stream, within 0.1 s)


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


WATCH_CASES = {  # (height above the earliest contact the estimate allows, descent speed, near)
    "hovering above the watch height": (CONTACT_WATCH_HEIGHT_M + 0.1, 0.0, False),
    "hovering below it": (CONTACT_WATCH_HEIGHT_M - 0.1, 0.0, True),
    "sinking just short of the watch time": (3.0 * CONTACT_WATCH_HEIGHT_M, 0.97 * 3.0 * CONTACT_WATCH_HEIGHT_M
                                             / CONTACT_WATCH_S, False),
    "sinking just past it": (3.0 * CONTACT_WATCH_HEIGHT_M, 1.03 * 3.0 * CONTACT_WATCH_HEIGHT_M / CONTACT_WATCH_S,
                             True),
    "climbing": (3.0 * CONTACT_WATCH_HEIGHT_M, -2.0, False),
}


@pytest.mark.parametrize(("above_m", "down_mps", "near"), WATCH_CASES.values(), ids=WATCH_CASES.keys())
def test_the_watch_is_measured_from_the_sites_ground(above_m: float, down_mps: float, near: bool) -> None:
    """A site 10 m above home: the watch is measured from its ground plus the estimate's error, not home's."""
    site_z_m, error_m = 10.0, 1.0
    kin = Kinematics((0.0, 0.0, -(site_z_m + error_m + above_m)), (0.0, 0.0, down_mps))
    assert touchdown_near(kin, site_z_m, error_m) is near


@pytest.mark.parametrize("ground_above_site_m", [1.5, 2.5])
def test_ground_higher_than_the_sites_is_noticed_and_landed_softly(s500: Vehicle, ground_above_site_m: float) -> None:
    """The site is taken lower than the real ground (a roof, a wrong site altitude), by less than the contact
    window (the final descent's height plus the estimate's error): the vehicle meets the ground above the watch
    height, so the jolt may come before the fast stream, and the estimate's cues notice the contact instead."""
    site = {"name": "home", "north_m": 0.0, "east_m": 0.0, "down_m": ground_above_site_m}
    f = fly_virtual(s500, CAP_0_6, overrides={"landing_sites": [site]})
    assert f.result.outcome == "landed", f.result.reason
    assert f.fake.events_of("crash") == []
    assert f.touchdown_speed() <= s500.limits.touchdown_speed_mps
    assert f.touchdown_seen_s is not None
    assert f.transition_s(State.TOUCHDOWN) - f.touchdown_seen_s <= ROOF_CONTACT_LATENCY_S
