from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from companion.cli import app

runner = CliRunner()


def _record(path: Path) -> None:
    lines = [
        {"type": "state", "t_s": 3.1, "old": "MONITOR", "new": "DEGRADED", "reason": "motors [2]"},
        {"type": "report", "t_s": 3.1, "report": {"motor_limits_estimate": [1.0, 0.6, 1.0, 1.0]}},
        {"type": "state", "t_s": 3.3, "old": "DEGRADED", "new": "PLAN", "reason": "limits"},
        {"type": "state", "t_s": 3.4, "old": "PLAN", "new": "ENGAGE", "reason": "plan"},
        {"type": "state", "t_s": 3.6, "old": "ENGAGE", "new": "TRACK", "reason": "offboard engaged"},
        *[
            {"type": "setpoint", "t_s": 3.6 + 0.02 * k, "roll_rad": 0.1, "pitch_rad": -0.1, "yaw_rad": 0.0,
             "thrust": 0.55, "yaw_torque": -0.2, "reference_enu_m": [0, 0, 5], "position_error_m": 0.3,
             "hover_thrust": 0.52}
            for k in range(100)
        ],
        *[
            {"type": "telemetry", "t_s": 3.6 + 0.02 * k, "position_ned_m": [0.0, 0.0, -5.0 + 0.05 * k],
             "velocity_ned_mps": [0.0, 0.0, 1.0], "euler_ned_rad": [0.0, 0.0, 0.0]}
            for k in range(100)
        ],
        {"type": "state", "t_s": 9.0, "old": "TRACK", "new": "TOUCHDOWN", "reason": "ground contact"},
        {"type": "state", "t_s": 11.0, "old": "TOUCHDOWN", "new": "DONE", "reason": "landed and disarmed"},
    ]
    path.write_text("\n".join(json.dumps(x) for x in lines) + "\nnot json\n")


def test_report_summary_json_and_plot(tmp_path: Path) -> None:
    rec = tmp_path / "flight.jsonl"
    _record(rec)
    res = runner.invoke(app, ["report", str(rec), "--json", "--plot", str(tmp_path / "r.png")])
    assert res.exit_code == 0, res.output
    s = json.loads(res.output)
    assert s["final_state"] == "DONE"
    assert s["engaged_s"] == 3.6 and s["touchdown_s"] == 9.0 and s["detected_s"] == 3.1
    assert s["setpoints"] == 100
    assert abs(s["setpoint_interval_p99_s"] - 0.02) < 1e-6
    assert s["motor_limits_estimate"] == [1.0, 0.6, 1.0, 1.0]
    assert (tmp_path / "r.png").stat().st_size > 10_000


def test_report_missing_file_exits_2(tmp_path: Path) -> None:
    res = runner.invoke(app, ["report", str(tmp_path / "none.jsonl")])
    assert res.exit_code == 2
    assert "cannot read" in res.output
