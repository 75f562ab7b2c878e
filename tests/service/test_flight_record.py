"""The flight record: a path that cannot be written fails at entry, naming its field; a failing disk never
stops the flight."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import pytest

from companion.errors import InputError
from companion.service.record import FLUSH_PERIOD_S, FlightRecord


def test_lines_are_written_and_folders_created(tmp_path: Path) -> None:
    path = tmp_path / "new" / "flight.jsonl"
    with FlightRecord(path) as record:
        record.write("event", 1.23456789, what="start")
        record.write("setpoint", 2.0, thrust=float("nan"))
    lines = [json.loads(ln) for ln in path.read_text().splitlines()]
    assert lines == [{"type": "event", "t_s": 1.234568, "what": "start"},
                     {"type": "setpoint", "t_s": 2.0, "thrust": None}]


def test_lines_reach_the_file_within_the_flush_period_while_open(tmp_path: Path) -> None:
    """Writes are batched, but a process that dies without closing the record loses at most the last period."""
    path = tmp_path / "flight.jsonl"
    with FlightRecord(path) as record:
        record.write("esc_status", 1.0, fields={"rpm": [1.0, float("inf"), 3.0, 4.0]})
        deadline = time.monotonic() + 20 * FLUSH_PERIOD_S
        while time.monotonic() < deadline and not path.read_text():
            time.sleep(FLUSH_PERIOD_S / 4)
        assert [json.loads(ln) for ln in path.read_text().splitlines()] == [
            {"type": "esc_status", "t_s": 1.0, "fields": {"rpm": [1.0, None, 3.0, 4.0]}}]


def test_fields_that_came_as_json_are_written_as_they_came(tmp_path: Path) -> None:
    """MAVSDK's message fields go into the record as its text (no decode and encode again); text a JSONL line
    cannot hold as it is (NaN or Infinity tokens, a line break, a character that breaks a line) is made safe."""
    path = tmp_path / "flight.jsonl"
    compact = '{"message_name":"ESC_STATUS","rpm":[3190,3237],"voltage":[15.300000190734863,15.3]}'
    with FlightRecord(path) as record:
        record.write_encoded("esc_status", 1.0000004, "fields", compact)
        record.write_encoded("esc_status", 2.0, "fields", '{"rpm": [NaN, 1.0],\r\n "current": [Infinity]}')
        record.write_encoded("esc_info", 3.0, "fields", '{"name": "a\u2028b"}')
        record.write("event", 4.0, what="after")
    text = path.read_text()
    assert text.splitlines()[0] == '{"type":"esc_status","t_s":1.0,"fields":' + compact + "}"
    assert [json.loads(ln) for ln in text.splitlines()] == [
        {"type": "esc_status", "t_s": 1.0, "fields": json.loads(compact)},
        {"type": "esc_status", "t_s": 2.0, "fields": {"rpm": [None, 1.0], "current": [None]}},
        {"type": "esc_info", "t_s": 3.0, "fields": {"name": "a\u2028b"}},
        {"type": "event", "t_s": 4.0, "what": "after"},
    ]
    assert record.dropped == 0


def test_unwritable_paths_fail_at_entry_naming_the_field(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"^--record .*: is a directory"), FlightRecord(tmp_path, field="--record"):
        pass
    blocker = tmp_path / "file"
    blocker.write_text("")
    with (
        pytest.raises(InputError, match=r"^record.path .*file/flight.jsonl: .*file is not a directory"),
        FlightRecord(blocker / "flight.jsonl"),
    ):
        pass


def test_a_value_json_cannot_hold_loses_one_line(tmp_path: Path) -> None:
    path = tmp_path / "flight.jsonl"
    with FlightRecord(path) as record:
        record.write("event", 1.0, what=object())
        record.write("event", 2.0, what="after")
    assert record.dropped == 1
    assert [json.loads(ln)["what"] for ln in path.read_text().splitlines()] == ["after"]


def test_a_full_disk_drops_records_without_raising(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.ERROR), FlightRecord("/dev/full") as record:
        for k in range(2000):  # far more than a write buffer holds
            record.write("telemetry", 0.02 * k, position_ned_m=[0.0, 0.0, -5.0])
    assert record.dropped > 0
    assert any("write failed" in r.getMessage() for r in caplog.records)
