"""The fake must keep predicting PX4 SITL: the stored SITL figures against the fake, in simulated time.

The figures (``benchmarks/data/sitl_figures.json``) were measured on PX4 v1.16.0 SIH set to the S500 by
``benchmarks/sitl_figures.py``; ``benchmarks/fake_vs_sitl.py`` prints the whole table. This test fails when the
fake drifts away from them: what decides a landing (how fast PX4 alone sinks and hits the ground, the weak
motor's output and rpm) must stay within target, the overall count may not drop, and every figure the fake
misses is one whose reason is known (``GAPS``).
"""

from __future__ import annotations

import json
from pathlib import Path

from companion.profile import Vehicle
from companion.sim.virtual_time import run_virtual
from companion.sitl.fidelity import compare_all

FIGURES = Path(__file__).resolve().parents[2] / "benchmarks" / "data" / "sitl_figures.json"
DECISIVE = {"sink_mps_at_1s", "time_to_ground_s", "impact_vertical_mps", "weak_motor_pwm_at_1s",
            "weak_motor_rpm_at_1s", "healthy_motors_pwm_at_1s", "max_tilt_deg", "max_spin_dps"}
FAULTS = ("cap 0.6", "cap 0.5", "cap 0.4")  # the scenarios whose decisive metrics must all be within target
# measured: 65 of 76 since PX4's roll/pitch normalization (+-1/sqrt(2) per motor for a unit torque, was +-1) and
# its yaw torque low-pass are modelled (61 before: the fake tilted 25-35 % less after a fault); the 11 off are in
# GAPS with their reasons
MIN_WITHIN = 65
HOVER_ROWS = 7  # accelerometer and gyro noise per axis, max tilt
STEP_ROWS = 7  # offboard attitude step: roll rise time, errors per axis 1-2 s after, yaw overshoot,
# the attitude estimate's tilt and yaw error


def test_the_fake_predicts_the_stored_sitl_figures(s500: Vehicle) -> None:
    rows = run_virtual(compare_all(s500, json.loads(FIGURES.read_text())))
    assert len(rows) >= 62 + HOVER_ROWS + STEP_ROWS
    assert len([r for r in rows if r["scenario"] == "healthy"]) == HOVER_ROWS
    assert len([r for r in rows if r["scenario"] == "attitude step"]) == STEP_ROWS
    decisive = [r for r in rows if r["metric"] in DECISIVE and r["scenario"] in FAULTS]
    assert decisive and all(r["within"] for r in decisive), [r for r in decisive if not r["within"]]
    assert sum(r["within"] for r in rows) >= MIN_WITHIN
    assert [r for r in rows if r["why_not"] == "unexplained"] == []
