"""Offboard through MAVSDK: attitude tracking, setpoint-to-attitude latency, offboard-loss failsafes."""

from __future__ import annotations

import asyncio
import json
import math
import time
from typing import Any

import numpy as np
import pytest
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync, OffboardError
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from companion.frames import quat_from_euler
from companion.sim import FakeAutopilot
from companion.sim import FlightMode as SimMode

ATTITUDE_STEP_MAX_YAW_ERROR_DEG = 6.0


def _truth_euler_deg(fa: FakeAutopilot) -> tuple[float, float, float]:
    roll, pitch, yaw = fa.ned_state().euler
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


async def test_offboard_needs_a_setpoint_first(fake_factory: Any, connect: Any) -> None:
    fa = await fake_factory(spawn_enu_m=(0.0, 0.0, 10.0))
    system = await connect(fa)
    off = OffboardAsync(system)
    with pytest.raises(OffboardError) as err:
        await off.start()  # MAVSDK refuses locally
    assert "NO_SETPOINT" in err.value.result.name
    # and the fake refuses OFFBOARD without a setpoint stream (raw DO_SET_MODE)
    direct = MavlinkDirectAsync(system)
    ack = await direct.send_command(_set_mode_command(6, 0))
    assert json.loads(ack.fields_json)["result"] == 1  # MAV_RESULT_TEMPORARILY_REJECTED
    assert fa.mode is SimMode.HOLD


async def test_offboard_attitude_tracking_and_latency(fake_factory: Any, connect: Any, helpers: Any) -> None:
    fa = await fake_factory(spawn_enu_m=(0.0, 0.0, 20.0))
    system = await connect(fa)
    tel, off = TelemetryAsync(system), OffboardAsync(system)
    hover = helpers.hover_command(fa.vehicle)
    await off.set_attitude(Attitude(0.0, 0.0, 0.0, hover))
    await off.start()
    await helpers.first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 3.0, "OFFBOARD")
    assert fa.mode is SimMode.OFFBOARD

    att = await helpers.first(tel.subscribe_attitude_euler(), lambda a: True, 2.0, "attitude")
    assert abs(att.roll_deg) < 1.0 and abs(att.pitch_deg) < 1.0

    # step: 20 deg roll, -10 deg pitch, yaw 45 deg; thrust is not tilt compensated, so ask for more
    target = (20.0, -10.0, 45.0)
    thrust = hover / (math.cos(math.radians(20.0)) * math.cos(math.radians(10.0)))
    q_target = quat_from_euler(np.radians(target))
    t_send = time.monotonic()
    await off.set_attitude(Attitude(*target, thrust))
    t_rx = t_send + await helpers.wait_until(
        lambda: (
            fa.commander.offboard is not None
            and fa.commander.offboard.attitude is not None
            and abs(fa.commander.offboard.attitude.q[1] - q_target[1]) < 1e-3
        ),
        1.0,
        "setpoint at the fake",
        poll_s=0.001,
    )
    t_90 = t_send + await helpers.wait_until(
        lambda: _truth_euler_deg(fa)[0] > 0.9 * target[0], 2.0, "90 % of the roll step", poll_s=0.001
    )
    await asyncio.sleep(max(0.0, t_send + 1.0 - time.monotonic()))
    worst = 0.0
    worst_yaw = 0.0
    samples = 0
    deadline = time.monotonic() + 1.0
    async for a in tel.subscribe_attitude_euler():
        worst = max(worst, abs(a.roll_deg - target[0]), abs(a.pitch_deg - target[1]))
        worst_yaw = max(worst_yaw, abs(helpers.angle_diff_deg(a.yaw_deg, target[2])))
        samples += 1
        if time.monotonic() > deadline:
            break
    print(
        f"\nsetpoint->fake {1000 * (t_rx - t_send):.1f} ms, ->90 % roll {1000 * (t_90 - t_send):.0f} ms, "
        f"worst error 1-2 s after the step {worst:.2f} deg roll/pitch, {worst_yaw:.2f} deg yaw over {samples} samples"
    )
    assert samples >= 20
    assert worst < 3.0
    # PX4's yaw torque low-pass (MC_YAW_TQ_CUTOFF 2 Hz) makes the 45 deg yaw step overshoot: 4.1 deg on the fake,
    # 3.2 deg on PX4 v1.16 SIH's own estimate (benchmarks/data/sitl_figures.json, "attitude step")
    assert worst_yaw < ATTITUDE_STEP_MAX_YAW_ERROR_DEG
    assert t_rx - t_send < 0.1
    assert t_90 - t_send < 0.6


