from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.model import (
    N_STATE,
    S,
    U,
    allocate,
    gyro_speed_radps,
    hover_state,
    inputs_from_rotor_speeds,
    mixer_matrix,
    rk4_step,
    simulate,
    state_derivative,
)
from companion.model.motor import command_from_rpm, degraded_rpm, lag_step, rpm_from_command
from companion.profile import ProfileModel, Vehicle, vehicle_from_model


def plus_layout(v: Vehicle) -> Vehicle:
    """The paper's plus layout: 1 front, 2 left, 3 rear, 4 right (FRD y right), 1 and 3 cw."""
    arm = 0.243
    data = v.model.model_dump()
    data["motors"] = [
        {"x_m": arm, "y_m": 0.0, "spin": "cw"},
        {"x_m": 0.0, "y_m": -arm, "spin": "ccw"},
        {"x_m": -arm, "y_m": 0.0, "spin": "cw"},
        {"x_m": 0.0, "y_m": arm, "spin": "ccw"},
    ]
    return vehicle_from_model(ProfileModel.model_validate(data), "plus")


def test_plus_mixer_is_eqs_16_to_19(s500: Vehicle) -> None:
    v = plus_layout(s500)
    rng = np.random.default_rng(0)
    w = rng.uniform(1000, 4400, size=(50, 4))
    b, d, arm = v.thrust_coeff, v.drag_coeff, 0.243
    w2 = w**2
    expected = np.stack(
        [
            b * w2.sum(axis=1),
            b * arm * (w2[:, 1] - w2[:, 3]),
            b * arm * (w2[:, 2] - w2[:, 0]),
            d * (w2[:, 0] - w2[:, 1] + w2[:, 2] - w2[:, 3]),
        ],
        axis=1,
    )
    np.testing.assert_allclose(inputs_from_rotor_speeds(w, v), expected, rtol=1e-12, atol=1e-15)
    # eq. (15), in rad/s
    np.testing.assert_allclose(
        gyro_speed_radps(w, v), (w[:, 0] - w[:, 1] + w[:, 2] - w[:, 3]) * 2 * np.pi / 60, rtol=1e-12
    )


def test_quad_x_mixer_signs(s500: Vehicle) -> None:
    m = mixer_matrix(s500)
    # motor 1 front-right: rolls right-down (negative FLU roll), pitches nose-up... thrust at front -> -pitch
    assert m[U.ROLL].tolist() == pytest.approx([-m[U.ROLL, 2], m[U.ROLL, 2], m[U.ROLL, 2], -m[U.ROLL, 2]])
    assert m[U.PITCH, 0] < 0 and m[U.PITCH, 1] > 0
    assert m[U.YAW].tolist() == pytest.approx([-8e-9, -8e-9, 8e-9, 8e-9])


def test_hover_equilibrium(s500: Vehicle) -> None:
    alloc = allocate([s500.weight_n, 0.0, 0.0, 0.0], s500)
    u = inputs_from_rotor_speeds(alloc.rotor_rpm, s500)
    xdot = state_derivative(hover_state((1.0, 2.0, 20.0)), u, s500)
    np.testing.assert_allclose(xdot, np.zeros(N_STATE), atol=1e-12)
    assert alloc.rotor_rpm == pytest.approx([3188.87] * 4, abs=0.01)


def test_free_fall(s500: Vehicle) -> None:
    x = hover_state((0.0, 0.0, 100.0))
    u = np.zeros(4)
    xdot = state_derivative(x, u, s500)
    assert xdot[S.VZ] == pytest.approx(-9.81)
    # 2 s of free fall with RK4 matches 1/2 g t^2 (drag at ~20 m/s changes it by < 0.1 %)
    for _ in range(200):
        x = rk4_step(x, u, 0.01, s500)
    assert x[S.Z] == pytest.approx(100.0 - 0.5 * 9.81 * 4.0, rel=2e-3)


def test_drag_terminal_velocity(s500: Vehicle) -> None:
    """Eq. (4): falling with zero thrust, the speed tends to m g / k_z."""
    v_terminal = s500.mass_kg * 9.81 / s500.drag_lin_ns_per_m[2]
    x = hover_state()
    x[S.VZ] = -v_terminal
    assert state_derivative(x, np.zeros(4), s500)[S.VZ] == pytest.approx(0.0, abs=1e-9)
    x[S.VZ] = -0.5 * v_terminal
    assert state_derivative(x, np.zeros(4), s500)[S.VZ] == pytest.approx(-0.5 * 9.81, rel=1e-9)


def test_rotational_drag_opposes_motion(s500: Vehicle) -> None:
    for r in (-3.0, 3.0):
        x = hover_state()
        x[S.R] = r
        rdot = state_derivative(x, np.zeros(4), s500)[S.R]
        assert np.sign(rdot) == -np.sign(r)


