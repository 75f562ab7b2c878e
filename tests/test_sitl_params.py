from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from companion.cli import app
from companion.errors import ConfigError
from companion.profile import Vehicle, bundled_profile_path, load_profile, vehicle_from_model
from companion.sim.vehicle import hover_command
from companion.sitl.params import format_value, is_int_param, px4_params, session_params, sitl_params

S500 = str(bundled_profile_path("s500"))
S500_EXPECTED = {
    "SIH_MASS": 1.7,
    "SIH_IXX": 0.0213,
    "SIH_IYY": 0.0221,
    "SIH_IZZ": 0.028,
    "SIH_T_MAX": 8.0,
    "SIH_Q_MAX": 0.1561,
    "SIH_L_ROLL": 0.171827,
    "SIH_L_PITCH": 0.171827,
    "SIH_KDV": 0.0006,
    "SIH_KDW": 0.04,
    "SIH_T_TAU": 0.04,
    "SIH_ESC_MAXRPM": 4417.261,
    "MPC_THR_HOVER": 0.5212,
}


def _s500() -> Vehicle:
    return load_profile(bundled_profile_path("s500"))


def _edited(vehicle: Vehicle, section: str, **changes: object) -> Vehicle:
    m = vehicle.model
    if section == "motors":
        return vehicle_from_model(m.model_copy(update={"motors": changes["motors"]}), "edited.toml")
    sec = getattr(m, section).model_copy(update=changes)
    return vehicle_from_model(m.model_copy(update={section: sec}), "edited.toml")


def test_s500_values() -> None:
    params = px4_params(_s500())
    assert set(params) == set(S500_EXPECTED)
    for name, expected in S500_EXPECTED.items():
        assert round(params[name], 4) == pytest.approx(round(expected, 4)), name
    assert params["SIH_ESC_MAXRPM"] == pytest.approx(4417.261)
    assert params["SIH_L_ROLL"] == pytest.approx(0.171827)


def test_values_follow_the_profile() -> None:
    v = _s500()
    base = px4_params(v)
    heavier = px4_params(_edited(v, "vehicle", mass_kg=2.0))
    assert heavier["SIH_MASS"] == 2.0
    assert heavier["MPC_THR_HOVER"] == pytest.approx(base["MPC_THR_HOVER"] * 2.0 / 1.7)
    faster = px4_params(_edited(v, "rotor", max_rpm=5000.0))
    assert faster["SIH_T_MAX"] == pytest.approx(4.1e-7 * 5000.0**2)
    assert faster["SIH_Q_MAX"] == pytest.approx(8e-9 * 5000.0**2)
    assert faster["SIH_ESC_MAXRPM"] == 5000.0
    slow = px4_params(_edited(v, "rotor", time_constant_s=0.07))
    assert slow["SIH_T_TAU"] == 0.07


def test_hover_command_has_no_idle_thrust() -> None:
    # SIH's thrust is T_MAX * u from zero; the fake autopilot's motors give idle-rpm thrust at command 0,
    # so its hover command is lower (0.510 against 0.521 for the S500).
    v = _s500()
    params = px4_params(v)
    assert 4 * params["SIH_T_MAX"] * params["MPC_THR_HOVER"] == pytest.approx(v.weight_n)
    assert hover_command(v) < params["MPC_THR_HOVER"] - 0.005
    no_idle = _edited(v, "rotor", idle_rpm=0.0)
    assert hover_command(no_idle) == pytest.approx(px4_params(no_idle)["MPC_THR_HOVER"])


def test_kdv_is_the_mean_linear_drag() -> None:
    v = _edited(_s500(), "aero", drag_x_ns_per_m=0.01, drag_y_ns_per_m=0.02, drag_z_ns_per_m=0.06)
    assert px4_params(v)["SIH_KDV"] == pytest.approx(0.03)


def test_kdw_is_the_yaw_damping_only() -> None:
    v = _s500()
    roll_damped = _edited(v, "aero", rot_damping_roll_nms_per_rad=0.3, rot_damping_pitch_nms_per_rad=0.3)
    assert px4_params(roll_damped)["SIH_KDW"] == pytest.approx(0.04)
    assert px4_params(_edited(v, "aero", rot_damping_yaw_nms_per_rad=0.07))["SIH_KDW"] == pytest.approx(0.07)


def test_arms_are_lateral_and_longitudinal_offsets() -> None:
    v = _s500()
    motors = [
        m.model_copy(update={"x_m": 0.1 if m.x_m > 0 else -0.1, "y_m": 0.2 if m.y_m > 0 else -0.2})
        for m in v.model.motors
    ]
    params = px4_params(_edited(v, "motors", motors=motors))
    assert params["SIH_L_ROLL"] == pytest.approx(0.2)
    assert params["SIH_L_PITCH"] == pytest.approx(0.1)


