"""The default stream set: PX4 v1.16's onboard MAVLink instance's, each stream switchable, none drawing noise it
should not."""

from __future__ import annotations

import asyncio
import json
from collections import Counter
from typing import Any

import pytest
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

from companion.profile import Vehicle
from companion.sim import DEFAULT_STREAM_RATES_HZ, FakeAutopilot, FakeConfig
from companion.sim.config import NOISE_RATES_HZ
from companion.sim.dialect import load_dialect
from companion.sim.virtual_time import run_virtual

# PX4 v1.16 SITL, S500 SIH hovering, the onboard instance (mavlink_main.cpp, MAVLINK_MODE_ONBOARD), no rates
# requested: the streams that carry data, in Hz. HEARTBEAT is PX4's fixed 1 Hz, MISSION_CURRENT the mission
# manager's 1 Hz, CURRENT_EVENT_SEQUENCE the events protocol's every 3 s.
PX4_V116_ONBOARD_HZ = {
    "ATTITUDE": 100.0, "HIGHRES_IMU": 50.0, "ATTITUDE_QUATERNION": 50.0, "GLOBAL_POSITION_INT": 50.0,
    "LOCAL_POSITION_NED": 30.0, "ODOMETRY": 30.0, "TIMESYNC": 10.0, "ALTITUDE": 10.0, "DISTANCE_SENSOR": 10.0,
    "ESC_INFO": 10.0, "ESC_STATUS": 10.0, "ATTITUDE_TARGET": 10.0, "POSITION_TARGET_LOCAL_NED": 10.0,
    "SERVO_OUTPUT_RAW": 10.0, "VFR_HUD": 10.0, "POSITION_TARGET_GLOBAL_INT": 10.0, "GPS_RAW_INT": 8.0,
    "EXTENDED_SYS_STATE": 5.0, "SYS_STATUS": 5.0, "HEARTBEAT": 1.0, "MISSION_CURRENT": 1.0,
    "ESTIMATOR_STATUS": 1.0, "OPEN_DRONE_ID_LOCATION": 1.0, "OPEN_DRONE_ID_SYSTEM": 1.0, "PING": 1.0,
    "SCALED_PRESSURE": 1.0, "SYSTEM_TIME": 1.0, "LINK_NODE_STATUS": 1.0, "BATTERY_STATUS": 0.5,
    "CURRENT_MODE": 0.5, "HOME_POSITION": 0.5, "VIBRATION": 0.5, "TIME_ESTIMATE_TO_TARGET": 0.5,
    "CURRENT_EVENT_SEQUENCE": 1.0 / 3.0,
}
ON_REQUEST = {"ACTUATOR_OUTPUT_STATUS", "HIL_STATE_QUATERNION"}  # PX4 streams them only when asked
NOISY = ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "GPS_RAW_INT",
         "ESC_STATUS", "HIGHRES_IMU")
WINDOW_S = 9.0
HOVER = (10.0, 10.0, 20.0)
CMD_SET_MESSAGE_INTERVAL, CMD_GET_MESSAGE_INTERVAL = 511, 510
PEER = ("test", 1)


def test_the_default_streams_are_px4_v116_onboard() -> None:
    on = {name: hz for name, hz in DEFAULT_STREAM_RATES_HZ.items() if hz > 0.0}
    assert on == PX4_V116_ONBOARD_HZ
    assert set(DEFAULT_STREAM_RATES_HZ) - set(on) == ON_REQUEST
    assert sum(on.values()) == pytest.approx(439.3, abs=1.0)  # messages/s, as SITL sent them


def _listen(fake: FakeAutopilot) -> list[Any]:
    """Everything the fake sends, as message objects (an in-process peer that reads all)."""
    got: list[Any] = []
    fake.endpoint.local_sink = got.append
    fake.endpoint.peer = PEER
    return got


def _fly(s500: Vehicle, config: FakeConfig, commands: list[tuple[float, float]] | None = None) -> list[Any]:
    """Hover for WINDOW_S of simulated time (after ``commands``: SET_MESSAGE_INTERVAL msg id, interval us)."""

    async def main() -> list[Any]:
        fake = FakeAutopilot(s500, config)
        got = _listen(fake)
        await fake.start(udp=False)
        tx = load_dialect().MAVLink(None, srcSystem=255, srcComponent=190)
        for msg_id, interval_us in commands or []:
            fake.deliver(tx.command_long_encode(1, 1, CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us,
                                                0, 0, 0, 0, 0), PEER)
        got.clear()
        await asyncio.sleep(WINDOW_S)
        await fake.stop()
        return got

    return run_virtual(main())


def test_each_default_stream_at_its_rate_with_messages_that_pack(s500: Vehicle) -> None:
    got = _fly(s500, FakeConfig(spawn_enu_m=HOVER))
    counts = Counter(m.get_type() for m in got)
    for name, hz in PX4_V116_ONBOARD_HZ.items():
        assert abs(counts[name] - hz * WINDOW_S) <= 1, (name, counts[name])
    mav = load_dialect().MAVLink(None, srcSystem=1, srcComponent=1)
    last = {m.get_type(): m for m in got}
    for msg in last.values():
        assert mav.decode(bytearray(msg.pack(mav))).get_type() == msg.get_type()  # in range, and it round-trips
    assert last["POSITION_TARGET_LOCAL_NED"].z == pytest.approx(-HOVER[2])
    assert last["DISTANCE_SENSOR"].current_distance == pytest.approx(HOVER[2] * 100.0, abs=20)
    assert last["ALTITUDE"].altitude_relative == pytest.approx(HOVER[2], abs=0.2)
    assert last["ODOMETRY"].x == pytest.approx(HOVER[1], abs=0.2)  # NED north is ENU y
    assert last["SERVO_OUTPUT_RAW"].servo1_raw > 1000


