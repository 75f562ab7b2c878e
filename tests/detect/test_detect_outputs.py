"""Outputs-only evidence (no ESC telemetry, as on PX4 SIH): the thrust balance of diagonal partners."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.detect.config import DetectorConfig
from companion.detect.detector import MotorDetector
from companion.detect.outputs import diagonal_pairs, pair_bounds
from companion.detect.replay import ReplayResult, replay
from companion.detect.samples import ActuatorSample, EscSample
from companion.detect.synth import SimulatedFlight, TelemetrySpec, observe
from companion.model.motor import command_from_rpm, rpm_from_command
from companion.profile import Vehicle

OUTPUTS_ONLY = TelemetrySpec(esc_hz=None, esc_info_hz=None)
FAULTS = {"cap_0.6": (2, 0.6, 12.0), "cap_0.5": (4, 0.5, 12.1), "cap_0.4": (1, 0.4, 12.6)}
PARTNER = {1: 2, 2: 1, 3: 4, 4: 3}


def run(vehicle: Vehicle, flight: SimulatedFlight, seed: int = 1) -> ReplayResult:
    return replay(observe(flight, vehicle, OUTPUTS_ONLY, np.random.default_rng(seed)), vehicle, every_s=0.1)


def test_diagonal_partners_and_the_manoeuvre_bound(s500: Vehicle, x500: Vehicle) -> None:
    assert diagonal_pairs(s500) == [(0, 1), (2, 3)]
    assert diagonal_pairs(x500) == [(0, 1), (2, 3)]
    # S500: B = 2 * (sqrt(2) * 3.84 rad/s) * 0.0217 kg m^2 / (0.243 m * 7.82 N) = 0.124 s;
    # G per rad/s of net rotor speed = 2 * 0.61 rad * 6.8e-4 kg m^2 / (0.243 m * 7.82 N) = 4.4e-4 s
    bound, gyro = pair_bounds(s500, DetectorConfig(), 0)
    assert bound == pytest.approx(0.124, abs=0.001)
    assert gyro == pytest.approx(4.37e-4, rel=0.01)
    assert pair_bounds(s500, DetectorConfig(), 2) == pytest.approx((bound, gyro))


@pytest.mark.parametrize(("case", "partner_px4_sih"), [("cap_0.6", 0.36), ("cap_0.5", 0.27), ("cap_0.4", 0.16)])
def test_the_generator_reproduces_px4_sih(
    s500: Vehicle, flights: dict[str, SimulatedFlight], case: str, partner_px4_sih: float
) -> None:
    """The weak motor saturates and its partner drops as measured on PX4 v1.16 SIH (docs/px4.md)."""
    motor, e, onset = FAULTS[case]
    f = flights[case]
    hover = flights["healthy_hover"]
    late = f.t_s > onset + 2.0
    partner = float(np.median(f.commands[late, PARTNER[motor] - 1]))
    assert float(np.median(f.commands[late, motor - 1])) == pytest.approx(1.0, abs=0.01)
    assert partner == pytest.approx(float(command_from_rpm(e * s500.max_rpm, s500)), abs=0.03)  # f_weak = f_partner
    assert partner == pytest.approx(partner_px4_sih, abs=0.06)  # SIH's own curve and idle differ a little
    assert float(np.median(hover.commands[-500:])) == pytest.approx(0.5, abs=0.03)  # PX4 SIH hovers at ~0.48


@pytest.mark.parametrize("case", sorted(FAULTS))
def test_outputs_only_detects_the_weak_motor_within_1_s(
    s500: Vehicle, flights: dict[str, SimulatedFlight], case: str
) -> None:
    motor, e, onset = FAULTS[case]
    result = run(s500, flights[case])
    m = result.final.motors[motor - 1]
    assert m.kind == "degraded" and m.evidence == ("outputs",)
    assert m.detected_s is not None and 0.0 < m.detected_s - onset <= 1.0
    assert m.onset_s is not None and abs(m.onset_s - onset) < 0.3
    assert m.e_lower_bound - 0.01 <= e <= m.e_upper_bound + 0.01
    if m.e_estimate is not None:  # saturated: a measurement, from the partner's command
        assert m.bound_kind == "measured" and m.e_estimate == pytest.approx(e, abs=0.06)
    assert m.confidence <= 0.6  # lower than rpm evidence, by design
    assert all(set(r.degraded_motors) <= {motor} for r in result.timeline)


def test_outputs_only_scale_0_8_is_a_bracket(s500: Vehicle, flights: dict[str, SimulatedFlight]) -> None:
    result = run(s500, flights["scale_0.8"])
    m = result.final.motors[2]
    assert m.kind == "degraded" and m.bound_kind == "lower_bound" and m.e_estimate is None
    assert m.detected_s is not None and m.detected_s - 12.3 <= 1.5
    assert m.e_lower_bound <= 0.8 <= m.e_upper_bound + 0.02  # the scale law sits at the top of the bracket
    assert m.limit_estimate == m.e_lower_bound


def test_outputs_only_healthy_aggressive_flight(s500: Vehicle, flights: dict[str, SimulatedFlight]) -> None:
    for seed in (1, 2):
        result = run(s500, flights["healthy"], seed)
        assert not any(r.any_fault for r in result.timeline)
        assert all(
            m.kind == "healthy" and m.evidence == ("outputs",) and m.confidence < 0.5 for m in result.final.motors
        )


def steady(det: MotorDetector, commands: tuple[float, float, float, float], t0: float, t1: float) -> None:
    for k in range(round((t1 - t0) * 50)):
        det.update_actuators(ActuatorSample(t0 + k * 0.02, commands, (True,) * 4))


def test_thrust_balance_gives_e_from_the_partner_command(s500: Vehicle) -> None:
    e = 0.5
    c_p = float(command_from_rpm(e * s500.max_rpm, s500))  # the partner matches the weak motor's thrust
    det = MotorDetector(s500)
    steady(det, (0.5, 0.5, 0.5, 0.5), 0.0, 5.0)
    steady(det, (1.0, c_p, 0.4, 0.4), 5.0, 9.0)
    m = det.report(9.0).motors[0]
    assert m.kind == "degraded" and m.bound_kind == "measured"
    assert m.e_estimate == pytest.approx(e, abs=0.005)
    assert m.detected_s is not None and m.detected_s - 5.0 < 0.4  # threshold B + G ~ 0.2 / difference 0.77
    # not saturated: the cap reading is the lower end, the scale reading the upper end, each widened by the
    # balance's own uncertainty (2 sigma), as a measured value is
    det = MotorDetector(s500)
    steady(det, (0.5, 0.5, 0.5, 0.5), 0.0, 5.0)
    steady(det, (0.8, c_p, 0.5, 0.5), 5.0, 9.0)
    m = det.report(9.0).motors[0]
    assert m.bound_kind == "lower_bound" and m.e_estimate is None
    widen = 2.0 * DetectorConfig().outputs_sigma
    assert m.e_lower_bound == pytest.approx(e - widen, abs=0.005)
    upper = e * s500.max_rpm / float(rpm_from_command(0.8, s500))
    assert m.e_upper_bound == pytest.approx(upper + widen, abs=0.005)


def test_a_learned_trim_is_taken_out_of_the_balance(s500: Vehicle) -> None:
    """A centre of gravity off the middle: motor 1 needs 0.05 more than motor 2 in healthy hover."""
    c_p = 0.25
    det = MotorDetector(s500)
    steady(det, (0.525, 0.475, 0.5, 0.5), 0.0, 20.0)
    steady(det, (1.0, c_p, 0.4, 0.4), 20.0, 24.0)
    m = det.report(24.0).motors[0]
    span = s500.max_rpm**2 - s500.idle_rpm**2
    expected = math.sqrt(float(rpm_from_command(c_p, s500)) ** 2 + span * 0.05) / s500.max_rpm
    assert m.kind == "degraded" and m.e_estimate == pytest.approx(expected, abs=0.005)
    assert expected - float(rpm_from_command(c_p, s500)) / s500.max_rpm > 0.03  # the correction matters


def test_fresh_rpm_that_fits_outranks_the_outputs(s500: Vehicle) -> None:
    """PX4 commands motor 1 far above its partner, yet its ESC shows exactly the commanded speed."""
    det = MotorDetector(s500)
    commands = (0.5, 0.5, 0.5, 0.5)
    for k in range(450):
        t = k * 0.02
        if t >= 5.0:
            commands = (1.0, 0.25, 0.4, 0.4)
        det.update_actuators(ActuatorSample(t, commands, (True,) * 4))
        rpm = tuple(float(r) for r in rpm_from_command(np.array(commands), s500))
        det.update_esc(EscSample(t + 0.01, 0, rpm, (math.nan,) * 4, (math.nan,) * 4))
    m = det.report(9.0).motors[0]
    assert m.kind == "healthy" and m.evidence == ("rpm",)  # the outputs' verdict is not used...
    assert det.report(9.0).motors[1].kind == "healthy"
    blind = MotorDetector(s500, DetectorConfig(use_rpm=False))  # ...but it is there without rpm
    for k in range(450):
        t = k * 0.02
        blind.update_actuators(ActuatorSample(t, (0.5,) * 4 if t < 5.0 else (1.0, 0.25, 0.4, 0.4), (True,) * 4))
    assert blind.report(9.0).motors[0].kind == "degraded"


def test_no_second_pair_while_a_weak_motor_is_saturated(s500: Vehicle) -> None:
    det = MotorDetector(s500)
    steady(det, (0.5, 0.5, 0.5, 0.5), 0.0, 5.0)
    steady(det, (1.0, 0.3, 0.4, 0.4), 5.0, 8.0)  # motor 1 saturated: detected
    steady(det, (1.0, 0.3, 0.7, 0.3), 8.0, 11.0)  # then pair 3/4 splits too
    assert det.report(11.0).degraded_motors == (1,)
