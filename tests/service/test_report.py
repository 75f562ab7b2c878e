from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from companion.cli import app
from companion.report import FlightLog, plot_flight_log, read_flight_log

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
    assert s["outcome"] == "landed" and s["reason"] == "landed and disarmed"
    assert (tmp_path / "r.png").stat().st_size > 10_000


def test_report_text_states_outcome_and_rounds(tmp_path: Path) -> None:
    rec = tmp_path / "flight.jsonl"
    _record(rec)
    res = runner.invoke(app, ["report", str(rec)])
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    assert lines[0] == "outcome: landed (landed and disarmed)"
    assert "setpoint_interval_p99_s: 0.02 s" in lines  # not 0.020000000000000462
    assert "touchdown_s: 9.0 s" in lines and "detected_s: 3.1 s" in lines


def _log(states: list[tuple[str, str, str]], descent: list[float] | None = None) -> FlightLog:
    """A flight log with these (old, new, reason) transitions and, optionally, a descent at these speeds."""
    log = FlightLog(states=[{"t_s": 1.0 + k, "old": o, "new": n, "reason": r} for k, (o, n, r) in enumerate(states)])
    log.reports.append({"t_s": 1.0, "report": {"motor_limits_estimate": [1.0, 0.6, 1.0, 1.0]}})
    z_m = 5.0
    for k, v in enumerate(descent or []):
        z_m = max(z_m - v * 0.02, 0.0)
        log.telemetry.append({"t_s": 1.0 + 0.02 * k, "position_ned_m": [3.0, 4.0, -z_m],
                              "velocity_ned_mps": [0.0, 0.0, v if z_m > 0.0 else 0.0]})
    return log


DETECT = ("MONITOR", "DEGRADED", "motors [2]")
PLAN = ("DEGRADED", "PLAN", "limits")


@pytest.mark.parametrize(
    ("states", "outcome"),
    [
        ([DETECT, PLAN, ("PLAN", "MONITOR", "dry run: would fly a 14.0 s landing")], "dry run"),
        ([DETECT, PLAN, ("PLAN", "FALLBACK", "planner: no feasible landing plan"), ("FALLBACK", "DONE", "disarmed")],
         "fallback"),
        ([DETECT, PLAN, ("PLAN", "ENGAGE", "plan"), ("ENGAGE", "TRACK", "engaged"),
          ("TRACK", "FALLBACK", "pilot or PX4 switched to POSCTL"), ("FALLBACK", "DONE", "disarmed")], "stood down"),
        ([DETECT, PLAN, ("PLAN", "ENGAGE", "plan"), ("ENGAGE", "TRACK", "engaged")], "aborted"),
        ([], "no fault"),
    ],
)
def test_outcome_from_the_state_transitions(states: list[tuple[str, str, str]], outcome: str) -> None:
    assert _log(states).outcome()[0] == outcome


def test_touchdown_speed_crash_and_landing_error() -> None:
    fallback = [DETECT, PLAN, ("PLAN", "FALLBACK", "planner missed its deadline"), ("FALLBACK", "DONE", "disarmed")]
    crash = _log(fallback, descent=[3.0] * 150)
    assert crash.touchdown_speed_mps() == pytest.approx(3.0)
    assert crash.outcome() == ("crashed", "touchdown at 3.00 m/s after a fallback: planner missed its deadline")
    soft = _log(fallback, descent=[0.4] * 800)
    assert soft.touchdown_speed_mps() == pytest.approx(0.4) and soft.outcome()[0] == "fallback"
    soft.plans.append({"t_s": 2.0, "plan": {"target_m": [0.0, 0.0, 0.0], "motor_limits": [1.0, 0.55, 1.0, 1.0]}})
    assert soft.landing_error_m() == pytest.approx(5.0)  # stopped at east 4, north 3
    assert soft.summary()["motor_limits_planned"] == [1.0, 0.55, 1.0, 1.0]


def test_read_flight_log_sorts_and_counts(tmp_path: Path) -> None:
    rec = tmp_path / "r.jsonl"
    rec.write_text(
        '{"type": "state", "t_s": 2.0, "old": "DEGRADED", "new": "PLAN", "reason": "b"}\n'
        '{"type": "state", "t_s": 1.0, "old": "MONITOR", "new": "DEGRADED", "reason": "a"}\n'
        '{"type": "state", "t_s": 3.0, "old": "PLAN"}\n'
    )
    log = read_flight_log(rec)
    assert [s["reason"] for s in log.states] == ["a", "b"] and log.skipped == 1


def test_report_missing_file_exits_2(tmp_path: Path) -> None:
    res = runner.invoke(app, ["report", str(tmp_path / "none.jsonl")])
    assert res.exit_code == 2
    assert "cannot read" in res.output


def test_plot_has_a_title_and_labels_which_limits_it_shows(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib.pyplot as plt

    caught: list[Any] = []
    close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig: (caught.append(fig), close(fig)))
    rec = tmp_path / "flight.jsonl"
    _record(rec)
    log = read_flight_log(rec)
    log.plans.append({"t_s": 3.3, "plan": {"target_m": [0.0, 0.0, 0.0], "motor_limits": [1.0, 0.55, 1.0, 1.0],
                                          "planning_time_s": 0.1, "trajectory": {"t_s": [0.0], "x_m": [0.0],
                                                                                  "y_m": [0.0], "z_m": [5.0]}}})
    plot_flight_log(log, tmp_path / "r.png")
    fig = caught[0]
    assert fig._suptitle.get_text() == (
        "companion flight record flight.jsonl: landed: landed and disarmed (touchdown 1.00 m/s)"
    )
    limits = next(a for a in fig.axes if a.get_title() == "estimated motor limits")
    labels = [str(ln.get_label()) for ln in limits.get_lines()]
    assert "motor 2 point estimate" in labels and "motor 2 planned with (conservative end)" in labels
    planned = limits.get_lines()[labels.index("motor 2 planned with (conservative end)")]
    assert list(planned.get_ydata()) == [0.55, 0.55]
