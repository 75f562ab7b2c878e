"""The MAVLink surface: stream rates, parameters from MAVSDK, malformed input, unknown commands."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import struct
import time
from typing import Any

import pytest
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from companion.profile import Vehicle
from companion.service.hub import TelemetryHub
from companion.service.link import esc_info_rate_hz
from companion.sim import FakeAutopilot, FakeConfig
from companion.sim.dialect import load_dialect
from companion.sim.inprocess import InProcessLink
from companion.sim.virtual_time import run_virtual


def command(cmd: int, *params: float) -> MavlinkMessage:
    p = [*params, *([0.0] * (7 - len(params)))]
    fields = {"target_system": 1, "target_component": 1, "command": cmd, "confirmation": 0}
    fields.update({f"param{i + 1}": float(v) for i, v in enumerate(p)})
    return MavlinkMessage("COMMAND_LONG", 0, 0, 1, 1, json.dumps(fields))


async def ack_result(direct: MavlinkDirectAsync, msg: MavlinkMessage) -> int:
    ack = await direct.send_command(msg)
    return int(json.loads(ack.fields_json)["result"])


async def measured_rate(direct: MavlinkDirectAsync, name: str, seconds: float) -> float:
    times: list[float] = []

    async def count() -> None:
        async for _ in direct.subscribe_message(name):
            times.append(time.monotonic())

    task = asyncio.get_running_loop().create_task(count())
    await asyncio.sleep(0.3)  # let the subscription register and the new interval take hold
    times.clear()
    await asyncio.sleep(seconds)
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    return len(times) / seconds


async def test_set_message_interval_changes_the_measured_rate(fake: FakeAutopilot, connect: Any) -> None:
    system = await connect(fake)
    direct = MavlinkDirectAsync(system)
    lpos = 32  # LOCAL_POSITION_NED, 30 Hz by default
    assert await ack_result(direct, command(511, lpos, 1e6 / 5.0)) == 0
    slow = await measured_rate(direct, "LOCAL_POSITION_NED", 1.0)
    assert await ack_result(direct, command(511, lpos, 1e6 / 80.0)) == 0
    fast = await measured_rate(direct, "LOCAL_POSITION_NED", 1.0)
    assert await ack_result(direct, command(511, lpos, -1)) == 0
    off = await measured_rate(direct, "LOCAL_POSITION_NED", 0.5)
    assert await ack_result(direct, command(511, lpos, 0)) == 0  # back to the default
    default = await measured_rate(direct, "LOCAL_POSITION_NED", 1.0)
    print(f"\nLOCAL_POSITION_NED: 5 Hz -> {slow:.0f}, 80 Hz -> {fast:.0f}, off -> {off:.0f}, default -> {default:.0f}")
    assert 4 <= slow <= 6
    assert 70 <= fast <= 85
    assert off == 0
    assert 26 <= default <= 32
    # MAVSDK's own API sends the same command
    tel = TelemetryAsync(system)
    await tel.set_rate_actuator_output_status(25.0)
    assert 22 <= await measured_rate(direct, "ACTUATOR_OUTPUT_STATUS", 1.0) <= 27
    # not a stream of this autopilot
    assert await ack_result(direct, command(511, 9999, 1e5)) == 3


async def test_no_esc_telemetry_like_sih(fake_factory: Any, connect: Any) -> None:
    fa = await fake_factory(esc_telemetry=False, spawn_enu_m=(0.0, 0.0, 10.0))
    system = await connect(fa)
    direct = MavlinkDirectAsync(system)
    assert await ack_result(direct, command(511, 291, 1e6 / 50.0)) == 0  # accepted, as PX4 does ...
    assert await measured_rate(direct, "ESC_STATUS", 0.7) == 0  # ... but there is no ESC data to send
    assert await ack_result(direct, command(511, 375, 1e6 / 20.0)) == 0
    outputs: list[dict[str, Any]] = []

    async def grab() -> None:
        async for m in direct.subscribe_message("ACTUATOR_OUTPUT_STATUS"):
            outputs.append(json.loads(m.fields_json))

    task = asyncio.get_running_loop().create_task(grab())
    await asyncio.sleep(0.6)
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    assert outputs
    last = outputs[-1]
    assert last["active"] == 4  # PX4 puts the output count here
    assert all(1400.0 < us < 1620.0 for us in last["actuator"][:4])  # hover, PWM microseconds
    assert all(v == 0.0 for v in last["actuator"][4:])


async def test_actuator_outputs_read_900_when_disarmed(fake: FakeAutopilot, connect: Any) -> None:
    system = await connect(fake)
    tel = TelemetryAsync(system)
    await tel.set_rate_actuator_output_status(20.0)
    async for o in tel.subscribe_actuator_output_status():
        assert o.active == 4
        assert list(o.actuator[:4]) == [900.0] * 4
        break


async def test_params_int_and_float_from_mavsdk(fake: FakeAutopilot, connect: Any) -> None:
    system = await connect(fake)
    par = ParamAsync(system)
    assert await par.get_param_float("MPC_THR_HOVER") == pytest.approx(0.5)
    assert await par.get_param_int("COM_OBL_RC_ACT") == 0
    assert await par.get_param_int("SYS_FAILURE_EN") == 0
    await par.set_param_int("COM_OBL_RC_ACT", 4)
    await par.set_param_float("MC_YAWRATE_K", 0.0)
    await par.set_param_float("MPC_LAND_SPEED", 0.45)
    assert await par.get_param_int("COM_OBL_RC_ACT") == 4
    assert await par.get_param_float("MC_YAWRATE_K") == 0.0
    assert fake.params.get("MPC_LAND_SPEED") == pytest.approx(0.45)
    assert fake.cascade.gains.rate.p[2] == 0.0  # K scales P, I, D
    # PX4 does not range-check: -1 is accepted
    await par.set_param_float("MC_YAW_P", -1.0)
    assert fake.params.get("MC_YAW_P") == -1.0
    # types are strict, as with PX4: the wrong getter or setter fails
    with pytest.raises(ParamError) as err:
        await par.get_param_float("COM_OBL_RC_ACT")
    assert err.value.result.name == "WRONG_TYPE"
    with pytest.raises(ParamError):
        await par.set_param_float("COM_OBL_RC_ACT", 5.0)
    assert fake.params.get_int("COM_OBL_RC_ACT") == 4
    everything = await par.get_all_params()
    ints = {p.name: p.value for p in everything.int_params}
    floats = {p.name: p.value for p in everything.float_params}
    assert len(ints) + len(floats) == len(fake.params)
    assert ints["SIM_MOT3_LAW"] == 0 and floats["SIM_MOT_SLOW_EFF"] == pytest.approx(0.6)
    for name in ("MPC_THR_HOVER", "COM_OF_LOSS_T", "MC_YAWRATE_FF", "MC_YR_INT_LIM", "SIM_MOT1_EFF"):
        assert name in floats
    for name in ("COM_OBL_RC_ACT", "SYS_FAILURE_EN", "COM_ACT_FAIL_ACT"):
        assert name in ints


def _frame(mav: Any, msg: Any) -> bytes:
    return bytes(msg.pack(mav))


async def test_malformed_packets_and_unknown_commands_do_not_crash_it(
    fake_factory: Any, connect: Any, helpers: Any
) -> None:
    fa = await fake_factory(spawn_enu_m=(0.0, 0.0, 10.0))
    system = await connect(fa)
    direct = MavlinkDirectAsync(system)
    assert await ack_result(direct, command(31999, 1, 2, 3)) == 3  # MAV_RESULT_UNSUPPORTED
    assert await ack_result(direct, command(176, 1, 42, 0)) == 2  # a mode PX4 does not have

    dialect = load_dialect()
    mav = dialect.MAVLink(None, srcSystem=7, srcComponent=1)
    good = _frame(mav, mav.command_long_encode(1, 1, 31998, 0, 0, 0, 0, 0, 0, 0, 0))
    arm_nan = _frame(mav, mav.command_long_encode(1, 1, 400, 0, math.nan, 0, 0, 0, 0, 0, 0))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown_id = bytearray(good)
    unknown_id[7:10] = struct.pack("<I", 0xABCDE)[:3]
    garbage = [
        b"",
        b"\x00",
        b"\xfd",
        b"hello, autopilot",
        bytes(range(256)) * 4,
        good[:7],  # truncated header
        good[:-3],  # truncated payload
        bytes(bad_crc),
        bytes(unknown_id),
        b"\xfe\x09\x00\x01\x01\x00" + b"\x00" * 11,  # MAVLink 1 heartbeat with a wrong CRC
        good + b"\xfd\xff\xff",  # a good frame followed by junk in the same datagram
        arm_nan,
    ]
    before = fa.endpoint.rx_errors
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)  # the fake runs on this loop: never block it
        for g in garbage:
            s.sendto(g, ("127.0.0.1", fa.port))
        acks: dict[int, int] = {}
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and len(acks) < 2:
            try:
                data = s.recv(4096)
            except BlockingIOError:
                await asyncio.sleep(0.005)
                continue
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_ACK" and m.target_system == 7:
                    acks[m.command] = m.result
    assert acks == {31998: 3, 400: 2}  # answered to the raw socket: unknown -> UNSUPPORTED, NaN arm -> DENIED
    assert fa.armed
    assert fa.endpoint.rx_errors > before
    # and it still flies and talks to MAVSDK
    await asyncio.sleep(0.3)
    assert fa.endpoint.handler_errors == 0
    assert abs(fa.altitude_m - 10.0) < 0.3
    assert await ParamAsync(system).get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
    assert await ack_result(direct, command(520, 1)) == 0  # REQUEST_AUTOPILOT_CAPABILITIES
    await helpers.wait_until(lambda: fa.endpoint.peer is not None, 1.0, "peer")


def test_inprocess_link_asks_for_the_rates_of_the_link_seam(s500: Vehicle) -> None:
    async def rates() -> dict[int, int]:
        loop = asyncio.get_running_loop()
        fake = FakeAutopilot(s500, FakeConfig(spawn_enu_m=(0.0, 0.0, 10.0)))
        try:
            async with InProcessLink(fake, TelemetryHub.create(loop.time), loop.time) as link:
                await fake.start(udp=False)
                await link.request_rates(50.0, 40.0)
                return {msg_id: fake.telemetry.interval_us(msg_id) for msg_id in (32, 30, 105, 375, 291, 290)}
        finally:
            await fake.stop()

    # position, attitude, IMU and outputs at the telemetry rate, ESC_STATUS at the ESC rate, ESC_INFO lower
    assert run_virtual(rates()) == {32: 20_000, 30: 20_000, 105: 20_000, 375: 20_000, 291: 25_000,
                                    290: round(1e6 / esc_info_rate_hz(40.0))}
    assert esc_info_rate_hz(40.0) < 40.0
