"""Degraded motors seen through MAVSDK, as on PX4: failure injection, the effectiveness parameter, yaw relief.

The S500 hovers at a motor command h ~ 0.51. With zero yaw torque a weak motor capped at e needs about
4h - 3e^2 of command (the fake's allocator: u_i = T + r_i R + p_i P + y_i Y), so e = 0.6 is marginal for this
airframe (~1.0; 1.005 with the idle offset) while PX4's SIH quad (h ~ 0.48) just holds; e = 0.65 clearly holds.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mavsdk.asyncio.plugins.failure import FailureAsync, FailureError, FailureType, FailureUnit
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from companion.model.motor import command_from_pwm, rpm_from_command
from companion.sim import FakeAutopilot, read_record
from companion.sim import FlightMode as SimMode

ZEROED_K = {"MC_YAWRATE_K": 0.0, "MC_YAW_P": 0.0, "MC_YR_INT_LIM": 0.0}
ZEROED_PID = {"MC_YAWRATE_P": 0.0, "MC_YAWRATE_I": 0.0, "MC_YAWRATE_D": 0.0, "MC_YAW_P": 0.0, "MC_YR_INT_LIM": 0.0}


@dataclass
class Samples:
    """What a client sees, collected in the background: (t, value) pairs."""

    esc_rpm: list[tuple[float, list[int]]] = field(default_factory=list)
    esc_info: list[tuple[float, dict[str, Any]]] = field(default_factory=list)
    outputs_us: list[tuple[float, list[float]]] = field(default_factory=list)
    down_m: list[tuple[float, float]] = field(default_factory=list)
    yaw_rate_dps: list[tuple[float, float]] = field(default_factory=list)

    def since(self, series: list[tuple[float, Any]], t: float) -> list[Any]:
        return [v for ts, v in series if ts >= t]


@contextlib.asynccontextmanager
async def watch(system: Any, outputs_hz: float = 20.0) -> AsyncIterator[Samples]:
    tel, direct = TelemetryAsync(system), MavlinkDirectAsync(system)
    await tel.set_rate_actuator_output_status(outputs_hz)
    s = Samples()

    async def esc() -> None:
        async for m in direct.subscribe_message("ESC_STATUS"):
            s.esc_rpm.append((time.monotonic(), json.loads(m.fields_json)["rpm"]))

    async def info() -> None:
        async for m in direct.subscribe_message("ESC_INFO"):
            s.esc_info.append((time.monotonic(), json.loads(m.fields_json)))

    async def outputs() -> None:
        async for o in tel.subscribe_actuator_output_status():
            s.outputs_us.append((time.monotonic(), list(o.actuator[:4])))

    async def position() -> None:
        async for p in tel.subscribe_position_velocity_ned():
            s.down_m.append((time.monotonic(), p.position.down_m))

    async def rates() -> None:
        async for r in tel.subscribe_attitude_angular_velocity_body():
            s.yaw_rate_dps.append((time.monotonic(), math.degrees(r.yaw_rad_s)))

    loop = asyncio.get_running_loop()
    tasks = [loop.create_task(f()) for f in (esc, info, outputs, position, rates)]
    try:
        yield s
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


def mean_commands(s: Samples, since: float, fa: FakeAutopilot) -> np.ndarray[Any, Any]:
    out = np.array(s.since(s.outputs_us, since))
    assert len(out) >= 5, "too few ACTUATOR_OUTPUT_STATUS samples"
    return np.asarray(command_from_pwm(out, fa.vehicle).mean(axis=0))


async def spawn(fake_factory: Any, connect: Any, altitude_m: float = 20.0, **config: Any) -> tuple[FakeAutopilot, Any]:
    fa = await fake_factory(spawn_enu_m=(0.0, 0.0, altitude_m), **config)
    return fa, await connect(fa)


async def set_params(par: ParamAsync, values: dict[str, float]) -> None:
    for name, v in values.items():
        await par.set_param_float(name, v)


# ---------------------------------------------------------------------------------------------- injection


async def test_failure_plugin_injects_slow_off_and_ok(fake_factory: Any, connect: Any, helpers: Any) -> None:
    fa, system = await spawn(fake_factory, connect)
    par = ParamAsync(system)
    with pytest.raises(FailureError) as err:  # SYS_FAILURE_EN=0, as PX4's default
        await FailureAsync(system).inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)
    # MAVSDK says DISABLED once its own read of SYS_FAILURE_EN has completed; before that it sends the
    # command and the fake denies it, as PX4 does
    assert err.value.result.name in ("DISABLED", "DENIED")
    assert fa.airframe.effectiveness.tolist() == [1.0, 1.0, 1.0, 1.0]
    await par.set_param_int("SYS_FAILURE_EN", 1)
    # MAVSDK 4.1's Failure plugin reads SYS_FAILURE_EN once, when it is created (its param-change
    # subscription never fires): create it after enabling
    failure = FailureAsync(system)
    async with watch(system) as s:
        await helpers.wait_until(lambda: len(s.esc_info) > 0, 2.0, "ESC_INFO")
        assert s.esc_info[-1][1]["info"] == 0b1111 and s.esc_info[-1][1]["count"] == 4

        await failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.SLOW, 2)
        assert fa.airframe.effectiveness.tolist() == [1.0, 0.6, 1.0, 1.0]  # SIM_MOT_SLOW_EFF
        assert await par.get_param_float("SIM_MOT2_EFF") == pytest.approx(0.6)
        fault = fa.events_of("fault")[-1]
        assert fault.data == {"motor": 2, "effectiveness": pytest.approx(0.6), "law": "cap", "source": "inject_slow"}

        await failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OK, 0)  # 0 = all motors
        assert fa.airframe.effectiveness.tolist() == [1.0, 1.0, 1.0, 1.0]

        with pytest.raises(FailureError) as err:
            await failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.STUCK, 1)
        assert err.value.result.name == "UNSUPPORTED"

        t_off = time.monotonic()
        await failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 3)
        await helpers.wait_until(lambda: len(s.since(s.esc_info, t_off + 0.15)) >= 2, 2.0, "ESC_INFO after off")
        info = s.since(s.esc_info, t_off + 0.15)[-1]
        assert info["info"] == 0b1011  # ESC 3 offline
        assert info["failure_flags"] == [0, 0, 64, 0]  # ESC_FAILURE_GENERIC
        rpm = s.since(s.esc_rpm, t_off + 0.15)[-1]
        assert rpm[2] == 0 and max(rpm[0], rpm[1], rpm[3]) > 1000  # the others still spin (tumbling)
    assert fa.airframe.rpm[2] < 50.0  # the rotor has spun down


# ---------------------------------------------------------------------------------------------- laws


async def test_scale_law_lowers_rpm_per_command_by_its_factor(fake_factory: Any, connect: Any, helpers: Any) -> None:
    fa, system = await spawn(fake_factory, connect)
    par = ParamAsync(system)
    async with watch(system) as s:
        await par.set_param_int("SIM_MOT2_LAW", 1)  # scale
        await par.set_param_float("SIM_MOT2_EFF", 0.8)
        await asyncio.sleep(2.0)  # the controllers settle
        t0 = time.monotonic()
        await asyncio.sleep(1.5)
        rpm = np.array(s.since(s.esc_rpm, t0), dtype=float)
        cmd = mean_commands(s, t0, fa)
    assert len(rpm) >= 10
    ratio = rpm.mean(axis=0) / rpm_from_command(cmd, fa.vehicle)
    print(f"\nscale 0.8: rpm / healthy rpm(command) = {np.round(ratio, 3)}, commands {np.round(cmd, 3)}")
    assert ratio[1] == pytest.approx(0.8, abs=0.02)
    for i in (0, 2, 3):
        assert ratio[i] == pytest.approx(1.0, abs=0.02)
    assert cmd[1] > cmd[0] + 0.15  # a scaled motor is visible at any command: PX4 commands it higher
    assert abs(fa.altitude_m - 20.0) < 0.5


async def test_cap_is_invisible_at_0p8_and_raises_the_command_at_0p7(
    fake_factory: Any, connect: Any, helpers: Any
) -> None:
    fa, system = await spawn(fake_factory, connect)
    par = ParamAsync(system)
    hover = helpers.hover_command(fa.vehicle)
    async with watch(system) as s:
        await par.set_param_float("SIM_MOT1_EFF", 0.8)
        await asyncio.sleep(1.0)
        t0 = time.monotonic()
        await asyncio.sleep(0.7)
        at_08 = mean_commands(s, t0, fa)
        await par.set_param_float("SIM_MOT1_EFF", 0.7)
        await asyncio.sleep(1.0)
        t1 = time.monotonic()
        await asyncio.sleep(0.7)
        at_07 = mean_commands(s, t1, fa)
    print(f"\ncap 0.8 commands {np.round(at_08, 3)}; cap 0.7 commands {np.round(at_07, 3)}; hover {hover:.3f}")
    assert np.all(np.abs(at_08 - hover) < 0.03)  # cap above the hover speed: nothing shows
    assert at_07[0] > 0.9  # the weak motor is pushed up ...
    assert np.all(at_07[1:] < hover + 0.03)  # ... the others stay near (partner: below) hover


async def test_cap_0p6_with_stock_gains_sinks_and_crashes(
    fake_factory: Any, connect: Any, helpers: Any, tmp_path: Path
) -> None:
    record = tmp_path / "cap06.jsonl"
    fa, system = await spawn(fake_factory, connect, record_path=record)
    async with watch(system) as s:
        await asyncio.sleep(0.2)
        t_fault = time.monotonic()
        fa.set_motor_limit(1, 0.6, "cap")
        crash = await fa.wait_for_event("crash", 8.0)
        cmd = mean_commands(s, t_fault + 0.5, fa)
        down = s.since(s.down_m, t_fault + 1.0)
    fault = fa.events_of("fault")[0]
    print(f"\ncap 0.6 stock: ground {crash.t_s - fault.t_s:.1f} s after the fault at {crash.data['speed_mps']:.1f} m/s")
    assert cmd[0] > 0.95  # weak motor saturated
    assert cmd[1] < cmd[2] and cmd[1] < 0.45  # its diagonal partner pulled down to keep roll/pitch
    assert down[-1] - down[0] > 3.0  # lost altitude (NED down grows)
    assert crash.data["speed_mps"] > fa.config.crash_speed_mps
    await fa.stop()
    lines = read_record(record)
    assert lines[0]["kind"] == "header" and lines[0]["profile"] == "S500"
    states = [ln for ln in lines if ln["kind"] == "state"]
    events = [ln["event"] for ln in lines if ln["kind"] == "event"]
    assert {"fault", "touchdown", "crash", "disarmed"} <= set(events)
    before = [ln for ln in states if ln["t"] < fault.t_s]
    assert before and all(ln["effectiveness"] == [1.0, 1.0, 1.0, 1.0] for ln in before)
    assert states[-1]["effectiveness"] == [0.6, 1.0, 1.0, 1.0] and states[-1]["laws"][0] == "cap"
    assert states[-1]["pos_enu"][2] == 0.0
    assert len(states) > 50 * 3  # 50 Hz truth


# ---------------------------------------------------------------------------------------------- yaw relief


@pytest.mark.parametrize(
    ("cap", "zeroing", "holds"),
    [(0.65, ZEROED_K, True), (0.6, ZEROED_PID, False)],
    ids=["cap0.65-K0-holds", "cap0.6-PID0-marginal"],
)
async def test_zeroed_yaw_feedback_spins_and_frees_thrust(
    fake_factory: Any, connect: Any, cap: float, zeroing: dict[str, float], holds: bool
) -> None:
    fa, system = await spawn(fake_factory, connect)
    par = ParamAsync(system)
    await set_params(par, zeroing)
    async with watch(system) as s:
        fa.set_motor_limit(1, cap)
        await asyncio.sleep(2.5)  # spin-up
        t0 = time.monotonic()
        await asyncio.sleep(3.0)
        down = np.array(s.since(s.down_m, t0))
        spin = np.array(s.since(s.yaw_rate_dps, t0))
        cmd = mean_commands(s, t0, fa)
    sink = (down[-1] - down[0]) / 3.0
    print(
        f"\ncap {cap} yaw feedback zeroed: spin {np.mean(spin):.0f} deg/s, sink {sink:.2f} m/s, "
        f"altitude {-down[-1]:.1f} m, commands {np.round(cmd, 2)}"
    )
    assert np.mean(spin) < -60.0  # spinning (FRD yaw rate negative: counter-clockwise seen from above)
    assert cmd[1] < cmd[2] - 0.15 and abs(cmd[2] - cmd[3]) < 0.05  # partner low, the other pair high and equal
    if holds:
        assert abs(sink) < 0.15 and abs(fa.altitude_m - 20.0) < 1.0
        assert cmd[0] < 0.98  # no longer saturated
    else:
        # S500: 4h - 3e^2 ~ 1.0 -> the weak motor sits at the limit and the vehicle sinks slowly
        assert cmd[0] > 0.97
        assert 0.1 < sink < 1.2  # far slower than with stock gains (> 2 m/s after 3 s)


async def test_cap_0p4_zeroed_yaw_feedback_is_not_enough(fake_factory: Any, connect: Any) -> None:
    fa, system = await spawn(fake_factory, connect)
    await set_params(ParamAsync(system), ZEROED_K)
    async with watch(system) as s:
        t_fault = time.monotonic()
        fa.set_motor_limit(1, 0.4)
        await asyncio.sleep(3.0)
        down = s.since(s.down_m, t_fault)
        cmd = mean_commands(s, t_fault + 1.0, fa)
    print(f"\ncap 0.4 zeroed: lost {down[-1] - down[0]:.1f} m in 3 s, commands {np.round(cmd, 2)}")
    assert cmd[0] > 0.97  # still saturated: the allocator asks for zero yaw torque
    assert down[-1] - down[0] > 3.0


async def test_cap_0p4_yaw_torque_via_body_yaw_rate_holds_altitude(
    fake_factory: Any, connect: Any, helpers: Any
) -> None:
    """MC_YAWRATE_P/I/D = 0, FF = 1: SET_ATTITUDE_TARGET.body_yaw_rate becomes a yaw torque; ~-(T - e^2 + 0.03)."""
    cap = 0.4
    fa, system = await spawn(fake_factory, connect)
    par, direct = ParamAsync(system), MavlinkDirectAsync(system)
    await set_params(par, {**ZEROED_PID, "MC_YAWRATE_FF": 1.0})
    hover = helpers.hover_command(fa.vehicle)
    z_ref = -20.0
    state = {"down": z_ref, "vd": 0.0, "thrust": hover, "integral": 0.0, "torque": 0.0}

    async def track() -> None:
        tel = TelemetryAsync(system)
        async for p in tel.subscribe_position_velocity_ned():
            state["down"], state["vd"] = p.position.down_m, p.velocity.down_m_s

    def setpoint(thrust: float, yaw_rate: float) -> MavlinkMessage:
        fields = {
            "time_boot_ms": 0,
            "target_system": 1,
            "target_component": 1,
            "type_mask": 0x01 | 0x02,  # roll/pitch rates ignored, yaw rate used
            "q": [1.0, 0.0, 0.0, 0.0],
            "body_roll_rate": 0.0,
            "body_pitch_rate": 0.0,
            "body_yaw_rate": yaw_rate,
            "thrust": thrust,
        }
        return MavlinkMessage("SET_ATTITUDE_TARGET", 0, 0, 1, 1, json.dumps(fields))

    async def control(torque_on: asyncio.Event) -> None:
        dt = 0.02
        while True:
            err = state["down"] - z_ref  # > 0: below the reference
            state["integral"] = min(max(state["integral"] + 0.05 * err * dt, -0.2), 0.2)
            thrust = min(max(hover + 0.08 * err + 0.12 * state["vd"] + state["integral"], 0.1), 0.95)
            torque = -(thrust - cap**2 + 0.03) if torque_on.is_set() else 0.0
            state["thrust"], state["torque"] = thrust, torque
            await direct.send_message(setpoint(thrust, torque))
            await asyncio.sleep(dt)

    torque_on = asyncio.Event()
    loop = asyncio.get_running_loop()
    tasks = [loop.create_task(track()), loop.create_task(control(torque_on))]
    try:
        await helpers.wait_until(lambda: fa.commander.offboard is not None, 2.0, "setpoints")
        ack = await direct.send_command(
            MavlinkMessage(
                "COMMAND_LONG",
                0,
                0,
                1,
                1,
                json.dumps(
                    {
                        "target_system": 1,
                        "target_component": 1,
                        "command": 176,
                        "confirmation": 0,
                        "param1": 129.0,
                        "param2": 6.0,
                        "param3": 0.0,
                        "param4": 0.0,
                        "param5": 0.0,
                        "param6": 0.0,
                        "param7": 0.0,
                    }
                ),
            )
        )
        assert json.loads(ack.fields_json)["result"] == 0 and fa.mode is SimMode.OFFBOARD
        async with watch(system) as s:
            torque_on.set()
            fa.set_motor_limit(1, cap)
            await asyncio.sleep(3.0)
            t0 = time.monotonic()
            await asyncio.sleep(3.0)
            down = np.array(s.since(s.down_m, t0))
            spin = np.array(s.since(s.yaw_rate_dps, t0))
            cmd = mean_commands(s, t0, fa)
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    print(
        f"\ncap 0.4 with yaw torque {state['torque']:.2f}: altitude {-down.min():.1f}..{-down.max():.1f} m, "
        f"spin {np.mean(spin):.0f} deg/s, commands {np.round(cmd, 2)}"
    )
    assert fa.mode is SimMode.OFFBOARD
    assert np.all(np.abs(down - z_ref) < 1.5)
    assert np.mean(spin) < -200.0
    assert cmd[0] < 0.5 and cmd[2] > 0.8  # the ccw pair is pulled down, the cw pair carries the thrust
