from __future__ import annotations

import pytest

from companion.control.yaw import (
    YawLevel,
    YawTorqueSizer,
    choose_level,
    param_changes,
    validate_param,
    zero_feedback_max_thrust_n,
)
from companion.errors import InputError
from companion.profile import Vehicle


def test_zero_feedback_capacity_matches_the_closed_form(s500: Vehicle) -> None:
    # one weak motor with thrust cap c = e^2, allocator asked for zero yaw: (1 + 3 c) x per-motor max thrust
    for e in (0.8, 0.7, 0.6, 0.5):
        expected = (1 + 3 * e * e) * s500.max_motor_thrust_n
        assert zero_feedback_max_thrust_n(s500, (1, e, 1, 1)) == pytest.approx(expected, rel=2e-3)


def test_levels_follow_the_px4_measurements(s500: Vehicle) -> None:
    assert choose_level(s500, (1, 1, 1, 1)).level is YawLevel.NONE
    assert choose_level(s500, (1, 0.7, 1, 1)).level is YawLevel.ZERO_FEEDBACK
    # S500 at 0.6: zero feedback leaves 16.6 N < 16.7 N weight, so the torque level is needed
    decision = choose_level(s500, (1, 0.6, 1, 1))
    assert decision.level is YawLevel.TORQUE
    assert decision.max_thrust_n == pytest.approx(21.76, abs=0.01)


def test_param_changes_are_validated() -> None:
    assert param_changes(YawLevel.NONE) == {}
    zf = param_changes(YawLevel.ZERO_FEEDBACK)
    assert zf["MC_YAWRATE_P"] == 0.0 and "MC_YAWRATE_FF" not in zf
    assert param_changes(YawLevel.TORQUE)["MC_YAWRATE_FF"] == 1.0
    with pytest.raises(InputError, match="MC_YAWRATE_FF"):
        validate_param("MC_YAWRATE_FF", 2.0)
    with pytest.raises(InputError):
        validate_param("MC_YAW_P", float("nan"))


def test_yaw_torque_is_sized_signed_bounded_and_rate_limited(s500: Vehicle) -> None:
    sizer = YawTorqueSizer(s500, weak_motor=2, limit_e=0.4, rate_per_s=0.6)
    first = sizer.update(0.55, 0.02)
    assert first == pytest.approx(-0.012)  # rate limit 0.6/s over 20 ms, ccw weak motor -> negative (NED)
    for _ in range(200):
        value = sizer.update(0.55, 0.02)
    assert value == pytest.approx(-(0.55 - 0.16 + 0.03))
    # never pushes the healthy pair into saturation: T + |Y| <= 0.97, and says which collective is still useful
    for _ in range(200):
        value = sizer.update(0.8, 0.02)
    assert 0.8 + abs(value) <= 0.97 + 1e-9
    assert sizer.max_collective == pytest.approx((0.97 + 0.16 - 0.03) / 2)
    cw = YawTorqueSizer(s500, weak_motor=3, limit_e=0.4)
    assert cw.update(0.55, 1.0) > 0
    with pytest.raises(InputError):
        YawTorqueSizer(s500, weak_motor=5, limit_e=0.4)
