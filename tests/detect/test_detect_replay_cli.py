"""Offline replay and ``companion detect``: JSONL records (service, fake autopilot), PX4 ULog, errors."""

from __future__ import annotations

import itertools
import json
import struct
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from companion.cli.detect import detect
from companion.detect.replay import read_record, replay, write_jsonl
from companion.detect.samples import ActuatorSample, EscInfoSample, EscSample
from companion.detect.synth import RecordDict, SimulatedFlight, TelemetrySpec, telemetry_records
from companion.errors import InputError
from companion.model.motor import pwm_from_command
from companion.profile import Vehicle, bundled_profile_path

ONSET_S = 12.0  # the "cap_0.6" flight: motor 2 capped at 0.6


def app() -> typer.Typer:
    a = typer.Typer()
    a.command()(detect)
    a.command("other")(lambda: None)  # a second command, so "detect" is a subcommand as in the real CLI
    return a


def invoke(*args: str) -> tuple[int, str, str]:
    r = CliRunner().invoke(app(), ["detect", *args])
    return r.exit_code, r.stdout, r.stderr


@pytest.fixture(scope="module")
def profile_path() -> str:
    return str(bundled_profile_path("s500"))


@pytest.fixture(scope="module")
def fault_records(s500: Vehicle, flights: dict[str, SimulatedFlight]) -> list[RecordDict]:
    return telemetry_records(flights["cap_0.6"], s500, TelemetrySpec(esc_hz=10.0), np.random.default_rng(8))


def test_cli_replays_a_recorded_flight_with_known_onset(
    tmp_path: Path, profile_path: str, fault_records: list[RecordDict]
) -> None:
    path = tmp_path / "flight.jsonl"
    write_jsonl(path, fault_records)
    code, out, err = invoke(str(path), "--profile", profile_path)
    assert code == 0, err
    assert f"truth: motor 2 cap e=0.60 at {ONSET_S:.3f} s" in out
    assert "motor 2: healthy -> degraded" in out
    assert "DEGRADED 0.60" in out
    assert "motor 2: degraded, e = 0.6" in out and "(measured, cap law)" in out
    assert "motor limits estimate: 1.00 0.60 1.00 1.00" in out
    assert "after the recorded onset" in out

    code, out, err = invoke(str(path), "--profile", profile_path, "--json", "-", "--every", "2")
    assert code == 0, err
    doc = json.loads(out)  # stdout holds only the JSON
    final = doc["final"]
    assert final["degraded_motors"] == [2] and final["any_fault"] is True
    m = final["motors"][1]
    assert m["kind"] == "degraded" and m["bound_kind"] == "measured" and m["law"] == "cap"
    assert m["e_estimate"] == pytest.approx(0.6, abs=0.02)
    assert 0.0 < doc["latency_s"]["2"] <= 0.5  # 10 Hz ESC
    assert doc["truth"] == [{"t_s": ONSET_S, "motor": 2, "e": 0.6, "law": "cap"}]
    assert [c["new"] for c in doc["changes"] if c["motor"] == 2][-1] == "degraded"
    times = [r["t_s"] for r in doc["timeline"]]
    assert all(b - a >= 2.0 - 1e-6 for a, b in itertools.pairwise(times[:-1]))  # the last row is the end


def test_cli_json_file_and_outputs_only(tmp_path: Path, profile_path: str, fault_records: list[RecordDict]) -> None:
    path = tmp_path / "flight.jsonl"
    write_jsonl(path, fault_records)
    out_json = tmp_path / "result.json"
    code, out, err = invoke(str(path), "--profile", profile_path, "--json", str(out_json), "--outputs-only")
    assert code == 0, err
    assert "detection at" in out
    doc = json.loads(out_json.read_text())
    m = doc["final"]["motors"][1]
    assert m["kind"] == "degraded" and m["evidence"] == ["outputs"]
    assert all(mm["evidence"] == ["outputs"] for mm in doc["final"]["motors"])


def test_cli_errors_exit_2_with_a_message(tmp_path: Path, profile_path: str) -> None:
    code, out, err = invoke(str(tmp_path / "missing.jsonl"), "--profile", profile_path)
    assert code == 2 and "no such record file" in err and out == ""
    junk = tmp_path / "junk.jsonl"
    junk.write_text('not json\n[1, 2]\n{"type": "telemetry", "t_s": 1.0}\n')
    code, _, err = invoke(str(junk), "--profile", profile_path)
    assert code == 2 and "no usable actuator_outputs" in err
    code, _, err = invoke(str(junk), "--profile", str(tmp_path / "nope.toml"))
    assert code == 2 and "nope.toml" in err
    code, _, err = invoke(str(junk), "--profile", profile_path, "--every", "0")
    assert code == 2 and "--every" in err
    fake_ulog = tmp_path / "x.ulg"
    fake_ulog.write_bytes(b"not a ulog at all")
    code, _, err = invoke(str(fake_ulog), "--profile", profile_path)
    assert code == 2 and "ULog" in err


def test_service_style_record_with_nested_fields_and_noise(
    tmp_path: Path, s500: Vehicle, fault_records: list[RecordDict]
) -> None:
    lines: list[str] = []
    for rec in reversed(fault_records):  # written out of order: replay sorts by t_s
        if rec["type"] in ("esc_status", "esc_info"):
            fields = {k: v for k, v in rec.items() if k not in ("type", "t_s")}
            lines.append(json.dumps({"type": rec["type"], "t_s": rec["t_s"], "fields": fields}))
        else:
            lines.append(json.dumps(rec))
    lines += [
        "",
        "garbage",
        json.dumps({"type": "report", "t_s": 3.0, "motors": []}),
        json.dumps({"type": "esc_status", "t_s": "soon", "index": 0}),
    ]
    path = tmp_path / "service.jsonl"
    path.write_text("\n".join(lines) + "\n")
    record = read_record(path, s500)
    assert record.skipped == 2  # the garbage line and the esc_status without a usable time
    assert len(record.faults) == 1
    result = replay(record, s500)
    assert result.final.degraded_motors == (2,)


