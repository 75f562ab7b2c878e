"""What the service plans with, from a detector report: the conservative limits and when they are sharp."""

from __future__ import annotations

from companion.detect import DetectionReport
from companion.detect.detector import MotorReport
from companion.service.landing import planning_limits, sharp


def _motor(motor: int, lo: float, hi: float, evidence: tuple[str, ...]) -> MotorReport:
    return MotorReport(
        motor, "degraded", (lo + hi) / 2.0, lo, hi, (hi - lo) / 4.0, "measured", None, 0.9, 1.0, 1.1, evidence
    )


def _healthy(motor: int) -> MotorReport:
    return MotorReport(motor, "healthy", None, 0.7, 1.0, None, "lower_bound", None, 1.0, None, None, ("rpm",))


def _report(weak: MotorReport) -> DetectionReport:
    return DetectionReport(2.0, (_healthy(1), weak, _healthy(3), _healthy(4)))


def test_plans_with_the_conservative_end() -> None:
    assert planning_limits(_report(_motor(2, 0.35, 0.45, ("rpm",)))) == (1.0, 0.35, 1.0, 1.0)


def test_an_rpm_interval_is_waited_for_but_an_outputs_only_one_is_not() -> None:
    assert not sharp(_report(_motor(2, 0.35, 0.45, ("rpm",))), 0.08)
    assert sharp(_report(_motor(2, 0.39, 0.41, ("rpm", "outputs"))), 0.08)
    # an outputs-only interval's width is the outputs' own uncertainty: waiting would not narrow it
    assert sharp(_report(_motor(2, 0.28, 0.48, ("outputs",))), 0.08)