def _set_mode_command(main: int, sub: int) -> MavlinkMessage:
    fields = {
        "target_system": 1,
        "target_component": 1,
        "command": 176,
        "confirmation": 0,
        "param1": 129.0,  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | SAFETY_ARMED, as MAVSDK sends when armed
        "param2": float(main),
        "param3": float(sub),
        "param4": 0.0,
        "param5": 0.0,
        "param6": 0.0,
        "param7": 0.0,
    }
    return MavlinkMessage("COMMAND_LONG", 0, 0, 1, 1, json.dumps(fields))


def attitude_target(q: Any, thrust: float, yaw_rate: float | None = None) -> MavlinkMessage:
    """Raw SET_ATTITUDE_TARGET: body roll/pitch rates ignored; yaw rate used when given (type_mask bit 0x04)."""
    mask = 0x01 | 0x02 | (0x04 if yaw_rate is None else 0)
    fields = {
        "time_boot_ms": 0,
        "target_system": 1,
        "target_component": 1,
        "type_mask": mask,
        "q": [float(v) for v in q],
        "body_roll_rate": 0.0,
        "body_pitch_rate": 0.0,
        "body_yaw_rate": 0.0 if yaw_rate is None else float(yaw_rate),
        "thrust": float(thrust),
    }
    return MavlinkMessage("SET_ATTITUDE_TARGET", 0, 0, 1, 1, json.dumps(fields))


@pytest.mark.parametrize(("action", "mode"), [(4, SimMode.LAND), (5, SimMode.HOLD)])
async def test_offboard_loss_triggers_the_configured_failsafe(
    fake_factory: Any, connect: Any, helpers: Any, action: int, mode: SimMode
) -> None:
    fa = await fake_factory(spawn_enu_m=(0.0, 0.0, 15.0))
    system = await connect(fa)
    par, direct = ParamAsync(system), MavlinkDirectAsync(system)
    await par.set_param_int("COM_OBL_RC_ACT", action)
    await par.set_param_float("COM_OF_LOSS_T", 0.5)
    hover = helpers.hover_command(fa.vehicle)
    level = (1.0, 0.0, 0.0, 0.0)

    async def stream() -> None:
        while True:
            await direct.send_message(attitude_target(level, hover))
            await asyncio.sleep(0.05)

    task = asyncio.get_running_loop().create_task(stream())
    try:
        await helpers.wait_until(lambda: fa.commander.offboard is not None, 2.0, "first setpoint")
        ack = await direct.send_command(_set_mode_command(6, 0))
        assert json.loads(ack.fields_json)["result"] == 0
        assert fa.mode is SimMode.OFFBOARD
        await asyncio.sleep(1.0)
        assert fa.mode is SimMode.OFFBOARD  # a 20 Hz stream keeps it
    finally:
        task.cancel()
    ev = await fa.wait_for_event("failsafe", 3.0)
    assert fa.commander.offboard is not None
    last_setpoint_s = fa.commander.offboard.t_s
    assert ev.data["reason"] == "offboard_loss" and ev.data["COM_OBL_RC_ACT"] == action
    assert 0.5 <= ev.t_s - last_setpoint_s < 0.5 + 0.01  # COM_OF_LOSS_T after the last setpoint
    assert fa.mode is mode
    tel = TelemetryAsync(system)
    expected = FlightMode.LAND if mode is SimMode.LAND else FlightMode.HOLD
    await helpers.first(tel.subscribe_flight_mode(), lambda m: m == expected, 3.0, f"{expected} on the link")
    if mode is SimMode.LAND:
        await helpers.wait_until(lambda: fa.ned_state().vel[2] > 0.5, 3.0, "descending")
    else:
        z0 = fa.altitude_m
        await asyncio.sleep(1.0)
        assert abs(fa.altitude_m - z0) < 0.5


async def test_offboard_velocity_setpoints_ned_and_body(fake_factory: Any, connect: Any, helpers: Any) -> None:
    from mavsdk.asyncio.plugins.offboard import VelocityBodyYawspeed, VelocityNedYaw

    fa = await fake_factory(spawn_enu_m=(0.0, 0.0, 10.0), spawn_heading_deg=90.0)  # facing east
    system = await connect(fa)
    off = OffboardAsync(system)
    await off.set_velocity_ned(VelocityNedYaw(1.5, 0.0, 0.0, 90.0))
    await off.start()
    await helpers.wait_until(lambda: abs(fa.ned_state().vel[0] - 1.5) < 0.15, 3.0, "1.5 m/s north")
    assert abs(fa.ned_state().vel[1]) < 0.15
    await off.set_velocity_body(VelocityBodyYawspeed(0.0, -1.0, 0.0, 0.0))  # left of east = north
    await helpers.wait_until(lambda: abs(fa.ned_state().vel[0] - 1.0) < 0.15, 3.0, "1 m/s to the left (north)")
    assert abs(fa.ned_state().vel[1]) < 0.15 and abs(fa.altitude_m - 10.0) < 0.5
    assert fa.mode is SimMode.OFFBOARD
