"""Offline replay: run the detector over a recorded flight (JSONL record or PX4 ULog).

JSONL record format (one JSON object per line; blank lines and unknown ``type`` values are ignored, so the
fake autopilot's scenario record and the service's flight record can carry anything else beside these):

- every used line has ``"type"`` and ``"t_s"`` (seconds, the recorder's clock);
- the message fields sit either at the top level or in a ``"fields"`` object, with MAVLink field names
  (exactly what MavlinkDirect's ``fields_json`` holds, ``null`` for NaN); ``time_usec`` is optional:

  ``{"type": "actuator_outputs", "t_s": 12.34, "active": 4, "actuator": [1480.0, 1502.5, 1490.1, 1475.0]}``
  (raw outputs as PX4 sends them: PWM microseconds, ``active`` = output count)
  ``{"type": "esc_status", "t_s": 12.35, "index": 0, "rpm": [3200, 3190, 3215, 3180],
  "current": [...], "voltage": [...]}``
  ``{"type": "esc_info", "t_s": 12.40, "index": 0, "count": 4, "info": 15, "failure_flags": [0, 0, 0, 0],
  "error_count": [0, 0, 0, 0], "temperature": [3500, 3500, 3500, 3500]}``

- ground truth, optional: ``{"type": "fault", "t_s": 8.0, "motor": 2, "e": 0.6, "law": "cap"}`` (motor 1-based),
  used only to print the detection latency.

The fake autopilot's scenario record (:mod:`companion.sim.record`: ``kind`` / ``t`` lines) is read too: its
``state`` lines give the normalized ``commands`` (while ``armed``) and the true rotor ``rpm`` (no ESC noise),
its ``fault`` events the ground truth.

PX4 ULog (``.ulg``): ``actuator_outputs`` (instance 0, the motor outputs) and ``esc_status`` (rpm, online flags,
``failures`` when the firmware logs them), read with ``pyulog`` (optional dependency ``companion[ulog]``).
Lines or messages that cannot be used are counted and skipped, never fatal; so are time stamps that are not
finite or beyond :data:`~companion.fileformats.MAX_RECORD_TIME_S` (counted apart, as ``bad_times``).

A replay costs time and memory in proportion to the samples, whatever the time stamps: it reports at most once
per sample (on the ``every_s`` grid, skipping empty grid cells), and pauses longer than :data:`GAP_S` (a clock
jump, a recorder restart) are listed in the result instead of being filled with reports.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.detect.adapters import ESC_BATCH, TelemetryAdapter
from companion.detect.config import DetectorConfig
from companion.detect.detector import DetectionReport, MotorDetector, MotorKind
from companion.detect.samples import Sample
from companion.errors import InputError
from companion.fileformats import iter_jsonl, record_time
from companion.model.motor import DegradationLaw
from companion.profile import Vehicle

logger = logging.getLogger(__name__)

JsonRecord = Mapping[str, object]
USED_TYPES = ("actuator_outputs", "esc_status", "esc_info")
# A pause between samples longer than this is a gap in the record (clock jump, restart), listed by the replay.
GAP_S = 10.0


@dataclass(frozen=True)
class TruthFault:
    t_s: float
    motor: int
    e: float
    law: DegradationLaw | None


@dataclass(frozen=True)
class Record:
    source: str
    samples: tuple[Sample, ...]
    faults: tuple[TruthFault, ...]
    skipped: int  # lines or messages that could not be used (including those with bad times)
    dropped: Mapping[str, int]  # adapter drops (duplicates, out of order, malformed) by reason
    bad_times: int = 0  # lines skipped for a missing, non-finite or implausible time stamp


@dataclass(frozen=True)
class KindChange:
    t_s: float
    motor: int
    old: MotorKind
    new: MotorKind


@dataclass(frozen=True)
class ReplayResult:
    timeline: tuple[DetectionReport, ...]  # at most one report per ``every_s`` grid cell with samples
    changes: tuple[KindChange, ...]  # kind changes, at report resolution
    final: DetectionReport
    gaps: tuple[tuple[float, float], ...] = ()  # (last sample before, first sample after) of each long pause

    @property
    def usable_evidence(self) -> bool:
        """Whether any report judged any motor (False: every sample was NaN, missing or stale)."""
        return any(m.kind != "unknown" for rep in self.timeline for m in rep.motors)


def _truth(motor: object, e: object, law: object, t_s: float) -> TruthFault | None:
    if isinstance(motor, int) and not isinstance(motor, bool) and isinstance(e, int | float):
        return TruthFault(t_s, motor, float(e), law if law in ("cap", "scale") else None)
    return None


def _scenario_state(rec: JsonRecord, t: float) -> list[tuple[float, str, JsonRecord]]:
    """A fake-autopilot ``state`` line: normalized commands (None while disarmed) and true rotor speeds."""
    commands, rpm = rec.get("commands"), rec.get("rpm")
    if not isinstance(commands, list) or not isinstance(rpm, list):
        return []
    armed = rec.get("armed") is True
    return [
        (t, "actuator_normalized", {"actuator": commands if armed else [None] * len(commands)}),
        (t, "esc_status", {"index": 0, "rpm": rpm}),
    ]


def samples_from_records(records: Iterable[JsonRecord], vehicle: Vehicle, source: str = "<records>") -> Record:
    """Adapt parsed record objects (any order) into time-ordered samples."""
    adapter = TelemetryAdapter(vehicle)
    normalized = TelemetryAdapter(vehicle, output_units="normalized")
    timed: list[tuple[float, str, JsonRecord]] = []
    faults: list[TruthFault] = []
    skipped = bad_times = 0
    for rec in records:
        kind, scenario = rec.get("type"), rec.get("kind")
        if kind in (*USED_TYPES, "fault"):
            t = record_time(rec.get("t_s"))
        elif scenario == "state" or (scenario == "event" and rec.get("event") == "fault"):
            t = record_time(rec.get("t"))
        else:
            continue
        if t is None:
            skipped += 1
            bad_times += 1
            continue
        if kind == "fault" or scenario == "event":
            fault = (
                _truth(rec.get("motor"), rec.get("e"), rec.get("law"), t)
                if kind == "fault"
                else _truth(rec.get("motor"), rec.get("effectiveness"), rec.get("law"), t)
            )
            if fault is None:
                skipped += 1
            else:
                faults.append(fault)
        elif scenario == "state":
            entries = _scenario_state(rec, t)
            skipped += not entries
            timed.extend(entries)
        else:
            nested = rec.get("fields")
            timed.append((t, str(kind), nested if isinstance(nested, Mapping) else rec))
    timed.sort(key=lambda item: item[0])  # stable: equal stamps keep the record's order
    samples: list[Sample] = []
    for t, kind, fields in timed:
        sample: Sample | None
        if kind == "actuator_outputs":
            sample = adapter.actuator_outputs_fields(fields, t)
        elif kind == "actuator_normalized":
            sample = normalized.actuator_outputs_fields(fields, t)
        elif kind == "esc_status":
            sample = adapter.esc_status_fields(fields, t)
        else:
            sample = adapter.esc_info_fields(fields, t)
        if sample is not None:
            samples.append(sample)
    dropped = adapter.dropped + normalized.dropped
    return Record(source, tuple(samples), tuple(faults), skipped, dict(dropped), bad_times)


def read_jsonl(path: Path, vehicle: Vehicle) -> Record:
    parsed: list[JsonRecord] = []
    bad = 0
    for obj in iter_jsonl(path):
        if obj is None:
            bad += 1
        else:
            parsed.append(obj)
    record = samples_from_records(parsed, vehicle, str(path))
    if not record.samples:
        times = f"; {record.bad_times} with implausible time stamps" if record.bad_times else ""
        raise InputError(
            f"{path}: no usable actuator_outputs / esc_status / esc_info records (is it a JSONL record?{times})"
        )
    return dataclasses.replace(record, skipped=record.skipped + bad)


def write_jsonl(path: Path, records: Iterable[JsonRecord]) -> None:
    with path.open("w", encoding="utf-8") as f:
        for rec in records:
            f.write(json.dumps(rec, allow_nan=False) + "\n")


def _ulog_records(path: Path) -> list[JsonRecord]:
    try:
        from pyulog import ULog
    except ImportError:
        raise InputError("reading ULog files needs pyulog: pip install 'companion[ulog]'") from None
    try:
        with path.open("rb") as f:  # our handle: pyulog leaves its own open when it fails
            ulog = ULog(f, ["actuator_outputs", "esc_status"])
    except OSError as e:
        raise InputError(f"{path}: cannot read: {e.strerror or e}") from None
    except Exception as e:  # pyulog raises assorted exception types on damaged files
        raise InputError(f"{path}: not a readable ULog file: {e}") from None
    by_name: dict[str, object] = {}
    for d in sorted(ulog.data_list, key=lambda d: d.multi_id):
        by_name.setdefault(d.name, d.data)  # instance 0: the main (motor) outputs
    outputs = by_name.get("actuator_outputs")
    if not isinstance(outputs, dict):
        raise InputError(f"{path}: the ULog has no actuator_outputs topic")
    records: list[JsonRecord] = []
    ts = np.asarray(outputs["timestamp"], dtype=np.int64)
    n_out = np.asarray(outputs.get("noutputs", np.full(ts.size, 16)))
    columns = [np.asarray(outputs[f"output[{k}]"], dtype=np.float64) for k in range(16) if f"output[{k}]" in outputs]
    for j, t in enumerate(ts):
        records.append(
            {
                "type": "actuator_outputs",
                "t_s": int(t) * 1e-6,
                "time_usec": int(t),
                "active": int(n_out[j]),
                "actuator": [float(col[j]) for col in columns],
            }
        )
    esc = by_name.get("esc_status")
    if not isinstance(esc, dict):
        logger.warning("%s: no esc_status topic: outputs-only evidence", path)
        return records
    ts = np.asarray(esc["timestamp"], dtype=np.int64)
    count = np.asarray(esc.get("esc_count", np.zeros(ts.size)), dtype=np.int64)
    online = esc.get("esc_online_flags")
    n_esc = max(k + 1 for k in range(16) if f"esc[{k}].esc_rpm" in esc) if "esc[0].esc_rpm" in esc else 0

    def column(k: int, name: str) -> np.ndarray:
        key = f"esc[{k}].{name}"
        return np.asarray(esc[key]) if key in esc else np.zeros(ts.size)

    rpm = [column(k, "esc_rpm") for k in range(n_esc)]
    failures = [column(k, "failures") for k in range(n_esc)]
    for j, t in enumerate(ts):
        for first in range(0, n_esc, ESC_BATCH):
            batch = range(first, min(first + ESC_BATCH, n_esc))
            base = {"t_s": int(t) * 1e-6, "time_usec": int(t), "index": first}
            records.append({**base, "type": "esc_status", "rpm": [float(rpm[k][j]) for k in batch]})
            if online is not None:
                records.append(
                    {
                        **base,
                        "type": "esc_info",
                        "count": int(count[j]),
                        "info": int(np.asarray(online)[j]),
                        "failure_flags": [int(failures[k][j]) for k in batch],
                    }
                )
    return records


def read_ulog(path: Path, vehicle: Vehicle) -> Record:
    return samples_from_records(_ulog_records(path), vehicle, str(path))


def read_record(path: Path, vehicle: Vehicle) -> Record:
    """A ``.ulg`` file through pyulog, anything else as a JSONL record."""
    if not path.exists():
        raise InputError(f"{path}: no such record file")
    return read_ulog(path, vehicle) if path.suffix.lower() == ".ulg" else read_jsonl(path, vehicle)


def replay(
    record: Record, vehicle: Vehicle, config: DetectorConfig | None = None, every_s: float = 0.1
) -> ReplayResult:
    """Feed every sample in time order; report on the ``every_s`` grid of record time (grid cells without a
    sample are skipped) and once at the end."""
    if not (math.isfinite(every_s) and every_s > 0.0):
        raise InputError(f"report interval must be > 0, got {every_s}")
    if not record.samples:
        raise InputError(f"{record.source}: nothing to replay")
    det = MotorDetector(vehicle, config)
    timeline: list[DetectionReport] = []
    changes: list[KindChange] = []
    gaps: list[tuple[float, float]] = []
    next_t = last_t = record.samples[0].t_s

    def emit(t: float) -> None:
        rep = det.report(t)
        if timeline:
            for old, new in zip(timeline[-1].motors, rep.motors, strict=True):
                if old.kind != new.kind:
                    changes.append(KindChange(t, new.motor, old.kind, new.kind))
        timeline.append(rep)

    for sample in record.samples:
        if sample.t_s >= next_t + every_s:
            if sample.t_s - last_t > GAP_S:
                gaps.append((last_t, sample.t_s))
            next_t += every_s * max(1, math.floor((sample.t_s - next_t) / every_s))  # grid point at or before it
            emit(next_t)
        det.update(sample)
        last_t = sample.t_s
    emit(last_t)
    return ReplayResult(tuple(timeline), tuple(changes), timeline[-1], tuple(gaps))
