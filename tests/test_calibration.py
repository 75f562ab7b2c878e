"""The in-flight calibration against synthetic flight: rotor speeds and commands that carry a known vehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.calibration import CalibrationConfig, Calibrator
from companion.envelope import compute_envelope
from companion.model.motor import command_from_rpm, rpm_from_command
from companion.profile import Vehicle, scaled_vehicle

RATE_HZ = 50.0
ALTITUDE_M = 20.0


def hover_rpm(true: Vehicle, motor_scales: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0), accel_mps2: float = 0.0,
              tilt_rad: float = 0.0) -> np.ndarray:
    """Rotor speeds at which ``true`` (with rotors scaled by ``motor_scales``) climbs at ``accel_mps2``, each rotor
    carrying a quarter of the lift (the centre of mass at the centre)."""
    lift = true.mass_kg * (true.gravity_mps2 + accel_mps2) / math.cos(tilt_rad)
    return np.sqrt(lift / 4.0 / (true.thrust_coeff * np.asarray(motor_scales)))


def fly(
    cal: Calibrator, true: Vehicle, seconds: float, rng: np.random.Generator, *, rpm_noise: float = 0.01,
    motor_scales: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0), accel_mps2: float = 0.0, tilt_rad: float = 0.0,
    esc: bool = True, t0_s: float = 0.0, altitude_m: float = ALTITUDE_M,
) -> float:
    """Feed ``seconds`` of steady flight at 50 Hz (ESC rpm with relative noise, commands, kinematics)."""
    n = int(seconds * RATE_HZ)
    w = hover_rpm(true, motor_scales, accel_mps2, tilt_rad)
    t = t0_s
    for k in range(n):
        t = t0_s + k / RATE_HZ
        up_speed = accel_mps2 * (t - t0_s) + rng.normal(0.0, 0.02)
        cal.on_kinematics(t, up_speed, altitude_m, tilt_rad, 0.0, True)
        noisy = w * (1.0 + rng.normal(0.0, rpm_noise, size=w.shape))
        if esc:
            cal.on_rpm(t, 0, tuple(float(x) for x in noisy))
        cal.on_commands(t, tuple(float(c) for c in command_from_rpm(w, true)))
    return t


@pytest.mark.parametrize(("mass_scale", "thrust_scale"), [(1.0, 1.0), (1.15, 1.0), (1.0, 0.85), (1.15, 0.85)])
@pytest.mark.parametrize("esc", [True, False])
def test_thrust_to_weight_within_five_percent(s500: Vehicle, mass_scale: float, thrust_scale: float, esc: bool) -> None:
    true = scaled_vehicle(s500, mass_scale, thrust_scale)
    cal = Calibrator(s500)
    fly(cal, true, 8.0, np.random.default_rng(1), esc=esc)
    est = cal.estimate(8.0)
    assert est is not None
    assert est.source == ("rpm" if esc else "outputs")
    truth = true.max_thrust_n / true.weight_n
    assert est.thrust_to_weight == pytest.approx(truth, rel=0.05)
    assert abs(est.thrust_to_weight - truth) <= 3 * est.thrust_to_weight_sigma
    assert est.disagrees(0.1) == (abs(thrust_scale / mass_scale - 1.0) > 0.12)
    assert est.hover_command == pytest.approx(float(np.mean(command_from_rpm(hover_rpm(true), true))), rel=0.02)


def test_no_estimate_before_enough_steady_flight(s500: Vehicle) -> None:
    cal = Calibrator(s500)
    rng = np.random.default_rng(2)
    t = fly(cal, s500, 2.0, rng)
    assert cal.estimate(t) is None  # 3 closed bins < min_bins
    # tilted, low (ground effect) or accelerating hard: none of it counts
    t = fly(cal, s500, 3.0, rng, tilt_rad=0.4, t0_s=t + 0.02)
    t = fly(cal, s500, 3.0, rng, altitude_m=1.0, t0_s=t + 0.02)
    t = fly(cal, s500, 3.0, rng, accel_mps2=3.0, t0_s=t + 0.02)
    assert cal.estimate(t) is None
    t = fly(cal, s500, 3.0, rng, t0_s=t + 0.02)
    est = cal.estimate(t)
    assert est is not None and est.bins >= CalibrationConfig().min_bins


def test_a_climb_is_measured_through_its_acceleration(s500: Vehicle) -> None:
    # climbing at 1 m/s^2 takes 10 % more thrust; without the acceleration it would read as a 10 % stronger vehicle
    cal = Calibrator(s500)
    fly(cal, s500, 6.0, np.random.default_rng(3), accel_mps2=1.0)
    est = cal.estimate(6.0)
    assert est is not None
    assert est.thrust_scale == pytest.approx(1.0, abs=0.02)


def test_one_weak_propeller_is_found_by_the_moment_balance(s500: Vehicle) -> None:
    scales = (1.0, 0.85, 1.0, 1.0)
    cal = Calibrator(s500)
    fly(cal, s500, 8.0, np.random.default_rng(4), motor_scales=scales, rpm_noise=0.005)
    est = cal.estimate(8.0)
    assert est is not None and est.motor_scales is not None
    expected = np.asarray(scales) / np.mean(scales)
    assert np.allclose(est.motor_scales, expected, atol=0.03)
    # folded into the speed limits: the weak rotor plans like one capped at sqrt of its share
    limits = est.planning_limits((1.0, 1.0, 1.0, 1.0))
    assert limits[1] == pytest.approx(math.sqrt(expected[1]), abs=0.02)
    assert limits[0] == 1.0


def test_planning_vehicle_is_the_conservative_end(s500: Vehicle) -> None:
    true = scaled_vehicle(s500, 1.15, 0.85)
    cal = Calibrator(s500)
    fly(cal, true, 8.0, np.random.default_rng(5), rpm_noise=0.03)
    est = cal.estimate(8.0)
    assert est is not None
    planned = est.planning_vehicle(s500, 2.0)
    planned_tw = planned.max_thrust_n / planned.weight_n
    assert planned_tw == pytest.approx(est.thrust_to_weight - 2.0 * est.thrust_to_weight_sigma, rel=1e-9)
    assert planned_tw <= true.max_thrust_n / true.weight_n
    # the envelope of the calibrated vehicle is the true one's (within the margin), not the profile's
    env_true = compute_envelope(true, (1.0, 0.6, 1.0, 1.0), "relaxed")
    env_planned = compute_envelope(planned, (1.0, 0.6, 1.0, 1.0), "relaxed")
    env_profile = compute_envelope(s500, (1.0, 0.6, 1.0, 1.0), "relaxed")
    assert env_planned.thrust_margin <= env_true.thrust_margin < env_profile.thrust_margin
    assert env_planned.thrust_margin == pytest.approx(env_true.thrust_margin, rel=0.08)


def test_after_a_fault_the_weak_motor_is_taken_at_its_limit(s500: Vehicle) -> None:
    # outputs only: PX4 commands motor 2 to full while it is capped at 0.6; its speed is the cap, not the curve's
    cal = Calibrator(s500)
    cal.set_motor_limits((1.0, 0.6, 1.0, 1.0))
    w = hover_rpm(s500)
    total = float(np.sum(w**2))
    capped = w.copy()
    capped[1] = 0.6 * s500.max_rpm
    others = math.sqrt((total - capped[1] ** 2) / 3.0)
    speeds = np.array([others, capped[1], others, others])
    commands = command_from_rpm(speeds, s500)
    commands[1] = 1.0  # saturated
    for k in range(int(6 * RATE_HZ)):
        t = k / RATE_HZ
        cal.on_kinematics(t, 0.0, ALTITUDE_M, 0.0, 0.0, True)
        cal.on_commands(t, tuple(float(c) for c in commands))
    est = cal.estimate(6.0)
    assert est is not None and est.source == "outputs"
    assert est.thrust_scale == pytest.approx(1.0, abs=0.02)


def test_reset_forgets(s500: Vehicle) -> None:
    cal = Calibrator(s500)
    t = fly(cal, s500, 6.0, np.random.default_rng(6))
    assert cal.estimate(t) is not None
    cal.reset()
    assert cal.estimate(t) is None


def test_record_form(s500: Vehicle) -> None:
    cal = Calibrator(s500)
    fly(cal, scaled_vehicle(s500, 1.15, 1.0), 6.0, np.random.default_rng(7))
    est = cal.estimate(6.0)
    assert est is not None
    d = est.to_dict()
    assert d["source"] == "rpm"
    assert d["thrust_to_weight"] == pytest.approx(est.thrust_to_weight, abs=1e-4)
    assert d["profile_thrust_to_weight"] == pytest.approx(s500.max_thrust_n / s500.weight_n, abs=1e-4)
    assert isinstance(d["motor_scales"], list) and len(d["motor_scales"]) == 4


def test_scaled_vehicle(s500: Vehicle) -> None:
    v = scaled_vehicle(s500, 1.15, 0.85)
    assert v.mass_kg == pytest.approx(1.15 * s500.mass_kg)
    assert v.thrust_coeff == pytest.approx(0.85 * s500.thrust_coeff)
    assert v.max_rpm == s500.max_rpm
    from companion.errors import ConfigError

    with pytest.raises(ConfigError, match="cannot fly"):
        scaled_vehicle(s500, 2.5, 1.0)


def test_a_vehicle_that_flies_weaker_than_planned_is_reestimated(s500: Vehicle) -> None:
    # healthy flight calibrates the profile; after the fault the vehicle lifts like one 15 % weaker (a payload
    # picked up, a prop damaged with the motor): the divergence's re-estimate plans with that, once
    from companion.service.calibrated import CalibratedVehicle
    from companion.service.config import CalibrationSettings
    from companion.service.record import FlightRecord

    clock = [0.0]
    lines: list[tuple[str, dict[str, object]]] = []

    class Record(FlightRecord):
        def write(self, kind: str, t_s: float, **fields: object) -> None:
            lines.append((kind, fields))

    cv = CalibratedVehicle(s500, CalibrationSettings(), Record(None), lambda: clock[0])
    rng = np.random.default_rng(8)
    for k in range(10):
        clock[0] = fly(cv.calibrator, s500, 1.0, rng, t0_s=float(k))
        cv.refresh()
    assert cv.calibration is not None
    planned = cv.flown.thrust_coeff
    cv.freeze((1.0, 1.0, 1.0, 1.0))
    assert not cv.reestimate()  # nothing flown since the fault yet
    weaker = scaled_vehicle(s500, thrust_scale=0.85)
    clock[0] = fly(cv.calibrator, weaker, 6.0, rng, t0_s=clock[0] + 0.02)
    assert cv.reestimate()
    assert cv.flown.thrust_coeff < 0.9 * planned
    assert [kind for kind, f in lines if kind == "event" and f.get("what") == "recalibrated"] == ["event"]
    assert not cv.reestimate()  # the same evidence again changes nothing


def test_speeds_handed_in_give_the_same_estimate_as_computed_ones(s500: Vehicle) -> None:
    """The service hands the detector's healthy speeds of each command in (computed once for both)."""
    rng = np.random.default_rng(3)
    cals = [Calibrator(s500) for _ in range(2)]
    for k in range(int(6 * RATE_HZ)):
        t = k / RATE_HZ
        commands = tuple(float(x) for x in 0.5 + 0.05 * rng.standard_normal(4))
        speeds = tuple(float(w) for w in rpm_from_command(np.array(commands), s500))
        for cal in cals:
            cal.on_kinematics(t, 0.0, ALTITUDE_M, 0.0, 0.0, True)
        cals[0].on_commands(t, commands)
        cals[1].on_commands(t, commands, speeds)
    est = [cal.estimate(6.0) for cal in cals]
    assert est[0] is not None and est[1] is not None
    assert est[1].thrust_scale == pytest.approx(est[0].thrust_scale, rel=1e-12)
