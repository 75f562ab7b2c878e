"""The fake through the real MAVSDK 4 client: discovery, health, arm, takeoff, Hold, Land, auto-disarm."""

from __future__ import annotations

import asyncio
import socket
from typing import Any

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode as MavsdkFlightMode

from companion.profile import bundled_profile_path, load_profile
from companion.sim import FakeAutopilot
from companion.sim import FlightMode as SimMode


async def test_discovery_health_and_identity(fake: FakeAutopilot, connect: Any, helpers: Any) -> None:
    system = await connect(fake)
    tel, info = TelemetryAsync(system), InfoAsync(system)
    # concurrently: each stream comes at PX4's rate (heartbeat 1 Hz, home 0.5 Hz)
    health, mode, landed, home, version = await asyncio.gather(
        helpers.first(tel.subscribe_health(), lambda h: h.is_armable, 5.0, "armable"),
        helpers.first(tel.subscribe_flight_mode(), lambda m: True, 3.0, "flight mode"),
        helpers.first(tel.subscribe_landed_state(), lambda s: True, 3.0, "landed state"),
        helpers.first(tel.subscribe_home(), lambda h: True, 5.0, "home"),
        info.get_version(),
    )
    assert health.is_home_position_ok
    assert health.is_global_position_ok and health.is_local_position_ok
    assert (version.flight_sw_major, version.flight_sw_minor) == (1, 16)
    assert mode == FlightMode.HOLD
    assert landed == LandedState.ON_GROUND
    assert abs(home.latitude_deg - fake.config.home_lat_deg) < 1e-6
    assert abs(home.absolute_altitude_m - fake.config.home_alt_m) < 0.01


@pytest.mark.slow(seconds=20)
async def test_arm_takeoff_hold_land_disarm(fake: FakeAutopilot, connect: Any, helpers: Any) -> None:
    system = await connect(fake)
    tel, act, par = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
    await helpers.first(tel.subscribe_health(), lambda h: h.is_armable, 5.0, "armable")
    # PX4 parameters that shorten the test without changing what is tested
    await par.set_param_float("MPC_TKO_SPEED", 3.0)
    await par.set_param_float("MPC_LAND_SPEED", 0.9)
    await par.set_param_float("MPC_Z_V_AUTO_DN", 2.5)
    await par.set_param_float("MPC_LAND_ALT1", 6.0)
    await par.set_param_float("MPC_LAND_ALT2", 2.0)
    await par.set_param_float("COM_DISARM_LAND", 0.5)
    await act.set_takeoff_altitude(10.0)
    assert await par.get_param_float("MIS_TAKEOFF_ALT") == 10.0

    await act.arm()
    await helpers.first(tel.subscribe_armed(), lambda a: a, 2.0, "armed")
    await act.takeoff()
    await helpers.first(tel.subscribe_flight_mode(), lambda m: m == MavsdkFlightMode.TAKEOFF, 2.0, "TAKEOFF")
    pos = await helpers.first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 9.5, 12.0, "10 m")
    assert pos.relative_altitude_m < 10.6
    # PX4 switches to Hold when the takeoff altitude is reached; Hold keeps it
    await helpers.wait_until(lambda: fake.mode is SimMode.HOLD, 5.0, "Hold after takeoff")
    await act.hold()
    await asyncio.sleep(1.0)
    assert abs(fake.altitude_m - 10.0) < 0.3
    x, y = fake.state_enu[0], fake.state_enu[1]
    assert abs(x) < 0.3 and abs(y) < 0.3

    await act.land()
    await helpers.first(tel.subscribe_landed_state(), lambda s: s == LandedState.LANDING, 2.0, "LANDING")
    await helpers.first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 15.0, "ON_GROUND")
    await helpers.first(tel.subscribe_armed(), lambda a: not a, 3.0, "auto-disarm")
    touchdown = fake.events_of("touchdown")
    assert len(touchdown) == 1
    assert 0.6 < touchdown[0].data["speed_mps"] < 1.0  # MPC_LAND_SPEED 0.9, below the crash threshold
    assert not fake.events_of("crash")
    assert [e.data["reason"] for e in fake.events_of("disarmed")] == ["auto_disarm_landed"]


async def test_disarm_in_air_is_denied(fake_factory: Any, connect: Any) -> None:
    fa = await fake_factory(spawn_enu_m=(0.0, 0.0, 5.0))
    system = await connect(fa)
    act = ActionAsync(system)
    try:
        await act.disarm()
        raise AssertionError("disarm in flight must be denied")
    except ActionError as e:
        assert "DENIED" in e.result.name
    assert fa.armed


async def test_udpin_client_through_configured_remote(fake_factory: Any) -> None:
    """A ``udpin://`` client is silent until it hears us: the fake's remote (PX4's 14540 link) reaches it."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        client_port = s.getsockname()[1]
    fa = await fake_factory(remote=f"127.0.0.1:{client_port}")
    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{client_port}")
        system = await m.first_autopilot(timeout_s=5.0)
        assert system is not None
        tel = TelemetryAsync(system)
        health = None
        async for h in tel.subscribe_health():
            if h.is_armable:
                health = h
                break
        assert health is not None
        # MAVSDK answered, so the fake now also knows it as its peer; both are the same address
        assert fa.endpoint.peer is not None and fa.endpoint.peer[1] == client_port


async def test_other_profile_and_config_limits(fake_factory: Any, connect: Any, helpers: Any) -> None:
    """The X500 profile hovers at its own command; configured limits and explicit parameters both apply."""
    x500 = load_profile(bundled_profile_path("x500"))
    fa = await fake_factory(
        x500, spawn_enu_m=(5.0, -5.0, 8.0), motor_limits=(1.0, 0.9, 1.0, 1.0), params={"SIM_MOT3_EFF": 0.95}
    )
    assert fa.airframe.effectiveness.tolist() == [1.0, 0.9, 0.95, 1.0]
    assert [e.data["motor"] for e in fa.events_of("fault")] == [2, 3]
    system = await connect(fa)
    pos = await helpers.first(TelemetryAsync(system).subscribe_position_velocity_ned(), lambda p: True, 2.0, "pos")
    assert (pos.position.north_m, pos.position.east_m, pos.position.down_m) == pytest.approx((-5.0, 5.0, -8.0), abs=0.2)
    await asyncio.sleep(1.0)
    assert fa.state_enu[:3].tolist() == pytest.approx([5.0, -5.0, 8.0], abs=0.2)
    assert np.mean(fa.motors.commands) == pytest.approx(helpers.hover_command(x500), abs=0.03)
    at = fa.sim_time_s + 0.3
    fa.schedule_fault(at, 4, 0.8, "scale")
    ev = await fa.wait_for_event("fault", 2.0, where=lambda e: e.data["motor"] == 4)
    assert ev.t_s == pytest.approx(at, abs=0.005) and ev.data["source"] == "scheduled"
    assert fa.motors.laws == ("cap", "cap", "cap", "scale")
