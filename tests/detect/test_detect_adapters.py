"""Telemetry adapters: MAVSDK objects and MavlinkDirect JSON -> samples, with the link's bad inputs."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkMessage
from mavsdk.asyncio.plugins.telemetry import ActuatorOutputStatus

from companion.detect.adapters import TelemetryAdapter
from companion.detect.samples import ActuatorSample, EscInfoSample, EscSample
from companion.errors import InputError
from companion.profile import Vehicle


def esc_json(**fields: object) -> str:
    return json.dumps({"message_id": 291, "message_name": "ESC_STATUS", **fields})


def info_json(**fields: object) -> str:
    return json.dumps({"message_id": 290, "message_name": "ESC_INFO", **fields})


def nan_equal(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return len(a) == len(b) and all((math.isnan(x) and math.isnan(y)) or x == y for x, y in zip(a, b, strict=True))


def test_mavsdk_actuator_output_status_pwm_to_commands(s500: Vehicle) -> None:
    ad = TelemetryAdapter(s500)
    # PX4: 32 floats, active = output COUNT (4), unused outputs 0
    status = ActuatorOutputStatus(active=4, actuator=[1000.0, 1500.0, 2000.0, 1250.0] + [0.0] * 28)
    s = ad.actuator_outputs(status, 1.0)
    assert isinstance(s, ActuatorSample)
    assert s.commands == pytest.approx((0.0, 0.5, 1.0, 0.25))
    assert s.running == (True, True, True, True) and s.armed


def test_disarmed_pwm_is_stopped_and_active_count_masks_outputs(s500: Vehicle) -> None:
    ad = TelemetryAdapter(s500)
    s = ad.actuator_outputs(ActuatorOutputStatus(active=4, actuator=[900.0] * 4), 1.0)
    assert s is not None and not s.armed and s.running == (False,) * 4
    # only 3 outputs active: the 4th value is not trusted even though it looks valid
    s = ad.actuator_outputs(ActuatorOutputStatus(active=3, actuator=[1500.0] * 4), 2.0)
    assert s is not None
    assert s.commands[:3] == pytest.approx((0.5, 0.5, 0.5)) and math.isnan(s.commands[3])
    assert s.running == (True, True, True, False)
    # active as a bitmask (MAVLink spec reading): 0b1010 -> outputs 2 and 4
    bits = TelemetryAdapter(s500, active_is_count=False)
    s = bits.actuator_outputs(ActuatorOutputStatus(active=0b1010, actuator=[1500.0] * 4), 1.0)
    assert s is not None and s.running == (False, True, False, True)


def test_actuator_nan_short_and_junk_values(s500: Vehicle) -> None:
    ad = TelemetryAdapter(s500)
    s = ad.actuator_outputs_fields({"active": 4, "actuator": [1500.0, None, "x", float("inf")]}, 1.0)
    assert s is not None
    assert s.commands[0] == pytest.approx(0.5) and all(math.isnan(c) for c in s.commands[1:])
    assert s.running == (True, False, False, False)
    s = ad.actuator_outputs_fields({"actuator": [1500.0, 1500.0]}, 2.0)  # no active, too short
    assert s is not None and s.running == (True, True, False, False)
    s = ad.actuator_outputs_fields({}, 3.0)
    assert s is not None and not s.armed and all(math.isnan(c) for c in s.commands)
    normalized = TelemetryAdapter(s500, output_units="normalized")
    s = normalized.actuator_outputs_fields({"actuator": [0.5, 1.7, -0.2, None]}, 1.0)
    assert s is not None and s.commands[:2] == pytest.approx((0.5, 1.0)) and s.running == (True, True, False, False)


def test_actuator_duplicates_and_out_of_order_by_receive_time(s500: Vehicle) -> None:
    ad = TelemetryAdapter(s500)
    status = ActuatorOutputStatus(active=4, actuator=[1500.0] * 4)
    assert ad.actuator_outputs(status, 1.0) is not None
    assert ad.actuator_outputs(status, 1.0) is None  # duplicate
    assert ad.actuator_outputs(status, 0.9) is None  # out of order
    assert ad.actuator_outputs(status, 1.02) is not None
    assert ad.dropped["actuator_outputs: not newer"] == 2
    with pytest.raises(InputError, match="finite"):
        ad.actuator_outputs(status, math.nan)


def test_esc_status_nulls_signs_and_missing_fields(s500: Vehicle) -> None:
    ad = TelemetryAdapter(s500)
    s = ad.esc_status_json(esc_json(index=0, time_usec=1000, rpm=[3000, None, -2900, 5e9], current=[1.0]), 1.0)
    assert isinstance(s, EscSample) and s.index == 0
    assert nan_equal(s.rpm, (3000.0, math.nan, 2900.0, math.nan))  # null -> NaN, reverse -> |rpm|, absurd -> NaN
    assert nan_equal(s.current_a, (1.0, math.nan, math.nan, math.nan))
    assert all(math.isnan(v) for v in s.voltage_v)
    assert ad.esc_status_json(esc_json(time_usec=2000, rpm=[1, 2, 3, 4]), 2.0) is None  # no index
    assert ad.esc_status_json("{not json", 3.0) is None
    assert ad.esc_status_json("[1, 2]", 3.0) is None
    assert ad.esc_status_json(info_json(index=0), 3.0) is None  # an ESC_INFO handed to the ESC_STATUS parser
    assert ad.dropped["esc_status: malformed"] == 2
    assert ad.dropped["esc_status: no index"] == 1


def test_esc_status_duplicates_out_of_order_reboot_and_batches(s500: Vehicle) -> None:
    ad = TelemetryAdapter(s500)
    rpm = [3000, 3000, 3000, 3000]
    assert ad.esc_status_json(esc_json(index=0, time_usec=5_000_000, rpm=rpm), 5.0) is not None
    # PX4 sends every batch of one update with the same time_usec: index 4 is not a duplicate of index 0
    high = ad.esc_status_json(esc_json(index=4, time_usec=5_000_000, rpm=[100, 200, 300, 400]), 5.0)
    assert high is not None and high.index == 4 and high.rpm == (100.0, 200.0, 300.0, 400.0)
    assert ad.esc_status_json(esc_json(index=0, time_usec=5_000_000, rpm=rpm), 5.01) is None  # duplicate
    assert ad.esc_status_json(esc_json(index=0, time_usec=4_990_000, rpm=rpm), 5.02) is None  # out of order
    assert ad.esc_status_json(esc_json(index=0, time_usec=5_020_000, rpm=rpm), 5.02) is not None
    # 5 s back: a reboot only once the new timeline goes on, in order (one old frame is a replay or a spoof)
    frames = [ad.esc_status_json(esc_json(index=0, time_usec=1_000 + 20_000 * k, rpm=rpm), 6.0 + 0.02 * k)
              for k in range(6)]
    assert frames[:4] == [None] * 4 and frames[4] is not None and frames[5] is not None
    assert ad.dropped["esc_status: duplicate"] == 1 and ad.dropped["esc_status: out of order"] == 5


def test_esc_info_online_bitmask_count_flags_and_temperatures(s500: Vehicle) -> None:
    ad = TelemetryAdapter(s500)
    s = ad.esc_info_json(
        info_json(
            index=0,
            time_usec=1,
            count=3,
            info=0b101,
            failure_flags=[0, 32, None, 0],
            error_count=[0, 7],
            temperature=[3512, 32767, None, 0],
        ),
        1.0,
    )
    assert isinstance(s, EscInfoSample)
    assert s.online == (True, False, True, None)  # ESC 3 (index 3) is beyond count
    assert s.failure_flags == (0, 32, 0, 0)
    assert s.error_count == (0, 7, 0, 0)
    assert nan_equal(s.temperature_c, (35.12, math.nan, math.nan, 0.0))
    # a second batch reads the same global online mask at its own bit positions
    s = ad.esc_info_json(info_json(index=4, time_usec=1, count=6, info=0b010000), 1.0)
    assert s is not None and s.online == (True, False, None, None)
    s = ad.esc_info_json(info_json(index=0, time_usec=2), 2.0)  # no info, no count: unknown, not offline
    assert s is not None and s.online == (None, None, None, None) and s.failure_flags == (0, 0, 0, 0)


def test_mavlink_message_dispatch(s500: Vehicle) -> None:
    ad = TelemetryAdapter(s500)
    esc = ad.mavlink_message(MavlinkMessage(message_name="ESC_STATUS", fields_json=esc_json(index=0, rpm=[1])), 1.0)
    assert isinstance(esc, EscSample)
    info = ad.mavlink_message(MavlinkMessage(message_name="ESC_INFO", fields_json=info_json(index=0)), 1.0)
    assert isinstance(info, EscInfoSample)
    out = ad.mavlink_message(
        MavlinkMessage(
            message_name="ACTUATOR_OUTPUT_STATUS",
            fields_json=json.dumps({"message_name": "ACTUATOR_OUTPUT_STATUS", "active": 4, "actuator": [1500] * 4}),
        ),
        1.0,
    )
    assert isinstance(out, ActuatorSample) and out.commands == pytest.approx((0.5,) * 4)
    assert ad.mavlink_message(MavlinkMessage(message_name="HEARTBEAT", fields_json="{}"), 1.0) is None


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**40), 2**40) | st.floats(allow_nan=False) | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=12,
)
_keys = st.sampled_from(
    [
        "index",
        "time_usec",
        "rpm",
        "current",
        "voltage",
        "count",
        "info",
        "failure_flags",
        "error_count",
        "temperature",
        "active",
        "actuator",
        "message_name",
    ]
)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(_keys, _json_values, max_size=8), st.floats(0.0, 1e6))
def test_arbitrary_fields_never_raise_and_give_fixed_shapes(s500: Vehicle, fields: dict[str, object], t: float) -> None:
    ad = TelemetryAdapter(s500)
    raw = json.dumps(fields)
    esc = ad.esc_status_json(raw, t)
    assert esc is None or (len(esc.rpm) == 4 and all(math.isnan(r) or r >= 0.0 for r in esc.rpm))
    info = ad.esc_info_json(raw, t)
    assert info is None or (len(info.online) == 4 and all(f >= 0 for f in info.failure_flags))
    out = ad.actuator_outputs_fields(fields, t)
    assert out is not None and len(out.commands) == 4
    assert all(math.isnan(c) or 0.0 <= c <= 1.0 for c in out.commands)
