"""``companion plan``: exit codes, JSON contract, CSV, plot, and clear errors without tracebacks."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from companion.cli.plan import plan
from companion.planner import CSV_COLUMNS, SCHEMA
from companion.profile import bundled_profile_path

S500 = str(bundled_profile_path("s500"))
TOP_LEVEL = {
    "schema",
    "profile",
    "start_m",
    "target_m",
    "cost",
    "algorithm",
    "strategy",
    "motor_limits",
    "feasible",
    "landing_time_s",
    "touchdown_speed_mps",
    "final_position_m",
    "yaw_mode",
    "planning_time_s",
    "evaluations",
    "violations",
    "keep_out",
    "keep_out_clearance_m",
    "trajectory",
}
TRAJECTORY = {
    "t_s",
    "x_m",
    "y_m",
    "z_m",
    "vx_mps",
    "vy_mps",
    "vz_mps",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "p_radps",
    "q_radps",
    "r_radps",
    "thrust_n",
    "rotor_rpm",
}

app = typer.Typer()
app.command()(plan)
runner = CliRunner()


def run(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(app, ["--profile", S500, *args])
    return result.exit_code, result.stdout, result.stderr


def test_feasible_plan_exits_0_and_writes_json_to_stdout_only() -> None:
    code, out, err = run("--start", "100,100,20", "--target", "0,0,0", "--json", "-", "--seed", "1")
    assert code == 0, err
    doc = json.loads(out)  # stdout is nothing but the JSON document
    assert set(doc) == TOP_LEVEL
    assert doc["schema"] == SCHEMA and doc["profile"] == "S500" and doc["feasible"] is True
    assert doc["violations"] == [] and doc["motor_limits"] == [1.0, 1.0, 1.0, 1.0]
    assert doc["cost"] == "min-time" and doc["algorithm"] == "mga" and doc["strategy"] == "horizon"
    assert doc["yaw_mode"] == "relaxed" and doc["start_m"] == [100.0, 100.0, 20.0]
    assert doc["touchdown_speed_mps"] <= 0.5 and doc["evaluations"] > 0 and doc["planning_time_s"] > 0
    traj = doc["trajectory"]
    assert set(traj) == TRAJECTORY
    n = len(traj["t_s"])
    assert all(len(v) == n for v in traj.values())
    assert all(len(row) == 4 for row in traj["rotor_rpm"])
    assert doc["landing_time_s"] == pytest.approx(traj["t_s"][-1])
    assert "landing time" in err  # the summary goes to stderr when stdout carries JSON


def test_outputs_to_files_and_summary_table(tmp_path: Path) -> None:
    js, cs, png = tmp_path / "p.json", tmp_path / "p.csv", tmp_path / "p.png"
    code, out, _ = run(
        "--start", "30,-20,10", "--motor-limit", "2:0.8", "--cost", "min-distance", "--algorithm", "mpso",
        "--json", str(js), "--csv", str(cs), "--plot", str(png),
    )  # fmt: skip
    assert code == 0
    for key in ("feasible", "landing time", "touchdown speed", "final error", "max tilt", "planning time"):
        assert key in out
    doc = json.loads(js.read_text())
    assert doc["motor_limits"] == [1.0, 0.8, 1.0, 1.0] and doc["cost"] == "min-distance"
    rows = list(csv.reader(cs.read_text().splitlines()))
    assert tuple(rows[0]) == CSV_COLUMNS and len(rows) - 1 == len(doc["trajectory"]["t_s"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_infeasible_exits_1_and_still_writes_the_violations(tmp_path: Path) -> None:
    js = tmp_path / "p.json"
    code, out, _ = run("--start", "100,100,20", "--motor-limit", "all:0.6", "--json", str(js))
    assert code == 1
    doc = json.loads(js.read_text())
    assert doc["feasible"] is False and doc["violations"][0].startswith("hover:")
    assert doc["landing_time_s"] is None
    assert "NO" in out


def test_stepwise_reports_its_hard_touchdown() -> None:
    code, out, _ = run("--start", "10,10,5", "--strategy", "stepwise", "--json", "-")
    doc = json.loads(out)
    assert code == (0 if doc["feasible"] else 1)
    assert doc["strategy"] == "stepwise"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--start", "100,100"), "three comma-separated numbers"),
        (("--start", "1,2,3", "--cost", "fast"), "--cost must be one of"),
        (("--start", "1,2,3", "--algorithm", "ga"), "--algorithm must be one of"),
        (("--start", "1,2,3", "--strategy", "greedy"), "--strategy must be one of"),
        (("--start", "1,2,3", "--yaw-mode", "free"), "--yaw-mode must be one of"),
        (("--start", "1,2,3", "--motor-limit", "5:0.5"), "motor must be 1..4"),
        (("--start", "1,2,3", "--deadline", "-1"), "deadline_s must be a positive"),
        (("--start", "1,2,-3"), "below the target"),
    ],
)
def test_bad_input_exits_2_with_a_clear_message(args: tuple[str, ...], message: str) -> None:
    code, out, err = run(*args)
    assert code == 2
    assert message in err and "Traceback" not in err + out


def test_missing_profile_exits_2(tmp_path: Path) -> None:
    result = runner.invoke(app, ["--profile", str(tmp_path / "none.toml"), "--start", "1,2,3"])
    assert result.exit_code == 2 and "none.toml" in result.stderr and "Traceback" not in result.output


def test_keep_out_cylinder_is_avoided_reported_and_drawn(tmp_path: Path) -> None:
    png = tmp_path / "zones.png"
    code, out, err = run(
        "--start", "100,100,20", "--keep-out-cylinder", "50,50,10,40", "--json", "-", "--plot", str(png)
    )  # fmt: skip
    assert code == 0, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads(out)
    (zone,) = doc["keep_out"]
    assert zone["shape"] == "cylinder" and zone["center_m"] == [50.0, 50.0] and zone["radius_m"] == 10.0
    assert zone["bottom_z_m"] == 0.0 and zone["top_z_m"] == 40.0
    assert doc["keep_out_clearance_m"][0] >= zone["margin_m"]
    assert "keep-out" in err


def test_keep_out_geojson_needs_home(tmp_path: Path) -> None:
    zones = tmp_path / "zones.geojson"
    zones.write_text(
        '{"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": {"type": "Point", '
        '"coordinates": [8.5462, 47.3981]}, "properties": {"radius_m": 8, "ceiling_m": 30, "name": "mast"}}]}'
    )
    code, _, err = run("--start", "100,100,20", "--keep-out", str(zones))
    assert code == 2 and "--home" in err
    code, out, err = run("--start", "100,100,20", "--keep-out", str(zones), "--home", "47.3977,8.5456", "--json", "-")
    assert code == 0, err
    assert json.loads(out)["keep_out"][0]["name"] == "mast"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--start", "100,100,20", "--seed", "-1"), "--seed -1"),
        (("--start", "1e308,0,0"), "--start"),
        (("--start", "1,2,3", "--target", "0,-1e9,0"), "--target"),
        (("--start", "1,2,3", "--start-velocity", "0,1e6,0"), "--start-velocity"),
        (("--start", "1,2,3", "--keep-out-cylinder", "1,2,3"), "--keep-out-cylinder"),
        (("--start", "1,2,3", "--keep-out-cylinder", "1,2,-3,5"), "--keep-out-cylinder"),
        (("--start", "1,2,3", "--keep-out-margin", "nan"), "--keep-out-margin"),
    ],
)
def test_absurd_input_exits_2_naming_the_option(args: tuple[str, ...], message: str) -> None:
    code, out, err = run(*args)
    assert code == 2
    assert message in err and "Traceback" not in err + out
    assert len(err.strip().splitlines()) == 1


def test_a_bad_plot_path_writes_nothing(tmp_path: Path) -> None:
    js, cs = tmp_path / "p.json", tmp_path / "p.csv"
    code, _, err = run("--start", "10,10,5", "--json", str(js), "--csv", str(cs), "--plot", str(tmp_path / "x.xyz"))
    assert code == 2 and "--plot" in err
    assert not js.exists() and not cs.exists()


def test_an_unwritable_output_is_refused_before_planning(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    js = tmp_path / "p.json"
    code, _, err = run("--start", "10,10,5", "--json", str(js), "--csv", str(blocker / "p.csv"))
    assert code == 2 and "--csv" in err and "Traceback" not in err
    assert not js.exists()
    code, _, err = run("--start", "10,10,5", "--json", str(tmp_path))
    assert code == 2 and "--json" in err
