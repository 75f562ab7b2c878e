from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from companion.cli import app
from companion.profile import bundled_profile_path

runner = CliRunner()
S500 = str(bundled_profile_path("s500"))


def test_show_prints_parameters_and_envelopes() -> None:
    res = runner.invoke(app, ["profile", "show", S500, "--motor-limit", "2:0.6"])
    assert res.exit_code == 0, res.output
    assert "thrust_coeff_n_per_rpm2" in res.output
    lines = [ln for ln in res.output.splitlines() if ln.startswith(("1.00,", "0."))]
    assert len(lines) == 4  # healthy and degraded, held and relaxed
    degraded_held = next(ln for ln in lines if ln.startswith("1.00,0.60") and "held" in ln)
    assert "11.52" in degraded_held and "NO" in degraded_held
    degraded_relaxed = next(ln for ln in lines if ln.startswith("1.00,0.60") and "relaxed" in ln)
    assert "21.76" in degraded_relaxed


def test_show_json_and_all_spelling() -> None:
    res = runner.invoke(app, ["profile", "show", S500, "--motor-limit", "all:0.8", "--json"])
    assert res.exit_code == 0
    doc = json.loads(res.output)
    env = [e for e in doc["envelopes"] if e["motor_limits"] == [0.8] * 4]
    assert len(env) == 2
    assert env[0]["max_thrust_n"] == pytest.approx(32 * 0.64)
    assert env[0]["can_hover"] is True


def test_bad_motor_limit_exits_2() -> None:
    for spec in ("5:0.5", "2:1.5", "2", "x:0.5", "2:nan"):
        res = runner.invoke(app, ["profile", "show", S500, "--motor-limit", spec])
        assert res.exit_code == 2, spec
        assert "--motor-limit" in res.output


def test_broken_profile_exits_2_without_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(S500).read_text().replace("mass_kg = 1.7 ", "mass_kg = -1 ", 1))
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "profile", "validate", S500, str(bad)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "bad.toml: vehicle.mass_kg" in proc.stderr
    assert "ok: " in proc.stdout
