"""The README's first command: `companion demo` lands the paper's scenario and prints the JSON contract."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

KEYS = {
    "schema", "outcome", "fault_onset_s", "detected_s", "detection_latency_s", "estimated_motor_limits",
    "planning_time_s", "engaged_s", "touchdown_s", "landing_time_s", "touchdown_speed_mps", "landing_error_m",
    "max_tilt_rad", "setpoint_interval_p99_s",
}


@pytest.mark.slow(seconds=50)
def test_demo_lands_the_hard_case(tmp_path: Path) -> None:
    plot = tmp_path / "demo.png"
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "demo", "--json", "-", "--plot", str(plot)],
        capture_output=True, text=True, timeout=150, check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(proc.stdout)  # stdout is JSON only
    assert doc.keys() >= KEYS
    assert doc["schema"] == "companion.demo/1"
    assert doc["outcome"] == "landed"
    assert doc["touchdown_speed_mps"] <= 0.5
    assert doc["landing_error_m"] <= 1.0
    assert doc["fault_onset_s"] == 5.0
    assert 0.0 < doc["detection_latency_s"] < 0.5
    assert doc["estimated_motor_limits"][1] <= 0.62 and doc["estimated_motor_limits"][0] == 1.0
    assert doc["engaged_s"] < doc["touchdown_s"]
    assert doc["landing_time_s"] == round(doc["touchdown_s"] - doc["engaged_s"], 3)
    assert doc["setpoint_interval_p99_s"] < 0.1
    assert plot.stat().st_size > 20_000


def test_demo_rejects_bad_options() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "demo", "--motor-limit", "7:0.5"],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert proc.returncode == 2
    assert "--motor-limit" in proc.stderr and "Traceback" not in proc.stderr
