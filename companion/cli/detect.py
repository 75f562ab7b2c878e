"""``companion detect RECORD``: replay a recorded flight through the degraded-motor detector.

Prints a per-motor timeline, the kind changes and the final detection (with the latency against the record's
ground truth when it has one); ``--json FILE`` also writes it all as JSON, ``--json -`` prints only the JSON.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Annotated

import typer

from companion.cli.options import DEFAULT_PROFILE, ProfileOption, check_number, check_output, fail, flag
from companion.detect.config import DetectorConfig
from companion.detect.detector import DetectionReport, MotorReport
from companion.detect.replay import Record, ReplayResult, read_record, replay
from companion.detect.samples import ActuatorSample, EscInfoSample, EscSample
from companion.errors import CompanionError, InputError
from companion.profile import load_profile

logger = logging.getLogger(__name__)

_CHANGE_RESOLUTION_S = 0.1


def _cell(m: MotorReport) -> str:
    if m.kind == "healthy":  # its lower bound stays in the JSON; printed, it reads like a fault
        return "ok"
    if m.kind == "unknown":
        return "unknown" + (" (stale)" if "stale" in m.evidence else "")
    if m.e_estimate is not None:
        return f"{m.kind.upper()} {m.e_estimate:.2f}"
    return f"{m.kind.upper()} >={m.e_lower_bound:.2f}"


def _describe(m: MotorReport) -> str:
    if m.e_estimate is not None:
        sigma = f" +- {m.sigma:.3f}" if m.sigma is not None else ""
        law = f", {m.law} law" if m.law is not None else ""
        e = f"e = {m.e_estimate:.3f}{sigma} (measured{law})"
    else:
        e = f"e >= {m.e_lower_bound:.3f} (lower bound)"
    times = "".join(
        f", {name} {t:.3f} s" for name, t in (("onset", m.onset_s), ("detected", m.detected_s)) if t is not None
    )
    return (
        f"motor {m.motor}: {m.kind}, {e}, interval [{m.e_lower_bound:.3f}, {m.e_upper_bound:.3f}], "
        f"confidence {m.confidence:.2f}{times}, evidence {'+'.join(m.evidence) or 'none'}"
    )


def _rows(result: ReplayResult, every_s: float) -> list[DetectionReport]:
    rows: list[DetectionReport] = []
    for rep in result.timeline:
        if not rows or rep.t_s >= rows[-1].t_s + every_s - 1e-9:
            rows.append(rep)
    if rows[-1] is not result.final:
        rows.append(result.final)
    return rows


def _latencies(record: Record, result: ReplayResult) -> dict[int, float | None]:
    """First detection of each recorded fault's motor after its onset, relative to that onset."""
    out: dict[int, float | None] = {}
    for f in record.faults:
        if 1 <= f.motor <= len(result.final.motors):
            detected = (rep.motors[f.motor - 1].detected_s for rep in result.timeline)
            first = next((d for d in detected if d is not None and d >= f.t_s), None)
            out[f.motor] = None if first is None else first - f.t_s
    return out


def _text(record: Record, result: ReplayResult, rows: list[DetectionReport], profile_name: str) -> list[str]:
    counts = {
        "actuator_outputs": sum(isinstance(s, ActuatorSample) for s in record.samples),
        "esc_status": sum(isinstance(s, EscSample) for s in record.samples),
        "esc_info": sum(isinstance(s, EscInfoSample) for s in record.samples),
    }
    lines = [
        f"record: {record.source} ({', '.join(f'{v} {k}' for k, v in counts.items())}; "
        f"{record.skipped} lines skipped{'; dropped ' + str(dict(record.dropped)) if record.dropped else ''})",
        f"profile: {profile_name}",
    ]
    lines += [f"truth: motor {f.motor} {f.law or ''} e={f.e:.2f} at {f.t_s:.3f} s" for f in record.faults]
    n = len(result.final.motors)
    lines += ["", f"{'t [s]':>9}  " + "".join(f"{'motor ' + str(i + 1):<18}" for i in range(n))]
    lines += [f"{rep.t_s:>9.2f}  " + "".join(f"{_cell(m):<18}" for m in rep.motors) for rep in rows]
    lines += ["", "changes:" if result.changes else "changes: none"]
    lines += [f"{c.t_s:>9.2f} s  motor {c.motor}: {c.old} -> {c.new}" for c in result.changes]
    if record.bad_times:
        lines.append(f"skipped {record.bad_times} lines with a missing, non-finite or implausible time stamp")
    lines += [f"gap in the record: no samples from {a:.3f} s to {b:.3f} s (clock jump?)" for a, b in result.gaps]
    lines += ["", f"detection at {result.final.t_s:.2f} s:"]
    if not result.usable_evidence:
        lines.append(f"  no usable evidence: none of the {len(record.samples)} samples let the detector judge a motor "
                     "(NaN, missing or stale values); no motor limits estimate")
        return lines
    lines += [f"  {_describe(m)}" for m in result.final.motors]
    lines.append("  motor limits estimate: " + " ".join(
        "?" if m.kind == "unknown" else f"{e:.2f}"
        for m, e in zip(result.final.motors, result.final.motor_limits_estimate, strict=True)
    ))
    for motor, latency in _latencies(record, result).items():
        lines.append(
            f"  motor {motor}: "
            + ("NOT detected" if latency is None else f"detected {latency:+.3f} s after the recorded onset")
        )
    return lines


def detect(
    record: Annotated[Path, typer.Argument(help="flight record (JSONL: service, fake autopilot) or PX4 ULog (.ulg)")],
    profile: ProfileOption = DEFAULT_PROFILE,
    json_out: Annotated[
        str | None, typer.Option("--json", help="also write the result as JSON to FILE ('-': only JSON, on stdout)")
    ] = None,
    every: Annotated[float, typer.Option(metavar="SECONDS", help="timeline interval in seconds of record time")] = 1.0,
    outputs_only: Annotated[bool, flag("--outputs-only", help="ignore ESC telemetry, as on PX4 SIH")] = False,
) -> None:
    """Replay a recorded flight through the degraded-motor detector."""
    try:
        check_number(every, "--every", "s", positive=True)
        check_output(json_out, "--json")
        vehicle = load_profile(profile)
        rec = read_record(record, vehicle)
        result = replay(rec, vehicle, DetectorConfig(use_rpm=not outputs_only), min(every, _CHANGE_RESOLUTION_S))
        rows = _rows(result, every)
        doc = {
            "record": str(record),
            "profile": profile,
            "samples": len(rec.samples),
            "skipped": rec.skipped,
            "dropped": dict(rec.dropped),
            "truth": [{"t_s": f.t_s, "motor": f.motor, "e": f.e, "law": f.law} for f in rec.faults],
            "bad_times": rec.bad_times,
            "gaps_s": [list(g) for g in result.gaps],
            "usable_evidence": result.usable_evidence,
            "latency_s": {str(k): v for k, v in _latencies(rec, result).items()},
            "changes": [{"t_s": c.t_s, "motor": c.motor, "old": c.old, "new": c.new} for c in result.changes],
            "timeline": [r.to_dict() for r in rows],
            "final": result.final.to_dict(),
        }
        if json_out == "-":
            typer.echo(json.dumps(doc, indent=1))
            return
        if json_out is not None:
            try:
                Path(json_out).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
            except OSError as e:
                raise InputError(f"--json {json_out}: cannot write: {e.strerror or e}") from None
        typer.echo("\n".join(_text(rec, result, rows, f"{vehicle.name} ({profile})")))
    except CompanionError as err:
        raise fail(err) from None
