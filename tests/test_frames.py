from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import frames
from companion.model import thrust_direction

angle = st.floats(-math.pi + 1e-6, math.pi - 1e-6)
tilt = st.floats(-1.4, 1.4)
coord = st.floats(-1e4, 1e4)
vec3 = st.tuples(coord, coord, coord)


@given(vec3)
def test_position_round_trip(v: tuple[float, float, float]) -> None:
    ned = frames.enu_to_ned(v)
    assert ned.tolist() == [v[1], v[0], -v[2]]
    assert frames.ned_to_enu(ned).tolist() == pytest.approx(list(v))


@given(angle, tilt, tilt)
def test_euler_round_trip_and_matches_rotation(yaw: float, pitch: float, roll: float) -> None:
    e = np.array([roll, pitch, yaw])
    ned = frames.euler_enu_to_ned(e)
    back = frames.euler_ned_to_enu(ned)
    assert frames.wrap_angle(back - e) == pytest.approx([0, 0, 0], abs=1e-9)
    # the Euler conversion is the same attitude as the matrix conversion T R F
    r_ned = frames.enu_flu_rotation_to_ned_frd(frames.rotation_from_euler(e))
    np.testing.assert_allclose(frames.rotation_from_euler(ned), r_ned, atol=1e-9)


@given(angle, tilt, tilt)
def test_quaternion_round_trip(yaw: float, pitch: float, roll: float) -> None:
    e = np.array([roll, pitch, yaw])
    q = frames.quat_from_euler(e)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    assert frames.wrap_angle(frames.euler_from_quat(q) - e) == pytest.approx([0, 0, 0], abs=1e-7)
    # q rotates body vectors like the matrix does
    w, x, y, z = q
    r_q = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(r_q, frames.rotation_from_euler(e), atol=1e-9)


@given(angle, tilt, tilt)
def test_model_thrust_direction_is_body_z(yaw: float, pitch: float, roll: float) -> None:
    e = np.array([roll, pitch, yaw])
    np.testing.assert_allclose(thrust_direction(e), frames.rotation_from_euler(e)[:, 2], atol=1e-12)


@given(angle)
def test_hover_means_level(yaw: float) -> None:
    roll, pitch, thrust = frames.attitude_from_acceleration_ned([0.0, 0.0, 0.0], yaw, 1.7, 9.81)
    assert (float(roll), float(pitch)) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert float(thrust) == pytest.approx(1.7 * 9.81)
    assert frames.thrust_n_to_normalized(1.7 * 9.81, 0.5, 1.7 * 9.81) == pytest.approx(0.5)


@settings(max_examples=50)
@given(st.floats(0.1, 8.0), st.floats(-0.5, 0.5))
def test_accelerate_north_pitches_nose_down(a_north: float, yaw: float) -> None:
    roll, pitch, thrust = frames.attitude_from_acceleration_ned([a_north, 0.0, 0.0], yaw, 1.7, 9.81)
    assert float(pitch) < 0.0  # nose down in NED/FRD
    # and the attitude reproduces the requested acceleration
    r = frames.rotation_from_euler([float(roll), float(pitch), yaw])
    acc = -r[:, 2] * float(thrust) / 1.7 + np.array([0.0, 0.0, 9.81])
    np.testing.assert_allclose(acc, [a_north, 0.0, 0.0], atol=1e-9)


@given(st.floats(0.0, 60.0), st.floats(0.1, 0.8))
def test_thrust_normalization_round_trip(thrust_n: float, hover: float) -> None:
    t = frames.thrust_n_to_normalized(thrust_n, hover, 16.677)
    assert frames.normalized_to_thrust_n(t, hover, 16.677) == pytest.approx(thrust_n)


@given(vec3)
def test_body_rates_frd_flu(v: tuple[float, float, float]) -> None:
    assert frames.frd_to_flu(frames.flu_to_frd(v)).tolist() == pytest.approx(list(v))


@given(st.floats(-60, 60), st.floats(-179, 179), st.floats(-3000, 3000), st.floats(-3000, 3000))
def test_geodetic_round_trip(lat0: float, lon0: float, north: float, east: float) -> None:
    latlon = frames.local_ned_to_geodetic(north, east, lat0, lon0)
    ne = frames.geodetic_to_local_ned(latlon[0], latlon[1], lat0, lon0)
    assert ne.tolist() == pytest.approx([north, east], abs=1e-3)


def test_one_degree_of_latitude_is_111_km() -> None:
    assert frames.geodetic_to_local_ned(48.0, 11.0, 47.0, 11.0)[0] == pytest.approx(111_195, rel=1e-3)


accel = st.floats(-30.0, 30.0)


@given(st.tuples(accel, accel, accel), angle, tilt, tilt, st.floats(-20.0, 20.0))
def test_one_vector_versions_match_the_array_versions(
    a: tuple[float, float, float], yaw: float, pitch: float, roll: float, any_angle: float
) -> None:
    assert frames.ned_to_enu_floats(a) == tuple(frames.ned_to_enu(a).tolist())
    assert frames.enu_to_ned_floats(a) == tuple(frames.enu_to_ned(a).tolist())
    assert frames.quat_from_euler_floats(roll, pitch, yaw) == pytest.approx(
        frames.quat_from_euler([roll, pitch, yaw]).tolist(), abs=1e-15)
    arrays = [float(x) for x in frames.attitude_from_acceleration_ned(a, yaw, 1.5, 9.81)]
    assert frames.attitude_from_acceleration_ned_floats(a, yaw, 1.5, 9.81) == pytest.approx(arrays, abs=1e-12)
    assert frames.wrap_angle_float(any_angle) == pytest.approx(float(frames.wrap_angle(any_angle)), abs=1e-15)
