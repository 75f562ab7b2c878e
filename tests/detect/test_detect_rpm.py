"""rpm evidence, ESC health, debounce and stale data, on closed-loop synthetic flights and hand-built streams."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.detect.config import DetectorConfig
from companion.detect.detector import MotorDetector
from companion.detect.replay import ReplayResult, replay, samples_from_records
from companion.detect.samples import ActuatorSample, EscInfoSample, EscSample, Sample
from companion.detect.synth import SimulatedFlight, TelemetrySpec, observe, telemetry_records
from companion.model.motor import DegradationLaw, lag_step, rpm_from_command
from companion.profile import Vehicle

ESC_50HZ = TelemetrySpec(esc_hz=50.0, rpm_glitch_prob=0.002)
ESC_10HZ = TelemetrySpec(esc_hz=10.0, rpm_glitch_prob=0.002)


def run(vehicle: Vehicle, flight: SimulatedFlight, telemetry: TelemetrySpec, seed: int = 1) -> ReplayResult:
    return replay(observe(flight, vehicle, telemetry, np.random.default_rng(seed)), vehicle, every_s=0.1)


def only_motor_flagged(result: ReplayResult, motor: int) -> bool:
    return all(set(r.degraded_motors) <= {motor} for r in result.timeline)


def stream(
    vehicle: Vehicle,
    command: Callable[[float], float],
    limit: Callable[[float], float],
    law: DegradationLaw,
    duration_s: float,
    rng: np.random.Generator,
    esc_hz: float = 50.0,
    noise: float = 0.02,
) -> list[Sample]:
    """All motors follow ``command(t)`` (open loop), motor 1 degraded to ``limit(t)`` with ``law``.

    Exact lag at 1 kHz, outputs at 50 Hz, ESC at ``esc_hz`` with ``noise``.
    """
    dt = 0.001
    w = np.zeros(4)
    out: list[Sample] = []
    esc_every = round(1.0 / (esc_hz * dt))
    for k in range(round(duration_s / dt)):
        t = k * dt
        c = np.full(4, command(t))
        target = rpm_from_command(c, vehicle)
        target[0] = limit(t) * target[0] if law == "scale" else min(target[0], limit(t) * vehicle.max_rpm)
        w = lag_step(w, target, dt, vehicle)
        if k % 20 == 0:
            out.append(ActuatorSample(t, tuple(float(x) for x in c), (True,) * 4))
        if k % esc_every == 7:
            rpm = w * (1.0 + noise * rng.standard_normal(4))
            out.append(EscSample(t, 0, tuple(float(x) for x in rpm), (math.nan,) * 4, (math.nan,) * 4))
    return out


def feed(det: MotorDetector, samples: list[Sample], until_s: float = math.inf) -> None:
    for s in samples:
        if s.t_s <= until_s:
            det.update(s)


# ---- closed-loop flights ----------------------------------------------------------------------------------


def test_cap_0_6_at_50_hz_is_detected_within_0_3_s_and_measured(
    s500: Vehicle, flights: dict[str, SimulatedFlight]
) -> None:
    result = run(s500, flights["cap_0.6"], ESC_50HZ)
    m = result.final.motors[1]
    assert m.kind == "degraded" and m.bound_kind == "measured" and m.law == "cap"
    assert m.e_estimate == pytest.approx(0.6, abs=0.02)
    assert m.e_lower_bound <= 0.6 <= m.e_upper_bound and m.sigma is not None and m.sigma < 0.02
    assert m.detected_s is not None and 0.0 < m.detected_s - 12.0 <= 0.3
    assert m.onset_s is not None and 11.98 <= m.onset_s <= m.detected_s
    assert m.confidence > 0.9 and "rpm" in m.evidence
    assert result.final.degraded_motors == (2,) and result.final.any_fault
    assert result.final.motor_limits_estimate == pytest.approx((1.0, 0.6, 1.0, 1.0), abs=0.02)
    assert only_motor_flagged(result, 2)
    assert all(r.motors[1].kind == "healthy" for r in result.timeline if 3.0 < r.t_s < 12.0)


def test_scale_0_8_at_50_hz_is_measured_as_a_scale(s500: Vehicle, flights: dict[str, SimulatedFlight]) -> None:
    result = run(s500, flights["scale_0.8"], ESC_50HZ)
    m = result.final.motors[2]
    assert m.kind == "degraded" and m.bound_kind == "measured" and m.law == "scale"
    assert m.e_estimate == pytest.approx(0.8, abs=0.05)
    assert m.detected_s is not None and m.detected_s - 12.3 <= 0.3
    assert only_motor_flagged(result, 3)


@pytest.mark.parametrize(("case", "motor", "onset", "e"), [("cap_0.6", 2, 12.0, 0.6), ("cap_0.4", 1, 12.6, 0.4)])
def test_10_hz_esc_detects_within_0_5_s(
    s500: Vehicle, flights: dict[str, SimulatedFlight], case: str, motor: int, onset: float, e: float
) -> None:
    result = run(s500, flights[case], ESC_10HZ)
    m = result.final.motors[motor - 1]
    assert m.kind == "degraded" and m.e_estimate == pytest.approx(e, abs=0.05)
    assert m.detected_s is not None and m.detected_s - onset <= 0.5
    assert only_motor_flagged(result, motor)


def test_capped_motor_below_its_cap_is_only_a_lower_bound(s500: Vehicle, flights: dict[str, SimulatedFlight]) -> None:
    # cap 0.9 from 8 s, level hover at ~0.73 of max speed: nothing can show, nothing may be made up
    result = run(s500, flights["cap_0.9_hover"], ESC_50HZ)
    m = result.final.motors[0]
    assert m.kind == "healthy" and m.bound_kind == "lower_bound"
    assert m.e_estimate is None and m.law is None and m.sigma is None
    speeds = flights["cap_0.9_hover"].rotor_rpm[-625:, 0] / s500.max_rpm  # the evidence memory, 2.5 s
    assert float(np.median(speeds)) - 0.04 <= m.e_lower_bound <= float(speeds.max()) + 0.02 < 0.9
    assert m.e_upper_bound == 1.0 and m.limit_estimate == 1.0
    assert not any(r.any_fault for r in result.timeline)


def test_healthy_aggressive_flight_with_glitches_raises_nothing(
    s500: Vehicle, flights: dict[str, SimulatedFlight]
) -> None:
    for tel in (ESC_50HZ, ESC_10HZ, TelemetrySpec(esc_hz=50.0, rpm_glitch_prob=0.02)):
        result = run(s500, flights["healthy"], tel, seed=3)
        assert not any(r.any_fault for r in result.timeline)
        assert all(m.kind == "healthy" for m in result.final.motors)


def test_one_sample_dips_in_flight_never_trip(s500: Vehicle, flights: dict[str, SimulatedFlight]) -> None:
    records = telemetry_records(flights["healthy"], s500, TelemetrySpec(esc_hz=50.0), np.random.default_rng(4))
    next_dip = 3.0
    dips = 0
    for rec in records:
        if rec["type"] == "esc_status" and float(rec["t_s"]) >= next_dip:  # type: ignore[arg-type]
            rec["rpm"] = [0, 0, 0, 0]  # every motor reads zero for one sample, every 0.5 s
            next_dip += 0.5
            dips += 1
    result = replay(samples_from_records(records, s500), s500, every_s=0.1)
    assert dips > 30
    assert not any(r.any_fault for r in result.timeline)


# ---- hand-built streams -------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(st.floats(1.0, 2.8), st.floats(0.0, 0.95), st.integers(0, 3), st.floats(0.3, 0.9), st.sampled_from([10.0, 50.0]))
def test_a_one_sample_dip_never_trips(
    s500: Vehicle, dip_t: float, depth: float, motor: int, command: float, esc_hz: float
) -> None:
    rng = np.random.default_rng(0)
    samples = stream(s500, lambda t: command, lambda t: 1.0, "cap", 3.0, rng, esc_hz=esc_hz)
    hit = next(k for k, s in enumerate(samples) if isinstance(s, EscSample) and s.t_s >= dip_t)
    s = samples[hit]
    assert isinstance(s, EscSample)
    rpm = list(s.rpm)
    rpm[motor] *= depth
    samples[hit] = EscSample(s.t_s, 0, tuple(rpm), s.current_a, s.voltage_v)
    det = MotorDetector(s500)
    for sample in samples:
        det.update(sample)
        assert not det.report(sample.t_s).any_fault


def test_a_sustained_dip_does_trip(s500: Vehicle) -> None:
    """The counterpart of the one-sample test: five samples at half speed are a fault."""
    samples = stream(
        s500, lambda t: 0.6, lambda t: 0.5 if 2.0 <= t < 2.1 else 1.0, "scale", 3.0, np.random.default_rng(0)
    )
    det = MotorDetector(s500)
    feed(det, samples)
    m = det.report(3.0).motors[0]
    assert m.detected_s is not None and 2.0 < m.detected_s < 2.15


def test_cap_observability_latch_and_recovery(s500: Vehicle) -> None:
    # motor 1 capped at 0.6 from 1 s; commanded 0.27 (speed 0.55, below the cap) until 3 s, then 0.8 (speed
    # 0.9, above it) until 5 s, then 0.27 again; the cap is removed at 7 s and the motor asked for 0.8 from 8 s.
    def command(t: float) -> float:
        return 0.8 if 3.0 <= t < 5.0 or t >= 8.0 else 0.27

    def limit(t: float) -> float:
        return 0.6 if 1.0 <= t < 7.0 else 1.0

    low_speed = float(rpm_from_command(0.27, s500)) / s500.max_rpm
    assert low_speed < 0.6
    samples = stream(s500, command, limit, "cap", 10.0, np.random.default_rng(1))
    det = MotorDetector(s500)

    feed(det, samples, 2.9)  # capped, but never asked for more than the cap: a lower bound near 0.55
    m = det.report(2.9).motors[0]
    assert m.kind == "healthy" and m.bound_kind == "lower_bound" and m.e_estimate is None
    assert low_speed - 0.03 <= m.e_lower_bound <= 0.6

    feed_range(det, samples, 2.9, 4.9)  # asked for 0.9: measured
    m = det.report(4.9).motors[0]
    assert m.kind == "degraded" and m.bound_kind == "measured" and m.law == "cap"
    assert m.e_estimate == pytest.approx(0.6, abs=0.01)
    assert m.detected_s is not None and 3.0 < m.detected_s < 3.15

    feed_range(det, samples, 4.9, 7.9)  # below the cap again (and, from 7 s, healthy but not asked): latched
    m = det.report(7.9).motors[0]
    assert m.kind == "degraded" and m.e_estimate == pytest.approx(0.6, abs=0.01)

    feed_range(det, samples, 7.9, 10.0)  # reaches 0.9 again: the latched cap is refuted
    m = det.report(10.0).motors[0]
    assert m.kind == "healthy" and m.detected_s is None and m.e_lower_bound > 0.85


def feed_range(det: MotorDetector, samples: list[Sample], after_s: float, until_s: float) -> None:
    for s in samples:
        if after_s < s.t_s <= until_s:
            det.update(s)


def test_a_stopped_motor_is_failed(s500: Vehicle) -> None:
    samples = stream(s500, lambda t: 0.5, lambda t: 0.0 if t >= 1.5 else 1.0, "scale", 2.5, np.random.default_rng(2))
    det = MotorDetector(s500)
    feed(det, samples)
    m = det.report(2.5).motors[0]
    assert m.kind == "failed" and m.e_estimate is not None and m.e_estimate < 0.05
    # no hypothesis explains the spin-down itself, so it trips once the rotor is nearly stopped (~4 lags)
    assert m.detected_s is not None and m.detected_s - 1.5 < 0.25


def test_stale_esc_is_unknown_never_healthy_and_a_fault_is_kept(
    s500: Vehicle, flights: dict[str, SimulatedFlight]
) -> None:
    for case, faulty in (("healthy", None), ("cap_0.6", 2)):
        records = telemetry_records(flights[case], s500, ESC_50HZ, np.random.default_rng(5))
        cut = [r for r in records if not (r["type"] == "esc_status" and float(r["t_s"]) > 15.0)]  # type: ignore[arg-type]
        det = MotorDetector(s500)
        for s in samples_from_records(cut, s500).samples:
            if s.t_s <= 15.2:
                det.update(s)
        fresh, stale = det.report(15.2), det.report(15.31)
        assert all(m.kind in ("healthy", "degraded") for m in fresh.motors)
        for m in stale.motors:
            assert "stale" in m.evidence
            if m.motor == faulty:
                assert m.kind == "degraded" and m.e_estimate == pytest.approx(0.6, abs=0.02)
                assert m.confidence == pytest.approx(0.5 * fresh.motors[m.motor - 1].confidence)
            else:
                assert m.kind == "unknown" and m.confidence == 0.0


def test_a_motor_whose_esc_never_reports_goes_stale(s500: Vehicle) -> None:
    samples = stream(s500, lambda t: 0.5, lambda t: 1.0, "cap", 2.0, np.random.default_rng(3))
    det = MotorDetector(s500)
    for s in samples:
        if isinstance(s, EscSample):  # ESC 3 sends null rpm, always
            det.update(EscSample(s.t_s, 0, (s.rpm[0], s.rpm[1], math.nan, s.rpm[3]), s.current_a, s.voltage_v))
        else:
            det.update(s)
    kinds = [m.kind for m in det.report(2.0).motors]
    assert kinds == ["healthy", "healthy", "unknown", "healthy"]


def info(t: float, flags: tuple[int, ...] = (0, 0, 0, 0), online: tuple[bool, ...] = (True,) * 4) -> EscInfoSample:
    return EscInfoSample(t, 0, 4, online, flags, (0,) * 4, (30.0,) * 4)


def test_esc_info_failure_flags_are_debounced_and_cleared(s500: Vehicle) -> None:
    det = MotorDetector(s500)
    samples = stream(s500, lambda t: 0.5, lambda t: 1.0, "cap", 3.0, np.random.default_rng(4))
    reports = [(1.0, (0, 0, 32, 0)), (1.1, (0, 0, 0, 0)), (1.2, (0, 0, 1, 0)), (1.3, (0, 0, 1, 0))]
    reports += [(1.4 + 0.1 * k, (0, 0, 0, 0)) for k in range(4)]
    kinds = {}
    last = 0.0
    for t, flags in reports:
        feed_range(det, samples, last, t)
        det.update_esc_info(info(t, flags))
        kinds[t] = det.report(t).motors[2]
        last = t
    assert kinds[1.0].kind == kinds[1.1].kind == "healthy"  # one report of MOTOR_STUCK: not yet
    m = kinds[1.3]  # two OVER_CURRENT in a row: failed
    assert m.kind == "failed" and "esc_info" in m.evidence and m.confidence == pytest.approx(0.9)
    assert m.onset_s == 1.2 and m.detected_s == 1.3
    assert kinds[1.4 + 0.1].kind == "failed"  # two clean reports are not enough
    assert kinds[1.4 + 0.2].kind == "healthy"  # the third clears it


def test_esc_info_offline_is_failed_and_masked_flags_are_ignored(s500: Vehicle) -> None:
    det = MotorDetector(s500, DetectorConfig(esc_failure_mask=0xFFFF & ~4))  # over-temperature not a failure
    for k in range(3):
        det.update_esc_info(info(0.1 * k, flags=(4, 0, 0, 0), online=(True, True, True, k == 0)))
    kinds = [m.kind for m in det.report(0.3).motors]
    assert kinds == ["unknown", "unknown", "unknown", "failed"]


def test_more_than_four_escs_are_accepted(s500: Vehicle) -> None:
    det = MotorDetector(s500)
    det.update_esc(EscSample(1.0, 4, (1000.0, 1000.0, 1000.0, 1000.0), (math.nan,) * 4, (math.nan,) * 4))
    det.update_esc_info(EscInfoSample(1.0, 4, 6, (False, False, None, None), (1, 1, 0, 0), (0,) * 4, (0.0,) * 4))
    det.update_esc_info(EscInfoSample(1.1, 4, 6, (False, False, None, None), (1, 1, 0, 0), (0,) * 4, (0.0,) * 4))
    assert det.report(1.1).degraded_motors == ()  # ESCs 5 and 6 drive no motor of a quad


@pytest.mark.parametrize(("law", "e"), [("cap", 0.4), ("cap", 0.6), ("scale", 0.5)])
def test_the_interval_holds_the_truth_from_the_trip_on(s500: Vehicle, law: DegradationLaw, e: float) -> None:
    """A sudden fault at hover: the rotor spins down over a few motor lags, and the first plan is made with the
    interval reported then, so it must already hold the true limit (not the speed the rotor had reached)."""
    samples = stream(s500, lambda t: 0.55, lambda t: e if t >= 2.0 else 1.0, law, 3.0, np.random.default_rng(5))
    det = MotorDetector(s500)
    reports = []
    for s in samples:
        det.update(s)
        if isinstance(s, EscSample) and s.t_s >= 2.0:
            reports.append(det.report(s.t_s).motors[0])
    tripped = [m for m in reports if m.kind == "degraded"]
    assert tripped and tripped[0].detected_s is not None and tripped[0].detected_s - 2.0 < 0.15
    # the conservative end (what the service plans with) never promises more than the motor has; the other end
    # is within the grid's resolution (at one operating point a cap and a scale fit alike: the interval holds both)
    assert all(m.e_lower_bound <= e <= m.e_upper_bound + 0.02 for m in tripped)