def test_layout_sih_cannot_fly_is_refused() -> None:
    v = _s500()
    mirrored = [m.model_copy(update={"y_m": -m.y_m}) for m in v.model.motors]
    with pytest.raises(ConfigError, match=r"motors\[1\]\.y_m"):
        px4_params(_edited(v, "motors", motors=mirrored))
    uneven = [v.model.motors[0].model_copy(update={"x_m": 0.25}), *v.model.motors[1:]]
    with pytest.raises(ConfigError, match=r"motors\[1\]\.x_m.*one arm per axis"):
        px4_params(_edited(v, "motors", motors=uneven))
    spins = [m.model_copy(update={"spin": "cw" if m.spin == "ccw" else "ccw"}) for m in v.model.motors]
    with pytest.raises(ConfigError, match=r"^edited\.toml: motors\.spin"):
        px4_params(_edited(v, "motors", motors=spins))


def test_session_settings_and_types() -> None:
    session = session_params()
    assert session == {"COM_OBL_RC_ACT": 4, "SYS_FAILURE_EN": 1, "MIS_TAKEOFF_ALT": 20.0}
    assert is_int_param(session["COM_OBL_RC_ACT"]) and is_int_param(session["SYS_FAILURE_EN"])
    assert not is_int_param(session["MIS_TAKEOFF_ALT"])  # PX4 declares it FLOAT
    both = sitl_params(_s500())
    assert list(both)[: len(S500_EXPECTED)] == list(px4_params(_s500()))
    assert all(not is_int_param(both[n]) for n in S500_EXPECTED)


def test_format_value() -> None:
    assert format_value(4) == "4"
    assert format_value(20.0) == "20"
    assert format_value(0.1560976) == "0.1560976"
    assert format_value(4417.261) == "4417.261"


def test_x500_is_flyable() -> None:
    params = px4_params(load_profile(bundled_profile_path("x500")))
    assert params["SIH_L_ROLL"] == pytest.approx(0.174)
    assert 0.0 < params["MPC_THR_HOVER"] < 1.0


def _cli(*args: str) -> tuple[int, str, str]:
    res = CliRunner().invoke(app, ["profile", "px4-params", *args])
    return res.exit_code, res.stdout, res.stderr


def test_cli_prints_pxh_param_set_lines() -> None:
    code, out, _ = _cli(S500)
    assert code == 0
    lines = out.splitlines()
    assert lines[0] == "param set SIH_MASS 1.7"
    assert "param set SIH_T_MAX 8" in lines
    assert "param set MPC_THR_HOVER 0.5211563" in lines
    assert len(lines) == len(S500_EXPECTED)
    code, out, _ = _cli(S500, "--session")
    assert code == 0
    assert out.splitlines()[-3:] == [
        "param set COM_OBL_RC_ACT 4",
        "param set SYS_FAILURE_EN 1",
        "param set MIS_TAKEOFF_ALT 20",
    ]


def test_cli_mavlink_file_carries_param_types() -> None:
    code, out, _ = _cli(S500, "--format", "mavlink", "--session")
    assert code == 0
    rows = [ln.split("\t") for ln in out.splitlines() if not ln.startswith("#")]
    by_name = {r[2]: r for r in rows}
    assert len(rows) == len(S500_EXPECTED) + 3
    assert by_name["SIH_ESC_MAXRPM"] == ["1", "1", "SIH_ESC_MAXRPM", "4417.261", "9"]
    assert by_name["COM_OBL_RC_ACT"][3:] == ["4", "6"]
    assert by_name["MIS_TAKEOFF_ALT"][3:] == ["20", "9"]


def test_cli_json_round_trips_the_values() -> None:
    code, out, _ = _cli(S500, "--format", "json")
    assert code == 0
    doc = json.loads(out)
    assert doc["schema"] == "companion.px4-params/1" and doc["profile"] == "S500"
    assert doc["params"] == px4_params(_s500())


def test_cli_bad_input_exits_2_with_one_line(tmp_path: Path) -> None:
    code, out, err = _cli(S500, "--format", "xml")
    assert (code, out) == (2, "")
    assert err.strip() == "error: --format: 'xml' is not one of shell, mavlink, json"
    code, out, err = _cli(str(tmp_path / "missing.toml"))
    assert (code, out) == (2, "")
    assert err.startswith("error: ") and "missing.toml" in err and len(err.strip().splitlines()) == 1


def test_cli_takes_a_bundled_profile_name() -> None:
    by_name = _cli("s500")
    assert by_name[0] == 0
    assert by_name == _cli(S500)