def test_on_the_ground_no_position_target_is_sent(s500: Vehicle) -> None:
    counts = Counter(m.get_type() for m in _fly(s500, FakeConfig()))
    assert counts["POSITION_TARGET_LOCAL_NED"] == counts["POSITION_TARGET_GLOBAL_INT"] == 0  # no controller runs
    assert counts["ODOMETRY"] > 0


def test_every_stream_set_to_minus_one_stops_and_0_restores_it(s500: Vehicle) -> None:
    m = load_dialect()
    ids = {name: int(getattr(m, f"MAVLINK_MSG_ID_{name}")) for name in PX4_V116_ONBOARD_HZ}
    got = _fly(s500, FakeConfig(spawn_enu_m=HOVER), [(msg_id, -1) for msg_id in ids.values()])
    assert {msg.get_type() for msg in got} & set(ids) == set()
    restored = _fly(s500, FakeConfig(spawn_enu_m=HOVER),
                    [(msg_id, -1) for msg_id in ids.values()] + [(msg_id, 0) for msg_id in ids.values()])
    assert {msg.get_type() for msg in restored} >= set(ids)


def test_get_message_interval_reports_the_new_streams(s500: Vehicle) -> None:
    async def main() -> dict[str, int]:
        fake = FakeAutopilot(s500, FakeConfig())
        got = _listen(fake)
        await fake.start(udp=False)
        tx = load_dialect().MAVLink(None, srcSystem=255, srcComponent=190)
        for msg_id, interval_us in ((331, -1), (331, 0), (36, 1e6 / 20.0)):  # ODOMETRY off, default; SERVO 20 Hz
            fake.deliver(tx.command_long_encode(1, 1, CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us,
                                                0, 0, 0, 0, 0), PEER)
            fake.deliver(tx.command_long_encode(1, 1, CMD_GET_MESSAGE_INTERVAL, 0, msg_id, 0, 0, 0, 0, 0, 0), PEER)
        await fake.stop()
        answers = [msg for msg in got if msg.get_type() == "MESSAGE_INTERVAL"]
        return {f"{a.message_id}:{i}": int(a.interval_us) for i, a in enumerate(answers)}

    assert run_virtual(main()) == {"331:0": -1, "331:1": round(1e6 / 30.0), "36:2": 50000}


def _noisy_values(s500: Vehicle, config: FakeConfig) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {name: [] for name in NOISY}
    for msg in _fly(s500, config):
        if msg.get_type() in out:
            out[msg.get_type()].append(json.dumps(msg.to_dict(), sort_keys=True))
    return out


def test_the_streams_without_noise_take_no_draw(s500: Vehicle) -> None:
    """The noisy streams' values are the same whether the other streams run or not."""
    quiet = {name: 0.0 for name in DEFAULT_STREAM_RATES_HZ if name not in NOISY}
    full = _noisy_values(s500, FakeConfig(spawn_enu_m=HOVER, seed=3))
    alone = _noisy_values(s500, FakeConfig(spawn_enu_m=HOVER, seed=3, stream_rates_hz=quiet))
    assert full == alone and all(full.values())


def test_px4_rates_draw_the_noise_of_the_old_rates(s500: Vehicle) -> None:
    """ATTITUDE at PX4's 100 Hz draws its noise at 50 Hz (likewise GLOBAL_POSITION_INT 50/30, GPS_RAW_INT 8/5):
    every other noisy stream gets the draws it got when those streams were sent at the old rates."""
    old = _noisy_values(s500, FakeConfig(spawn_enu_m=HOVER, seed=4, stream_rates_hz=NOISE_RATES_HZ))
    new = _noisy_values(s500, FakeConfig(spawn_enu_m=HOVER, seed=4))
    for name in set(NOISY) - set(NOISE_RATES_HZ):
        assert new[name] == old[name], name
    assert len(new["ATTITUDE"]) == 2 * len(old["ATTITUDE"]) - 1


async def test_mavsdk_decodes_the_streams_the_dialect_adds(fake: FakeAutopilot, connect: Any) -> None:
    """Their layouts (and so CRC_EXTRA) are MAVSDK's too: it parses each one."""
    direct = MavlinkDirectAsync(await connect(fake))
    names = ("LINK_NODE_STATUS", "TIME_ESTIMATE_TO_TARGET", "CURRENT_EVENT_SEQUENCE", "CURRENT_MODE")

    async def one(name: str) -> dict[str, Any]:
        async for msg in direct.subscribe_message(name):
            fields: dict[str, Any] = json.loads(msg.fields_json)
            return fields
        raise AssertionError(f"no {name}")

    seen = await asyncio.wait_for(asyncio.gather(*(one(n) for n in names)), 8.0)
    assert seen[1]["safe_return"] == -1 and seen[3]["custom_mode"] == fake.mode.custom_mode
