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
