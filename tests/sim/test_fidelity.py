"""The fake must keep predicting PX4 SITL: the stored SITL figures against the fake, in simulated time.

The figures (``benchmarks/data/sitl_figures.json``) were measured on PX4 v1.16.0 SIH set to the S500 by
``benchmarks/sitl_figures.py``; ``benchmarks/fake_vs_sitl.py`` prints the whole table. This test fails when the
fake drifts away from them: what decides a landing (how fast PX4 alone sinks and hits the ground, the weak
motor's output and rpm) must stay within target, and the overall count may not drop.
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
# its yaw torque low-pass are modelled (61 before: the fake tilted 25-35 % less after a fault). Off: cap 0.6 with
# yaw zeroed tilts 10.8 deg against SIH's 8.5 (a second SITL run gave 10.0); the benign scale 0.8 case's altitude,
# where the fake's estimate wanders +0.4 m and SIH's truth moved -0.15 m; in the healthy hover the fake's IMU is
# 5-40x quieter than SIH's (accelerometer 0.05 against 0.4-1.2 m/s^2, gyro 0.003 against 0.03-0.13 rad/s) and it
# does not jitter (SIH: 2.2 deg max tilt, from the gyro noise its rate loop flies on); during the offboard attitude
# step PX4's attitude estimate was off the truth by up to 2.9 deg of tilt and 12 deg of yaw, the fake's is the truth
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
