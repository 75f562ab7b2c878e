"""The plan is physically consistent: it is what eqs. (1)-(4) fly with its own attitudes and thrust."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from companion.model import euler_rates, thrust_direction, translational_acceleration
from companion.planner import PlanRequest, plan_landing
from companion.planner.trajectory import body_rates_between, euler_from_thrust_direction
from companion.planner.zoh import decay_rates, rollout, terminal_map
from companion.profile import Vehicle

HEADLINE = PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0), seed=1)


def test_zoh_rollout_is_the_rk4_solution_of_the_model(s500: Vehicle, x500: Vehicle) -> None:
    rng = np.random.default_rng(0)
    for vehicle in (s500, x500):
        euler = rng.uniform(-0.5, 0.5, size=(30, 3))
        thrust = rng.uniform(5.0, 30.0, size=30)
        p0, v0 = np.array([1.0, 2.0, 3.0]), np.array([4.0, -2.0, 1.0])
        accel = translational_acceleration(np.zeros((30, 3)), euler, thrust, vehicle)
        pos, vel = rollout(p0, v0, accel, np.asarray(0.1), decay_rates(vehicle))
        p, v, h = p0.copy(), v0.copy(), 0.01
        for k in range(30):
            for _ in range(10):
                a1 = translational_acceleration(v, euler[k], thrust[k], vehicle)
                a2 = translational_acceleration(v + 0.5 * h * a1, euler[k], thrust[k], vehicle)
                a3 = translational_acceleration(v + 0.5 * h * a2, euler[k], thrust[k], vehicle)
                a4 = translational_acceleration(v + h * a3, euler[k], thrust[k], vehicle)
                p = p + h * v + h * h / 6.0 * (a1 + a2 + a3)
                v = v + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        np.testing.assert_allclose(pos[-1], p, atol=1e-9)
        np.testing.assert_allclose(vel[-1], v, atol=1e-9)
        pf, vf, wp, wv = terminal_map(p0, v0, np.asarray(0.1), 30, decay_rates(vehicle))
        np.testing.assert_allclose(pf + np.sum(wp * accel, axis=0), pos[-1], atol=1e-9)
        np.testing.assert_allclose(vf + np.sum(wv * accel, axis=0), vel[-1], atol=1e-12)


@pytest.mark.parametrize(
    "request_",
    [
        HEADLINE,
        PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0), motor_limits=(1.0, 0.6, 1.0, 1.0)),
        PlanRequest(start_m=(-40.0, 30.0, 15.0), target_m=(5.0, 5.0, 2.0), yaw_mode="held", cost="min-distance"),
        PlanRequest(start_m=(10.0, 10.0, 6.0), target_m=(0.0, 0.0, 0.0), strategy="stepwise", algorithm="mpso"),
    ],
)
def test_resimulating_the_plan_reproduces_its_positions(
    s500: Vehicle, request_: PlanRequest, rk4_positions: Callable[..., np.ndarray]
) -> None:
    plan = plan_landing(s500, request_)
    positions = rk4_positions(plan, s500)
    travelled = float(np.sum(np.linalg.norm(np.diff(plan.trajectory.position_m, axis=0), axis=1)))
    error = float(np.max(np.linalg.norm(positions - plan.trajectory.position_m, axis=1)))
    assert error <= 0.01 * travelled
    assert error < 1e-6  # in fact exact: the plan is the closed-form solution of the same held inputs


def test_euler_angles_point_the_thrust_and_body_rates_invert_eqs_20_22() -> None:
    rng = np.random.default_rng(1)
    direction = rng.normal(size=(50, 3))
    direction[:, 2] = np.abs(direction[:, 2]) + 1.0
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    yaw = rng.uniform(-3.0, 3.0, size=50)
    euler = euler_from_thrust_direction(direction, yaw)
    np.testing.assert_allclose(thrust_direction(euler), direction, atol=1e-12)
    e0, e1 = euler[:-1], euler[1:]
    rates = body_rates_between(e0.copy(), e1, 0.05)
    d = e1 - e0
    d[:, 2] = (d[:, 2] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(euler_rates(e0 + 0.5 * d, rates), d / 0.05, atol=1e-9)


def test_sample_period_and_equal_lengths(s500: Vehicle) -> None:
    tr = plan_landing(s500, HEADLINE).trajectory
    np.testing.assert_allclose(np.diff(tr.t_s), 0.05, atol=1e-12)
    n = tr.n_samples
    for arr in (tr.position_m, tr.velocity_mps, tr.euler_rad, tr.body_rates_radps, tr.rotor_rpm):
        assert arr.shape[0] == n
    assert tr.thrust_n.shape == (n,)
    assert not tr.position_m.flags.writeable


def test_spin_rates_follow_the_rotational_model(s500: Vehicle) -> None:
    from companion.model import angular_acceleration
    from companion.planner.trajectory import spin_rates

    moments = np.random.default_rng(3).uniform(-0.3, 0.3, size=40)
    got = spin_rates(moments, 1.5, 0.05, s500)
    r, expected = 1.5, []
    for m in moments:
        expected.append(r)
        r += 0.05 * float(angular_acceleration(np.array([0.0, 0.0, r]), np.array([0.0, 0.0, m]), s500)[2])
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("yaw_mode", ["relaxed", "held"])
@pytest.mark.parametrize("start_yaw_rad", [0.0, 1.2, -2.9])
def test_a_plan_starts_at_the_start_yaw_with_its_thrust_pointed_as_planned(
    s500: Vehicle, yaw_mode: str, start_yaw_rad: float
) -> None:
    # a moving start: the first sample is tilted, so its yaw is not simply the spin angle about the thrust axis
    request = dataclasses.replace(
        HEADLINE, start_velocity_mps=(3.0, -2.0, 0.0), start_yaw_rad=start_yaw_rad, yaw_mode=yaw_mode
    )
    tr = plan_landing(s500, request).trajectory
    assert np.max(tr.tilt_rad[:2]) > 0.05
    assert abs((tr.euler_rad[0, 2] - start_yaw_rad + np.pi) % (2 * np.pi) - np.pi) < 1e-9
    # the positions come from these attitudes (eqs. 1-4): they still land on the target
    np.testing.assert_allclose(tr.position_m[-1], request.target_m, atol=0.05)
