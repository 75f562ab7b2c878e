"""The fake-autopilot end-to-end scenarios, against a real PX4 SITL (``make px4_sitl sihsim_quadx``).

Setup per test through MAVSDK: arm, take off, climb to 20 m at the current position; then the service runs
against the same SITL. On SIH there is no ESC telemetry, so the detector runs on actuator outputs alone; SIH
ignores per-motor failure injection, so the degraded-motor scenario needs a SITL build that honours
MAV_CMD_INJECT_FAILURE motor "slow" (e.g. Gazebo) -- it is skipped, with that reason, when the injected motor's
output does not react.
"""

from __future__ import annotations

import asyncio
import os
from typing import Any

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.failure import FailureAsync, FailureType, FailureUnit
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from companion.profile import Vehicle
from companion.service.config import LandingSite, ServiceConfig, with_overrides
from companion.service.service import CompanionService

pytestmark = pytest.mark.sitl
URL = os.environ.get("COMPANION_SITL_URL", "udpin://0.0.0.0:14540")


async def _airborne(altitude_m: float = 20.0) -> tuple[Mavsdk, Any]:
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.__aenter__()
    await m.add_any_connection(URL)
    system = await m.first_autopilot(timeout_s=20.0)
    assert system is not None, f"no PX4 on {URL}"
    param, action, telemetry = ParamAsync(system), ActionAsync(system), TelemetryAsync(system)
    await param.set_param_int("COM_OBL_RC_ACT", 4)
    await param.set_param_int("SYS_FAILURE_EN", 1)
    await param.set_param_float("MIS_TAKEOFF_ALT", altitude_m)
    await action.arm()
    await action.takeoff()
    async for pos in telemetry.subscribe_position():
        if pos.relative_altitude_m > altitude_m - 1.0:
            break
    await action.hold()
    return m, system


async def _service(stop: asyncio.Event, vehicle: Vehicle, **overrides: Any) -> CompanionService:
    cfg = with_overrides(ServiceConfig(landing_sites=[LandingSite(name="home", north_m=0.0, east_m=0.0)]),
                         {"connection.url": URL, **overrides})
    return CompanionService(cfg, vehicle)


async def test_healthy_hover_is_left_alone(s500: Vehicle) -> None:
    m, _ = await _airborne()
    try:
        stop = asyncio.Event()
        svc = await _service(stop, s500)
        asyncio.get_running_loop().call_later(15.0, stop.set)
        result = await svc.run(stop)
        assert result.outcome == "idle"
        assert result.transitions == []
    finally:
        await m.__aexit__(None, None, None)


async def test_weak_motor_is_landed(s500: Vehicle) -> None:
    m, system = await _airborne()
    try:
        telemetry = TelemetryAsync(system)
        await telemetry.set_rate_actuator_output_status(50.0)
        failure = FailureAsync(system)  # created after SYS_FAILURE_EN=1: it reads the parameter once
        before = await anext(telemetry.subscribe_actuator_output_status())
        await failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.SLOW, 2)
        await asyncio.sleep(2.0)
        after = await anext(telemetry.subscribe_actuator_output_status())
        if abs(after.actuator[1] - before.actuator[1]) < 30.0:
            pytest.skip("this SITL ignores per-motor failure injection (SIH does): no degraded motor to land")
        stop = asyncio.Event()
        svc = await _service(stop, s500)
        result = await asyncio.wait_for(svc.run(stop), 120.0)
        assert result.outcome in ("landed", "fallback"), result.reason
        assert result.detected_s is not None
    finally:
        await m.__aexit__(None, None, None)
