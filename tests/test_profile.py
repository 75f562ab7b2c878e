from __future__ import annotations

import re
from pathlib import Path

import pytest

from companion.errors import ConfigError
from companion.profile import Vehicle, bundled_profile_path, load_profile, parse_profile

S500_TEXT = (bundled_profile_path("s500")).read_text()


def _broken(old: str, new: str) -> str:
    assert old in S500_TEXT, old
    return S500_TEXT.replace(old, new, 1)


def test_s500_carries_table_1(s500: Vehicle) -> None:
    assert s500.mass_kg == 1.7
    assert s500.thrust_coeff == 4.1e-7
    assert s500.drag_coeff == 8e-9
    assert tuple(s500.inertia_kgm2) == (0.0213, 0.0221, 0.028)
    assert s500.rotor_inertia_kgm2 == 6.8e-4
    assert tuple(s500.drag_lin_ns_per_m) == (5.5e-4, 5.5e-4, 6.3e-4)
    assert tuple(s500.rot_drag_quad) == (5.5e-4, 5.5e-4, 6.3e-4)
    # the paper's a_p, a_q, a_r (Table 1) follow from the inertias, eq. (8)
    ix, iy, iz = s500.inertia_kgm2
    assert (iy - iz) / ix == pytest.approx(-0.2770, abs=5e-4)
    assert (iz - ix) / iy == pytest.approx(0.3032, abs=5e-4)
    assert (ix - iy) / iz == pytest.approx(-0.0286, abs=5e-4)
    # moment arm 0.243 m, quad-X
    arms = [float((x**2 + y**2) ** 0.5) for x, y in s500.motor_xy_flu_m]
    assert arms == pytest.approx([0.243] * 4, abs=1e-5)
    assert s500.max_thrust_n == pytest.approx(32.0, abs=1e-4)
    assert s500.limits.touchdown_speed_mps <= 0.5


def test_px4_quad_x_numbering(s500: Vehicle) -> None:
    # 1 front-right ccw, 2 rear-left ccw, 3 front-left cw, 4 rear-right cw; FLU: y left
    x, y = s500.motor_xy_flu_m[:, 0], s500.motor_xy_flu_m[:, 1]
    assert [bool(v > 0) for v in x] == [True, False, True, False]
    assert [bool(v > 0) for v in y] == [False, True, True, False]
    assert s500.yaw_sign.tolist() == [-1.0, -1.0, 1.0, 1.0]


def test_arrays_are_read_only(s500: Vehicle) -> None:
    with pytest.raises(ValueError):
        s500.inertia_kgm2[0] = 1.0


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("mass_kg = 1.7 ", "", r"vehicle\.mass_kg: missing field"),
        ("mass_kg = 1.7 ", "mass_kg = -1.7 ", r"vehicle\.mass_kg: .*greater than 0"),
        ("mass_kg = 1.7 ", "mass_kg = nan ", r"vehicle\.mass_kg: .*finite"),
        ("ixx_kgm2 = 0.0213 ", "ixx_kgm2 = 0.0213\nixy_kgm2 = 0.0 ", r"inertia\.ixy_kgm2: unknown key"),
        ('spin = "ccw"', 'spin = "up"', r"motors\[1\]\.spin"),
        ("idle_rpm = 660.0", "idle_rpm = 5000.0", r"rotor: .*idle_rpm .* below max_rpm"),
        ("touchdown_speed_mps = 0.5 ", "touchdown_speed_mps = 2.0 ", r"limits\.touchdown_speed_mps"),
    ],
)
def test_broken_profile_names_file_and_field(old: str, new: str, field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_profile(_broken(old, new), "broken.toml")
    msg = str(exc.value)
    assert msg.startswith("broken.toml")
    assert re.search(field, msg), msg


def test_wrong_motor_count() -> None:
    text = S500_TEXT.split("[[motors]]   # 4")[0] + "\n[limits]\n" + S500_TEXT.split("[limits]")[1]
    with pytest.raises(ConfigError, match=r"motors: List should have at least 4 items"):
        parse_profile(text, "three.toml")


def test_bad_toml_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"not valid TOML"):
        parse_profile("mass_kg = = 1", "x.toml")
    with pytest.raises(ConfigError, match=r"nope\.toml: cannot read: no such profile file \(and not a bundled profile"):
        load_profile(tmp_path / "nope.toml")
    (tmp_path / "dir.toml").mkdir()
    with pytest.raises(ConfigError, match=r"dir\.toml: cannot read"):
        load_profile(tmp_path / "dir.toml")


def test_binary_file_is_a_config_error(tmp_path: Path) -> None:
    junk = tmp_path / "junk.toml"
    junk.write_bytes(bytes(range(128, 256)) * 3)
    with pytest.raises(ConfigError, match=r"junk\.toml: not a text file \(invalid UTF-8"):
        load_profile(junk)


def test_bundled_names_load_from_any_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert load_profile("s500").name == "S500" and load_profile("x500").name == "X500"
    (tmp_path / "s500").write_text(S500_TEXT.replace('name = "S500"', 'name = "local"', 1))
    assert load_profile("s500").name == "local"  # an existing file wins over the bundled name


def _motor(text: str, n: int, x_m: float, y_m: float, spin: str | None = None) -> str:
    """The profile text with motor ``n``'s position (and spin) replaced."""
    head, *motors = text.split("[[motors]]")
    lines = motors[n - 1].splitlines()
    lines = [f"x_m = {x_m}" if ln.startswith("x_m") else f"y_m = {y_m}" if ln.startswith("y_m") else ln for ln in lines]
    if spin is not None:
        lines = [f'spin = "{spin}"' if ln.startswith("spin") else ln for ln in lines]
    motors[n - 1] = "\n".join(lines) + "\n"
    return "[[motors]]".join([head, *motors])


def test_a_vehicle_too_heavy_to_fly_is_rejected() -> None:
    with pytest.raises(ConfigError, match=r"heavy.toml: rotor: all motors at max_rpm give 32 N, not more than the"):
        parse_profile(_broken("mass_kg = 1.7 ", "mass_kg = 3.5 "), "heavy.toml")


def test_coincident_rotors_are_rejected() -> None:
    text = _motor(S500_TEXT, 2, 0.171827, 0.171827)  # motor 2 on top of motor 1
    with pytest.raises(ConfigError, match=r"motors\[2\] is at the position of motors\[1\]"):
        parse_profile(text, "twin.toml")


def test_layout_that_cannot_yaw_or_roll_independently_is_rejected() -> None:
    # both ccw rotors on the right side: roll and yaw torques are no longer independent
    text = _motor(_motor(S500_TEXT, 2, -0.171827, 0.171827, "ccw"), 4, -0.171827, -0.171827, "cw")
    with pytest.raises(ConfigError, match=r"motors: with these positions and spins the rotors cannot produce"):
        parse_profile(text, "sided.toml")
    # all four rotors on one line through the centre: no pitch (or roll) torque at all
    line = _motor(_motor(_motor(S500_TEXT, 1, 0.3, 0.0), 2, -0.3, 0.0), 3, 0.15, 0.0)
    line = _motor(line, 4, -0.15, 0.0)
    with pytest.raises(ConfigError, match=r"motors: with these positions"):
        parse_profile(line, "line.toml")


def test_both_profiles_load(x500: Vehicle) -> None:
    assert x500.mass_kg == 2.0
    assert x500.max_thrust_n == pytest.approx(4 * 8.54858e-06 * 1000.0**2, rel=1e-4)
