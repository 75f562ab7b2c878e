"""``companion campaign``: grid errors, a small campaign (pool and Ray), resuming, determinism and the report."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from companion.campaign.flight import Case, fly, fly_case
from companion.campaign.grid import load_grid
from companion.campaign.report import SCHEMA, smallest_savable
from companion.campaign.results import RESULTS_NAME, read_rows, write_rows
from companion.campaign.runner import run_campaign
from companion.cli import app

# Short flights: the fault at 1 s, an untouched vehicle counts as flying 2 s later, nothing flies beyond 4 s.
GRID = """
profile = "s500"
[grid]
motors = [2]
laws = ["cap"]
fractions = {fractions}
altitudes_m = [5.0]
telemetry = ["esc"]
seeds = [1]
onsets_s = [1.0]
[flight]
observe_s = 2.0
max_flight_s = 4.0
"""


def _grid(tmp_path: Path, fractions: str = "[0.4, 0.95]", name: str = "grid.toml") -> Path:
    path = tmp_path / name
    path.write_text(GRID.format(fractions=fractions))
    return path


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (('fractions = [0.4, 0.95]', 'fractions = [0.4, 1.5]'), "grid.fractions"),
        (('laws = ["cap"]', 'laws = ["half"]'), "grid.laws"),
        (('seeds = [1]\n', ''), "grid.seeds"),
        (('motors = [2]', 'motors = [2, 2]'), "grid.motors"),
        (('observe_s = 2.0', 'observe = 2.0'), "flight.observe"),
        (('profile = "s500"', 'profile = "s5000"'), "profile"),
        (('[grid]', '[grid'), "not valid TOML"),
    ],
)
def test_bad_grid_is_one_line_naming_the_field_exit_2(tmp_path: Path, edit: tuple[str, str], field: str) -> None:
    path = tmp_path / "grid.toml"
    path.write_text(GRID.format(fractions="[0.4, 0.95]").replace(*edit))
    result = CliRunner().invoke(app, ["campaign", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert lines[0].startswith("error: ") and field in lines[0], result.output
    assert not (tmp_path / "out").exists()  # nothing written


def test_bad_options_exit_2(tmp_path: Path) -> None:
    grid = _grid(tmp_path)
    runner = CliRunner()
    for args, text in ((["--out", str(tmp_path / "o"), "--workers", "0"], "--workers"),
                       ([], "--out"),
                       (["--out", str(grid)], "--out")):
        result = runner.invoke(app, ["campaign", str(grid), *args])
        assert result.exit_code == 2 and text in result.output, result.output
    result = runner.invoke(app, ["campaign", "report", str(tmp_path / "missing.parquet")])
    assert result.exit_code == 2 and "no such file" in result.output


def test_a_case_flies_the_same_every_time() -> None:
    case = Case("s500", 2, "cap", 0.4, 5.0, "esc", 1, onset_s=1.0, observe_s=2.0, max_flight_s=4.0)
    a, b = fly(case, "px4"), fly(case, "px4")
    assert a.pop("cpu_s") > 0.0 and b.pop("cpu_s") > 0.0
    assert a == b
    assert a["outcome"] == "crashed" and a["impact_vertical_mps"] > 3.0  # PX4 alone cannot hold cap 0.4
    assert a["distance_from_site_m"] == pytest.approx(141.4, abs=1.0)


def test_campaign_writes_results_map_summary_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["campaign", str(_grid(tmp_path)), "--out", str(out), "--workers", "2"])
    assert result.exit_code == 0, result.output
    rows = read_rows(out / RESULTS_NAME)
    assert sorted((r["fraction"], r["pilot"]) for r in rows) == [
        (0.4, "companion"), (0.4, "px4"), (0.95, "companion"), (0.95, "px4")]
    by = {(r["fraction"], r["pilot"]): r for r in rows}
    assert by[0.4, "px4"]["outcome"] == "crashed"
    assert by[0.4, "companion"]["detection_latency_s"] < 0.5  # ESC rpm: detected at once
    assert by[0.4, "companion"]["outcome"] != "crashed"
    assert by[0.95, "px4"]["outcome"] == "flying" and by[0.95, "companion"]["service_outcome"] == "monitor"
    assert all(r["cpu_s"] > 0.0 for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["schema"] == SCHEMA and summary["flights"] == 4
    assert summary["counts"]["px4"] == {"landed": 0, "flying": 1, "crashed": 1}
    assert summary["run"]["workers"] == 2 and summary["run"]["flights"] == 4
    assert (out / "map.png").read_bytes()[:4] == b"\x89PNG"

    # a campaign killed halfway through a case: that case is flown again, whole; the finished one is skipped
    write_rows(out / RESULTS_NAME, [r for r in rows if not (r["fraction"] == 0.4 and r["pilot"] == "px4")])
    grid = load_grid(_grid(tmp_path, "[0.4, 0.95, 0.99]"))
    run = run_campaign(grid, out, workers=1)
    assert (run.flown_cases, run.skipped_cases) == (2, 1)
    again = {(r["fraction"], r["pilot"]): r for r in read_rows(out / RESULTS_NAME)}
    assert len(again) == 6
    for key, row in by.items():  # the re-flown case gives the same rows
        assert {k: v for k, v in again[key].items() if k != "cpu_s"} == {k: v for k, v in row.items() if k != "cpu_s"}

    (out / "map.png").unlink()
    result = CliRunner().invoke(app, ["campaign", "report", str(out / RESULTS_NAME)])
    assert result.exit_code == 0, result.output
    assert "| cap | esc | 2 | 5 |" in result.output
    assert (out / "map.png").exists()
    assert "run" not in json.loads((out / "summary.json").read_text())  # re-rendered from the file alone


def test_smallest_savable_is_where_every_larger_fraction_was_saved() -> None:
    def row(pilot: str, fraction: float, outcome: str) -> dict[str, object]:
        return {"law": "cap", "telemetry": "esc", "motor": 2, "altitude_m": 20.0, "pilot": pilot,
                "fraction": fraction, "outcome": outcome}

    rows = [row("companion", 0.3, "landed"), row("companion", 0.4, "crashed"), row("companion", 0.5, "landed"),
            row("companion", 0.5, "landed"), row("companion", 0.6, "flying"),
            row("px4", 0.3, "crashed"), row("px4", 0.5, "crashed"), row("px4", 0.6, "crashed")]
    assert smallest_savable(rows) == [{"law": "cap", "telemetry": "esc", "motor": 2, "altitude_m": 20.0,
                                       "companion": 0.5, "px4": None}]


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is not installed (companion[cluster])")
def test_the_same_campaign_on_local_ray_gives_the_same_rows(tmp_path: Path) -> None:
    grid = load_grid(_grid(tmp_path, "[0.95]"))
    ray = run_campaign(grid, tmp_path / "ray", ray_address="local")
    assert ray.flown_cases == 1 and ray.engine == "ray:local"
    here = fly_case(grid.cases()[0])

    def strip(rows: list[dict[str, object]]) -> list[dict[str, object]]:
        return sorted(({k: v for k, v in r.items() if k != "cpu_s"} for r in rows), key=lambda r: str(r["pilot"]))

    assert strip(ray.rows) == strip(here)