def test_fake_autopilot_scenario_record(tmp_path: Path, s500: Vehicle, flights: dict[str, SimulatedFlight]) -> None:
    f = flights["cap_0.6"]
    lines = [{"kind": "header", "t": 0.0, "profile": "s500"}]
    for k in range(0, f.t_s.size, 5):  # 50 Hz state lines, as companion.sim.record writes them
        lines.append(
            {
                "kind": "state",
                "t": round(float(f.t_s[k]), 6),
                "commands": f.commands[k].tolist(),
                "rpm": f.rotor_rpm[k].tolist(),
                "armed": bool(f.armed[k]),
                "mode": "POSCTL",
            }
        )
    lines.append({"kind": "event", "t": ONSET_S, "event": "fault", "motor": 2, "effectiveness": 0.6, "law": "cap"})
    path = tmp_path / "scenario.jsonl"
    write_jsonl(path, lines)
    record = read_record(path, s500)
    assert record.faults[0].motor == 2 and record.faults[0].e == 0.6
    result = replay(record, s500)
    m = result.final.motors[1]
    assert result.final.degraded_motors == (2,)
    assert m.e_estimate == pytest.approx(0.6, abs=0.01) and m.detected_s is not None
    assert m.detected_s - ONSET_S < 0.2


def _ulog_message(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def write_ulog(path: Path, topics: Sequence[tuple[str, str, Sequence[tuple[float, ...]]]], formats: list[str]) -> None:
    """A minimal ULog: header, flag bits, formats, subscriptions, data sorted by timestamp."""
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))
    out += _ulog_message("B", bytes(40))
    for fmt in formats:
        out += _ulog_message("F", fmt.encode())
    rows: list[tuple[float, bytes]] = []
    for msg_id, (name, pack, data) in enumerate(topics):
        out += _ulog_message("A", struct.pack("<BH", 0, msg_id) + name.encode())
        rows += [(v[0], _ulog_message("D", struct.pack("<H", msg_id) + struct.pack(pack, *v))) for v in data]
    for _, row in sorted(rows, key=lambda r: r[0]):
        out += row
    path.write_bytes(bytes(out))


ULOG_FORMATS = [
    "actuator_outputs:uint64_t timestamp;uint32_t noutputs;float[16] output;",
    "esc_report:uint64_t timestamp;int32_t esc_rpm;uint16_t failures;",
    "esc_status:uint64_t timestamp;uint8_t esc_count;uint8_t esc_online_flags;esc_report[8] esc;",
]


def test_px4_ulog(tmp_path: Path, s500: Vehicle, flights: dict[str, SimulatedFlight]) -> None:
    pytest.importorskip("pyulog", reason="pyulog is the optional 'ulog' extra")
    f = flights["cap_0.6"]
    rng = np.random.default_rng(9)
    outputs, escs = [], []
    for k in range(0, f.t_s.size, 5):  # 50 Hz, microsecond timestamps since boot
        ts = int(f.t_s[k] * 1e6) + 1
        pwm = pwm_from_command(f.commands[k], s500) if f.armed[k] else np.full(4, s500.pwm_disarmed_us)
        outputs.append((ts, 8, *pwm.tolist(), *([0.0] * 12)))
        rpm = f.rotor_rpm[k] * (1.0 + 0.03 * rng.standard_normal(4))
        reports = [(ts, round(float(r)), 0) for r in rpm] + [(0, 0, 0)] * 4
        escs.append((ts + 300, 4, 0b1111, *[x for rep in reports for x in rep]))
    path = tmp_path / "flight.ulg"
    write_ulog(path, [("actuator_outputs", "<QI16f", outputs), ("esc_status", "<QBB" + "QiH" * 8, escs)], ULOG_FORMATS)
    record = read_record(path, s500)
    kinds = [type(s) for s in record.samples]
    assert kinds.count(ActuatorSample) == len(outputs)
    assert kinds.count(EscSample) == 2 * len(escs)  # ESCs 0-3 and the (empty) batch 4-7
    assert kinds.count(EscInfoSample) == 2 * len(escs)
    result = replay(record, s500)
    m = result.final.motors[1]
    assert result.final.degraded_motors == (2,) and m.e_estimate == pytest.approx(0.6, abs=0.02)
    assert m.detected_s is not None and 0.0 < m.detected_s - ONSET_S < 0.3

    no_outputs = tmp_path / "esc_only.ulg"
    write_ulog(no_outputs, [("esc_status", "<QBB" + "QiH" * 8, escs)], ULOG_FORMATS)
    with pytest.raises(InputError, match="no actuator_outputs"):
        read_record(no_outputs, s500)


def test_ulog_without_pyulog_is_a_clear_error(tmp_path: Path, s500: Vehicle, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "flight.ulg"
    path.write_bytes(b"ULog")
    monkeypatch.setitem(sys.modules, "pyulog", None)  # as if it were not installed
    with pytest.raises(InputError, match=r"pip install 'companion\[ulog\]'"):
        read_record(path, s500)
