"""The fake's scalar physics step is the project's batched model, to the last bits."""

from __future__ import annotations

import numpy as np
import pytest

from companion.frames import enu_to_ned, euler_enu_to_ned, flu_to_frd, quat_from_euler
from companion.model import mixer, motor
from companion.model.dynamics import hover_state
from companion.model.integrate import rk4_step
from companion.model.mixer import gyro_speed_radps, inputs_from_rotor_speeds
from companion.profile import Vehicle
from companion.sim.controller import desaturate, normalized_allocation
from companion.sim.physics import RigidBody
from companion.sim.vehicle import Airframe, numpy_order_sum

DT_S = 0.004
# sin/cos/tan may differ from numpy's in the last bit; nothing else may
REL_TOL = 1e-12


def _random_state(rng: np.random.Generator) -> np.ndarray[tuple[int], np.dtype[np.float64]]:
    x = rng.normal(size=12) * 2.0
    x[6:8] = rng.uniform(-1.2, 1.2, size=2)  # roll, pitch away from the Euler singularity
    return x


def test_rk4_and_motors_match_the_batched_model(s500: Vehicle, x500: Vehicle) -> None:
    rng = np.random.default_rng(7)
    for vehicle in (s500, x500):
        body = RigidBody(vehicle)
        for _ in range(200):
            x = _random_state(rng)
            rpm = rng.uniform(0.0, vehicle.max_rpm, size=4)
            ext = rng.normal(size=3) if rng.random() < 0.5 else None
            u = inputs_from_rotor_speeds(rpm, vehicle)
            gyro = float(gyro_speed_radps(rpm, vehicle))
            assert body.inputs(rpm.tolist()) == tuple(u.tolist())
            assert body.gyro_radps(rpm.tolist()) == gyro
            expected = rk4_step(x, u, DT_S, vehicle, gyro, ext)
            got = body.rk4(x.tolist(), body.inputs(rpm.tolist()), DT_S, gyro, None if ext is None else ext.tolist())
            np.testing.assert_allclose(got, expected, rtol=REL_TOL, atol=1e-12)

            commands = rng.uniform(0.0, 1.0, size=4)
            limits = rng.uniform(0.2, 1.0, size=4)
            laws = np.array([("cap", "scale")[int(b)] for b in rng.integers(0, 2, size=4)])
            target = motor.degraded_rpm(motor.rpm_from_command(commands, vehicle), limits, laws, vehicle)
            got_target = body.rotor_targets(commands.tolist(), limits.tolist(), laws.tolist())
            np.testing.assert_allclose(got_target, target, rtol=1e-15)
            assert body.lag(rpm.tolist(), got_target, DT_S) == motor.lag_step(rpm, target, DT_S, vehicle).tolist()


def test_airframe_state_as_px4_sees_it_is_the_frames_conversion(s500: Vehicle) -> None:
    rng = np.random.default_rng(3)
    af = Airframe(s500, hover_state((0.0, 0.0, 5.0)), rng)
    for _ in range(200):
        af.x = rng.normal(size=12) * 4.0
        x = af.x
        euler = euler_enu_to_ned(x[6:9])
        n = af.ned_state()
        assert n.pos == tuple(enu_to_ned(x[0:3]).tolist())
        assert n.vel == tuple(enu_to_ned(x[3:6]).tolist())
        assert n.euler == pytest.approx(tuple(euler.tolist()), abs=1e-15)
        assert n.q == pytest.approx(tuple(quat_from_euler(euler).tolist()), abs=1e-15)
        assert n.rates == tuple(flu_to_frd(x[9:12]).tolist())


def test_airframe_step_follows_the_model_on_a_degraded_motor(s500: Vehicle) -> None:
    """A hover command with motor 2 capped at 0.6: rotor speeds, lag and state as the batched model steps them."""
    rng = np.random.default_rng(0)
    af = Airframe(s500, hover_state((0.0, 0.0, 10.0)), rng)
    af.set_motor(1, 0.6, "cap")
    x = af.x.copy()
    rpm = np.zeros(4)
    commands = np.array([0.55, 0.7, 0.5, 0.6])
    for _ in range(250):
        af.step(commands, True, DT_S)
        target = motor.degraded_rpm(motor.rpm_from_command(commands, s500), af.effectiveness,
                                    np.array(af.laws), s500)
        rpm = motor.lag_step(rpm, target, DT_S, s500)
        x = rk4_step(x, inputs_from_rotor_speeds(rpm, s500), DT_S, s500, float(gyro_speed_radps(rpm, s500)))
    assert af.rpm.tolist() == rpm.tolist()
    assert af.rpm[1] <= 0.6 * s500.max_rpm + 1e-9  # the cap holds
    np.testing.assert_allclose(af.x, x, rtol=1e-9, atol=1e-9)


def test_scalar_allocation_is_the_models_sequential_desaturation(s500: Vehicle) -> None:
    alloc = normalized_allocation(s500)
    columns = tuple(alloc[:, k].tolist() for k in range(4))
    rng = np.random.default_rng(11)
    saturated = 0
    for _ in range(500):
        control = np.array([rng.uniform(0.0, 1.0), *rng.uniform(-0.8, 0.8, size=3)])
        expected = mixer.desaturate(control, alloc, 0.0, 1.0)
        mix = (alloc[:, 0] * control[0] + alloc[:, 1] * control[1] + alloc[:, 2] * control[2]).tolist()
        got = desaturate(mix, columns, float(control[3]))
        assert got == expected.tolist()
        saturated += bool(np.any((expected <= 0.0) | (expected >= 1.0)))
    assert saturated > 100  # the desaturation itself was exercised


def test_numpy_order_sum_is_np_sum_to_the_last_bit() -> None:
    rng = np.random.default_rng(5)
    for n in (1, 4, 6, 7, 9):
        for _ in range(2000):
            values = (rng.uniform(0.0, 12.0, n) ** rng.uniform(0.5, 3.0, n)).tolist()
            assert numpy_order_sum(values) == float(np.sum(values))