def test_euler_kinematics_rates() -> None:
    from companion.model import euler_rates

    e = np.array([0.0, 0.0, 0.3])
    assert euler_rates(e, np.array([0.1, 0.2, 0.3])).tolist() == pytest.approx([0.1, 0.2, 0.3])


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(0.3, 1.0), min_size=4, max_size=4),
    st.floats(0.0, 40.0),
    st.floats(-2, 2),
    st.floats(-2, 2),
    st.floats(-0.3, 0.3),
)
def test_mixer_round_trip(limits: list[float], thrust: float, roll: float, pitch: float, yaw: float) -> None:
    from companion.profile import bundled_profile_path, load_profile

    v = load_profile(bundled_profile_path("s500"))
    request = np.array([thrust, roll, pitch, yaw])
    alloc = allocate(request, v, limits)
    e = np.array(limits)
    assert np.all(alloc.rotor_rpm <= e * v.max_rpm + 1e-6)
    assert np.all(alloc.rotor_rpm >= np.minimum(v.idle_rpm, e * v.max_rpm) - 1e-6)
    np.testing.assert_allclose(inputs_from_rotor_speeds(alloc.rotor_rpm, v), alloc.inputs, rtol=1e-9, atol=1e-9)
    exact = np.sqrt(np.linalg.solve(mixer_matrix(v), request).clip(0.0))
    lo, hi = np.minimum(v.idle_rpm, e * v.max_rpm), e * v.max_rpm
    # strictly inside (by more than the allocator's own saturation tolerance): exactly at idle counts as a bound
    inside = 1e-3 * v.max_rpm
    if np.all((exact > lo + inside) & (exact < hi - inside)):
        # inside the bounds the allocation is the exact inverse of eqs. (16)-(19)
        assert not alloc.limited
        np.testing.assert_allclose(alloc.rotor_rpm, exact, rtol=1e-9)
    if not alloc.limited:
        np.testing.assert_allclose(alloc.inputs, request, rtol=1e-9, atol=1e-9)


def test_saturation_keeps_roll_pitch_before_yaw(s500: Vehicle) -> None:
    limits = (0.6, 1.0, 1.0, 1.0)
    request = np.array([s500.weight_n, 0.3, 0.2, 0.25])
    alloc = allocate(request, s500, limits)
    assert alloc.saturated.any() and alloc.limited
    assert alloc.inputs[U.ROLL] == pytest.approx(0.3, abs=1e-9)
    assert alloc.inputs[U.PITCH] == pytest.approx(0.2, abs=1e-9)
    assert abs(alloc.inputs[U.YAW]) < 0.25


def test_batched_equals_looped(s500: Vehicle) -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(64, N_STATE)) * [10, 10, 10, 3, 3, 3, 0.4, 0.4, 3, 1, 1, 1]
    u = rng.uniform([0, -1, -1, -0.1], [32, 1, 1, 0.1], size=(64, 4))
    g = rng.normal(size=64) * 10
    batched = rk4_step(x, u, 0.01, s500, g)
    looped = np.stack([rk4_step(x[i], u[i], 0.01, s500, g[i]) for i in range(64)])
    assert np.array_equal(batched, looped)
    w = rng.uniform(500, 4400, size=(64, 4))
    assert np.array_equal(
        inputs_from_rotor_speeds(w, s500), np.stack([inputs_from_rotor_speeds(w[i], s500) for i in range(64)])
    )
    req = rng.uniform([0, -2, -2, -0.3], [40, 2, 2, 0.3], size=(64, 4))
    lim = rng.uniform(0.3, 1.0, size=(64, 4))
    a = allocate(req, s500, lim).rotor_rpm
    assert np.array_equal(a, np.stack([allocate(req[i], s500, lim[i]).rotor_rpm for i in range(64)]))
    seq = rng.uniform([15, -0.01, -0.01, 0], [18, 0.01, 0.01, 0], size=(8, 20, 4))
    traj = simulate(x[:8], seq, 0.02, s500)
    assert traj.shape == (8, 21, N_STATE)
    assert np.array_equal(traj[3], simulate(x[3], seq[3], 0.02, s500))


def test_motor_curve_round_trip_and_laws(s500: Vehicle) -> None:
    c = np.linspace(0, 1, 11)
    rpm = rpm_from_command(c, s500)
    assert rpm[0] == pytest.approx(s500.idle_rpm)
    assert rpm[-1] == pytest.approx(s500.max_rpm)
    np.testing.assert_allclose(command_from_rpm(rpm, s500), c, atol=1e-12)
    # thrust is linear in command with THR_MDL_FAC = 0 (as PX4 assumes)
    thrust = s500.thrust_coeff * rpm**2
    assert np.allclose(np.diff(thrust, 2), 0.0, atol=1e-9)
    cmd = np.array([4000.0, 4000.0, 2000.0, 2000.0])
    out = degraded_rpm(cmd, [0.6, 0.6, 0.6, 0.6], ["cap", "scale", "cap", "scale"], s500)
    assert out.tolist() == pytest.approx([0.6 * s500.max_rpm, 2400.0, 2000.0, 1200.0])
    # first-order lag reaches 63 % after one time constant
    w = lag_step(np.array([0.0]), np.array([1000.0]), s500.motor_time_constant_s, s500)
    assert w[0] == pytest.approx(1000 * (1 - np.exp(-1)))
