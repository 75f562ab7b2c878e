"""The detector's API contract: configuration checks, reports before data, serialisation, purity."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from companion.detect import DetectorConfig, MotorDetector
from companion.detect.samples import ActuatorSample
from companion.detect.synth import SimulatedFlight, TelemetrySpec, observe
from companion.errors import InputError
from companion.profile import Vehicle


@pytest.mark.parametrize(
    "bad",
    [
        {"memory_s": 0.0},
        {"rpm_noise_frac": math.nan},
        {"debounce_k": 6, "debounce_n": 5},
        {"failed_below": 0.95},
        {"e_step": 0.5},
        {"stale_s": -1.0},
    ],
)
def test_invalid_config_is_an_input_error(bad: dict[str, float]) -> None:
    with pytest.raises(InputError, match="DetectorConfig"):
        DetectorConfig(**bad)  # type: ignore[arg-type]


def test_report_before_any_data_is_unknown(s500: Vehicle) -> None:
    rep = MotorDetector(s500).report(0.0)
    assert [m.kind for m in rep.motors] == ["unknown"] * 4
    assert rep.motor_limits_estimate == (0.0, 0.0, 0.0, 0.0)  # nothing demonstrated yet
    assert not rep.any_fault and rep.degraded_motors == () and rep.evidence == ()
    with pytest.raises(InputError):
        MotorDetector(s500).report(math.inf)
    with pytest.raises(InputError, match="outputs"):
        MotorDetector(s500).update_actuators(ActuatorSample(0.0, (0.5, 0.5), (True, True)))


def test_same_samples_same_reports_and_json(s500: Vehicle, flights: dict[str, SimulatedFlight]) -> None:
    record = observe(flights["cap_0.6"], s500, TelemetrySpec(), np.random.default_rng(3))
    reports = []
    for _ in range(2):
        det = MotorDetector(s500)
        for s in record.samples:
            det.update(s)
        reports.append(det.report(record.samples[-1].t_s))
    assert reports[0] == reports[1]
    doc = json.loads(json.dumps(reports[0].to_dict(), allow_nan=False))
    assert doc["degraded_motors"] == [2] and doc["evidence"] == ["rpm", "outputs"]
    assert doc["motors"][1]["kind"] == "degraded" and doc["motors"][0]["e_estimate"] is None


@pytest.mark.parametrize("name", ["healthy", "cap_0.6", "cap_0.4"])
@pytest.mark.parametrize("esc_hz", [50.0, None])
def test_suspects_fault_whenever_a_report_could_hold_one(
    s500: Vehicle, flights: dict[str, SimulatedFlight], name: str, esc_hz: float | None
) -> None:
    record = observe(flights[name], s500, TelemetrySpec(esc_hz=esc_hz), np.random.default_rng(5))
    det = MotorDetector(s500)
    suspected = faulty = 0
    for s in record.samples:
        det.update(s)
        rep = det.report(s.t_s)
        later = det.report(s.t_s + 1.0)  # stale by then: verdicts change, faults do not appear
        assert not (rep.any_fault or later.any_fault) or det.suspects_fault()
        suspected += det.suspects_fault()
        faulty += rep.any_fault
    assert (faulty > 0) == (name != "healthy")
    assert suspected >= faulty and (suspected > 0) == (name != "healthy")
