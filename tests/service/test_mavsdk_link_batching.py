"""The MAVSDK link's telemetry batching and per-state rates, without MAVSDK on the other end."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from types import SimpleNamespace
from typing import Any

import pytest

from companion.control.setpoint import AttitudeSetpoint
from companion.errors import ConfigError
from companion.service.config import parse_config
from companion.service.hub import TelemetryHub, Topic
from companion.service.link import CONTACT_IMU_RATE_HZ, ESC_INFO_MAX_RATE_HZ
from companion.service.mavsdk_link import (
    ESC_SILENT_S,
    INTERVAL_DEFAULT_US,
    INTERVAL_OFF_US,
    LAZY_BACKLOG,
    MAV_CMD_GET_MESSAGE_INTERVAL,
    MONITOR_STATE_RATE_HZ,
    UNREAD_STREAMS,
    MavsdkLink,
    _Batches,
    _on_change,
)
from companion.service.telemetry import RawMessage

SETTLE_S = 0.05  # long enough for the loop to run what a push scheduled


async def test_every_waking_sample_is_delivered_at_once_and_in_order() -> None:
    loop = asyncio.get_running_loop()
    got: list[tuple[float, int]] = []
    batches = _Batches(loop)

    def deliver(v: int) -> None:
        got.append((loop.time(), v))

    def producer() -> None:  # a MAVSDK-like thread: 100 samples at 1 kHz
        for k in range(100):
            batches.push(deliver, k)
            time.sleep(0.001)

    t0 = loop.time()
    thread = threading.Thread(target=producer)
    thread.start()
    await asyncio.to_thread(thread.join)
    await asyncio.sleep(SETTLE_S)
    batches.close()
    assert [v for _, v in got] == list(range(100))  # every sample, in order
    assert got[0][0] - t0 < SETTLE_S  # no drain period to wait for
    assert batches.delivered == 100


async def test_monitoring_wakes_once_per_evidence_frame_and_takes_the_other_streams_along() -> None:
    loop = asyncio.get_running_loop()
    batches = _Batches(loop)
    got: list[str] = []
    lazy = [lambda v, name=name: got.append(f"{name}{v}") for name in "abcd"]

    def producer() -> None:  # 20 intervals: four streams that do not wake the loop, then an ESC frame
        for k in range(20):
            for s in lazy:
                batches.push(s, k, False)
            batches.push(lambda v: got.append(f"esc{v}"), k)
            time.sleep(0.005)

    thread = threading.Thread(target=producer)
    thread.start()
    await asyncio.to_thread(thread.join)
    await asyncio.sleep(SETTLE_S)
    batches.close()
    assert len(got) == 100
    assert got[:5] == ["a0", "b0", "c0", "d0", "esc0"]
    assert batches.batches <= 20  # at most one wakeup per ESC frame, none for the samples that went with them


async def test_evidence_wakes_the_loop_once_per_paced_batch_and_every_frame_once_the_pace_drops() -> None:
    loop = asyncio.get_running_loop()
    batches = _Batches(loop)
    got: list[str] = []
    pace = [3]
    batches.after_batch = lambda: pace[0]

    async def frame(k: int) -> None:  # an ESC frame with an actuator sample before it, from a MAVSDK-like thread
        await asyncio.to_thread(batches.push, got.append, f"act{k}", False)
        await asyncio.to_thread(batches.push, got.append, f"esc{k}", True, True)
        await asyncio.sleep(SETTLE_S)

    await frame(0)  # the first batch: one frame (the pace is asked after it)
    assert got == ["act0", "esc0"] and batches.batches == 1
    await frame(1)
    await frame(2)
    assert got[2:] == [] and batches.batches == 1  # two of three: held
    await frame(3)
    assert got[2:] == ["act1", "esc1", "act2", "esc2", "act3", "esc3"] and batches.batches == 2
    await frame(4)
    assert got[8:] == []
    pace[0] = 1  # the detector may trip on the next sample: a status change drains, and the held frame goes
    await asyncio.to_thread(batches.push, got.append, "status", True)
    await asyncio.sleep(SETTLE_S)
    assert got[8:] == ["act4", "esc4", "status"]
    await frame(5)
    batches.close()
    assert got[11:] == ["act5", "esc5"]  # one at a time from now on


async def test_a_failing_pace_falls_back_to_every_frame_and_the_stream_goes_on() -> None:
    loop = asyncio.get_running_loop()
    batches = _Batches(loop)
    got: list[int] = []

    def broken() -> int:
        raise ZeroDivisionError

    batches.after_batch = broken
    for k in range(3):
        await asyncio.to_thread(batches.push, got.append, k, True, True)
        await asyncio.sleep(SETTLE_S)
    batches.close()
    assert got == [0, 1, 2] and batches.after_batch is None and batches.evidence_batch == 1


def test_status_streams_wake_the_loop_only_when_their_value_changes() -> None:
    wakes = _on_change()
    assert [wakes(v) for v in ("HOLD", "HOLD", "HOLD", "OFFBOARD", "OFFBOARD", "HOLD")] == [
        True, False, False, True, False, True]


@pytest.mark.parametrize("one_at_a_time", [False, True])  # monitoring, and one sample per iteration in flight
async def test_lazy_samples_ride_with_the_next_waking_one_or_wake_the_loop_when_they_pile_up(
    one_at_a_time: bool,
) -> None:
    loop = asyncio.get_running_loop()
    batches = _Batches(loop)
    batches.one_at_a_time = one_at_a_time
    got: list[str] = []
    for k in range(3):  # accelerometer samples alone: nothing is delivered
        await asyncio.to_thread(batches.push, got.append, f"imu{k}", False)
    await asyncio.sleep(SETTLE_S)
    assert got == [] and batches.batches == 0
    await asyncio.to_thread(batches.push, got.append, "esc", True)  # a waking sample takes them along, in order
    await asyncio.sleep(SETTLE_S)
    assert got == ["imu0", "imu1", "imu2", "esc"]
    got.clear()
    for k in range(LAZY_BACKLOG):  # the other streams stopped: a backlog wakes the loop by itself
        await asyncio.to_thread(batches.push, got.append, f"imu{k}", False)
    await asyncio.sleep(SETTLE_S)
    batches.close()
    assert got == [f"imu{k}" for k in range(LAZY_BACKLOG)]


async def test_a_subscriber_sees_every_sample_of_a_stream_even_two_in_one_batch() -> None:
    loop = asyncio.get_running_loop()
    topic: Topic[RawMessage] = TelemetryHub.create(loop.time).esc_status
    seen: list[str] = []
    latest: list[str] = []  # what a latest-value reader woken by the batch finds

    async def reader() -> None:
        stamped = await topic.next_after(0, 1.0)
        assert stamped is not None
        latest.append(stamped.value.fields_json)

    topic.subscribe(lambda value, _t_s: seen.append(value.fields_json))
    task = asyncio.create_task(reader())
    await asyncio.sleep(0)
    batches = _Batches(loop)
    for k in range(5):  # all queued before the loop runs: one batch holding five samples of one stream
        batches.push(topic.publish, RawMessage(str(k)))
    await asyncio.sleep(SETTLE_S)
    await task
    batches.close()
    assert seen == ["0", "1", "2", "3", "4"]
    assert latest == ["4"]  # delivered in one callback: the waiting reader wakes after the whole batch
    assert batches.batches == 1


async def test_malformed_sample_is_dropped_and_the_stream_goes_on() -> None:
    loop = asyncio.get_running_loop()
    batches = _Batches(loop)
    got: list[float] = []

    def deliver(v: Any) -> None:
        got.append(float(v))  # "x" raises ValueError

    for v in ("1", "x", "3"):
        batches.push(deliver, v)
        await asyncio.sleep(SETTLE_S)
    batches.close()
    assert got == [1.0, 3.0]


async def test_closed_batches_deliver_nothing_even_from_a_thread_after_the_loop_is_gone() -> None:
    loop = asyncio.get_running_loop()
    batches = _Batches(loop)
    got: list[int] = []
    batches.push(got.append, 1)
    batches.close()
    batches.push(got.append, 2)
    await asyncio.sleep(SETTLE_S)
    assert got == []
    other = asyncio.new_event_loop()
    late = _Batches(other)
    other.close()
    late.push(got.append, 3)  # a MAVSDK thread racing the shutdown: no exception
    assert got == []


class _Telemetry:
    def __init__(self, calls: list[tuple[str, float]]) -> None:
        self._calls = calls

    def __getattr__(self, name: str) -> Any:
        async def set_rate(rate_hz: float) -> None:
            self._calls.append((name.removeprefix("set_rate_"), rate_hz))

        return set_rate


class _Direct:
    """MavlinkDirect of an autopilot whose streams have the intervals in ``intervals_us`` (MESSAGE_INTERVAL replies
    to GET_MESSAGE_INTERVAL come from another thread, as MAVSDK's callbacks do; a stream not in it never answers)."""

    def __init__(self, calls: list[tuple[str, float]], intervals_us: dict[int, int]) -> None:
        self._calls = calls
        self._intervals_us = intervals_us
        self._plugin = self
        self.subscribers: dict[int, Any] = {}

    def subscribe_message(self, name: str, callback: Any) -> int:
        assert name == "MESSAGE_INTERVAL"
        self.subscribers[len(self.subscribers)] = callback
        return len(self.subscribers) - 1

    def unsubscribe_message(self, handle: int) -> None:
        del self.subscribers[handle]

    async def send_command(self, msg: Any) -> Any:
        fields = json.loads(msg.fields_json)
        msg_id = int(fields["param1"])
        if fields["command"] == MAV_CMD_GET_MESSAGE_INTERVAL:
            if msg_id in self._intervals_us:
                reply = SimpleNamespace(system_id=0, component_id=0, fields_json=json.dumps(
                    {"message_id": msg_id, "interval_us": self._intervals_us[msg_id]}))
                for callback in list(self.subscribers.values()):
                    threading.Thread(target=callback, args=(reply, None)).start()
        else:
            self._calls.append((f"command {fields['command']} {fields['param1']:g}", fields["param2"]))
        return SimpleNamespace(fields_json=json.dumps({"result": 0}))


def _scripted_link(
    calls: list[tuple[str, float]], exclusive: bool = False, intervals_us: dict[int, int] | None = None
) -> MavsdkLink:
    """A MAVSDK link whose telemetry rate calls and SET commands land in ``calls``; the autopilot reports
    ``intervals_us`` for its streams (default: each unread stream at 20 Hz)."""
    link = MavsdkLink("udpout://127.0.0.1:1", TelemetryHub.create(time.monotonic), exclusive=exclusive)
    link._telemetry = _Telemetry(calls)
    link._direct = _Direct(calls, dict.fromkeys(UNREAD_STREAMS.values(), 50000) if intervals_us is None
                           else intervals_us)
    return link


async def test_monitoring_rates_until_offboard_then_full_rate() -> None:
    calls: list[tuple[str, float]] = []
    link = _scripted_link(calls)
    await link.request_rates(50.0, 50.0)
    assert dict(calls) == {
        "position_velocity_ned": MONITOR_STATE_RATE_HZ, "attitude_euler": MONITOR_STATE_RATE_HZ,
        "imu": MONITOR_STATE_RATE_HZ, "actuator_output_status": 50.0,
        "command 511 291": 20000.0, "command 511 290": 1e6 / ESC_INFO_MAX_RATE_HZ,  # ESC_INFO at PX4's own rate
    }
    calls.clear()
    await link.start_offboard()
    assert link._raise_rates is not None
    await link._raise_rates
    assert calls[0] == ("command 176 1", 6.0)  # DO_SET_MODE OFFBOARD (disarmed here), then the full rates
    assert dict(calls[1:]) == {"position_velocity_ned": 50.0, "attitude_euler": 50.0, "imu": 50.0}
    calls.clear()
    # near the ground the accelerometer at up to PX4's IMU rate: a touchdown's jolt lasts a sample or two
    await link.watch_contact()
    assert calls == [("imu", CONTACT_IMU_RATE_HZ)]
    await link.watch_contact()  # once is enough
    assert calls == [("imu", CONTACT_IMU_RATE_HZ)]
    calls.clear()
    await link.request_rates(50.0, 50.0)  # asked again while flying: full rate stays, the IMU's too
    assert dict(calls)["position_velocity_ned"] == 50.0 and dict(calls)["imu"] == CONTACT_IMU_RATE_HZ


async def test_exclusive_link_turns_the_unread_streams_off_and_back_on_when_it_closes() -> None:
    calls: list[tuple[str, float]] = []
    link = _scripted_link(calls, exclusive=True)
    await link.request_rates(50.0, 50.0)
    await link.request_rates(50.0, 50.0)  # asked again: turned off once
    off = [c for c in calls if c[1] == INTERVAL_OFF_US]
    assert sorted(off) == sorted((f"command 511 {i}", INTERVAL_OFF_US) for i in UNREAD_STREAMS.values())
    calls.clear()
    await link.close()
    assert sorted(calls) == sorted((f"command 511 {i}", 50000) for i in UNREAD_STREAMS.values())
    calls.clear()
    await link.close()
    assert calls == []
    assert link._direct._plugin.subscribers == {}  # the MESSAGE_INTERVAL subscription is gone


async def test_exclusive_link_restores_what_px4_reported_and_leaves_silent_streams_alone() -> None:
    """PX4 reports an unlimited stream as -1 and one it does not send as 0; SET_MESSAGE_INTERVAL 0 ("default")
    makes a stream unlimited on PX4, so it is sent only for the stream that was unlimited before."""
    gps, vfr, att_q = UNREAD_STREAMS["GPS_RAW_INT"], UNREAD_STREAMS["VFR_HUD"], UNREAD_STREAMS["ATTITUDE_QUATERNION"]
    calls: list[tuple[str, float]] = []  # GLOBAL_POSITION_INT: no answer
    link = _scripted_link(calls, exclusive=True, intervals_us={gps: -1, vfr: 100000, att_q: 0})
    await link.request_rates(50.0, 50.0)
    assert sorted(c for c in calls if c[1] == INTERVAL_OFF_US) == sorted(
        (f"command 511 {i}", INTERVAL_OFF_US) for i in (gps, vfr))
    calls.clear()
    await link.close()
    assert sorted(calls) == sorted([(f"command 511 {gps}", INTERVAL_DEFAULT_US), (f"command 511 {vfr}", 100000)])


def test_exclusive_is_a_connection_key_off_by_default() -> None:
    assert parse_config("").connection.exclusive is False
    assert parse_config("[connection]\nexclusive = true\n").connection.exclusive is True
    with pytest.raises(ConfigError, match=r"svc.toml: connection.exclusive"):
        parse_config('[connection]\nexclusive = "maybe"\n', "svc.toml")


async def test_shared_link_leaves_the_other_streams_alone() -> None:
    calls: list[tuple[str, float]] = []
    link = _scripted_link(calls)
    await link.request_rates(50.0, 50.0)
    await link.close()
    assert not {name for name, _ in calls} & {f"command 511 {i}" for i in UNREAD_STREAMS.values()}


async def test_samples_carry_their_arrival_time_not_their_drain_time() -> None:
    # the detector's motor-lag model needs when an ESC frame arrived, not when its batch was drained
    loop = asyncio.get_running_loop()
    hub = TelemetryHub.create(loop.time)
    link = MavsdkLink("udpin://127.0.0.1:14599", hub, clock=loop.time)
    link.batches = _Batches(loop)
    callback = link._raw_callback(hub.esc_info, lambda _: False)  # ESC_INFO while monitoring: waits for a frame
    msg = SimpleNamespace(system_id=0, component_id=0, fields_json=json.dumps({"rpm": [1, 2, 3, 4]}))
    arrivals = []
    for _ in range(3):  # three frames 5 ms apart, delivered later in one batch
        arrivals.append(loop.time())
        callback(msg, None)
        await asyncio.sleep(0.005)
    await asyncio.sleep(SETTLE_S)
    assert hub.esc_info.latest is None
    link._raw_callback(hub.esc_status, lambda _: True)(msg, None)
    await asyncio.sleep(SETTLE_S)
    link.batches.close()
    latest = hub.esc_info.latest
    assert latest is not None and latest.seq == 3
    assert abs(latest.t_s - arrivals[-1]) < 1e-3


async def test_actuator_outputs_wake_the_loop_only_while_monitoring_without_esc_telemetry() -> None:
    loop = asyncio.get_running_loop()
    hub = TelemetryHub.create(loop.time)
    link = MavsdkLink("udpin://127.0.0.1:14599", hub, clock=loop.time)
    link.batches = _Batches(loop)
    assert link._actuators_wake(None)  # no ESC frame yet: the outputs are the evidence
    esc = SimpleNamespace(system_id=0, component_id=0, fields_json="{}")
    link._raw_callback(hub.esc_status, lambda _: True)(esc, None)
    assert not link._actuators_wake(None)  # ESC frames come: the outputs go with them
    await asyncio.sleep(ESC_SILENT_S * 1.5)
    assert link._actuators_wake(None)  # ESC telemetry stopped
    link._raw_callback(hub.esc_status, lambda _: True)(esc, None)
    sent: list[Any] = []

    link._send_sync = sent.append  # MavlinkDirect's own (blocking: it only queues the datagram) send
    await link.send_setpoint(AttitudeSetpoint(0.0, 0.0, 0.0, 0.5))
    await asyncio.sleep(ESC_SILENT_S * 1.5)
    assert sent and link.batches.one_at_a_time and not link._actuators_wake(None)  # flying: position wakes the loop
    link.batches.close()
