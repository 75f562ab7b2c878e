from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.envelope import compute_envelope, steady_spin_rate_radps
from companion.errors import InputError
from companion.profile import Vehicle, bundled_profile_path, load_profile


def test_healthy_max_thrust_is_32n(s500: Vehicle) -> None:
    for mode in ("held", "relaxed"):
        env = compute_envelope(s500, (1, 1, 1, 1), mode)
        assert env.max_thrust_n == pytest.approx(32.0, abs=1e-3)
        assert env.can_hover
        assert env.max_vertical_decel_mps2 == pytest.approx((32.0 - 1.7 * 9.81) / 1.7, abs=1e-3)


def test_paper_26_2n_is_one_motor_at_0_8_yaw_relaxed(s500: Vehicle) -> None:
    assert compute_envelope(s500, (1, 0.8, 1, 1), "relaxed").max_thrust_n == pytest.approx(26.2, abs=0.05)
    # the other readings do not give 26.2 N
    assert compute_envelope(s500, (1, 0.8, 1, 1), "held").max_thrust_n == pytest.approx(20.48, abs=1e-3)
    assert compute_envelope(s500, (0.8,) * 4, "relaxed").max_thrust_n == pytest.approx(20.48, abs=1e-3)


def test_paper_19_2n_is_a_40_percent_thrust_loss(s500: Vehicle) -> None:
    e = math.sqrt(0.6)  # 40 % of thrust = speed fraction 0.775
    assert compute_envelope(s500, (e, 1, 1, 1), "held").max_thrust_n == pytest.approx(19.2, abs=1e-3)
    assert compute_envelope(s500, (e,) * 4, "relaxed").max_thrust_n == pytest.approx(19.2, abs=1e-3)
    # one motor at 0.6 of its speed is 21.76 N relaxed, 11.52 N held
    assert compute_envelope(s500, (1, 0.6, 1, 1), "relaxed").max_thrust_n == pytest.approx(21.76, abs=1e-3)
    assert compute_envelope(s500, (1, 0.6, 1, 1), "held").max_thrust_n == pytest.approx(11.52, abs=1e-3)


def test_weak_motor_cannot_hover_with_yaw_held_but_can_relaxed(s500: Vehicle) -> None:
    held = compute_envelope(s500, (1, 0.6, 1, 1), "held")
    relaxed = compute_envelope(s500, (1, 0.6, 1, 1), "relaxed")
    assert not held.can_hover
    assert held.max_tilt_rad == 0.0
    assert relaxed.can_hover
    assert relaxed.max_tilt_rad == pytest.approx(math.acos(s500.weight_n / 21.76), abs=1e-6) or (
        relaxed.max_tilt_rad == s500.limits.max_tilt_rad
    )
    # a yaw moment is needed to hover, and the vehicle settles at a spin like PX4 SIH's (~120-150 deg/s)
    spin = math.degrees(steady_spin_rate_radps(s500, relaxed.hover_yaw_moment_nm))
    assert 100 < abs(spin) < 200


def test_all_motors_weak_cannot_hover(s500: Vehicle) -> None:
    env = compute_envelope(s500, (0.6,) * 4, "relaxed")
    assert not env.can_hover
    assert env.max_thrust_n == pytest.approx(11.52, abs=1e-3)


def test_max_tilt_keeps_altitude(s500: Vehicle) -> None:
    env = compute_envelope(s500, (1, 0.4, 1, 1), "relaxed")
    assert env.max_thrust_n * math.cos(env.max_tilt_rad) == pytest.approx(s500.weight_n, rel=1e-9)


IDLE_FRACTION = 660.0 / 4417.261  # S500 idle_rpm / max_rpm


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(IDLE_FRACTION, 1.0), min_size=4, max_size=4), st.integers(0, 3), st.floats(0.0, 0.3))
def test_envelope_monotonic_in_every_motor(limits: list[float], motor: int, bump: float) -> None:
    v = load_profile(bundled_profile_path("s500"))
    better = list(limits)
    better[motor] = min(1.0, better[motor] + bump)
    for mode in ("held", "relaxed"):
        a = compute_envelope(v, limits, mode)
        b = compute_envelope(v, better, mode)
        assert b.max_thrust_n >= a.max_thrust_n - 1e-9
        assert b.max_tilt_rad >= a.max_tilt_rad - 1e-9
        assert b.max_vertical_decel_mps2 >= a.max_vertical_decel_mps2 - 1e-9
        assert a.max_thrust_relaxed_n >= a.max_thrust_held_n - 1e-9


def test_input_bounds_bracket_hover(s500: Vehicle) -> None:
    env = compute_envelope(s500, (1, 0.8, 1, 1), "held")
    assert env.u_min[0] < s500.weight_n < env.u_max[0]
    assert np.all(env.u_min[1:] < 0) and np.all(env.u_max[1:] > 0)


def test_bad_limits_are_rejected(s500: Vehicle) -> None:
    with pytest.raises(InputError, match="fractions in"):
        compute_envelope(s500, (1, 1.2, 1, 1))
    with pytest.raises(InputError, match="4 entries"):
        compute_envelope(s500, (1, 1, 1))
    with pytest.raises(InputError, match="yaw_mode"):
        compute_envelope(s500, (1, 1, 1, 1), "spin")  # type: ignore[arg-type]


def test_idle_floor_breaks_monotonicity_below_idle(s500: Vehicle) -> None:
    """A live motor cannot spin below idle, so a stopped diagonal partner cannot be matched by it.

    With motors 1 and 2 (a diagonal pair) stopped, 3 and 4 still lift 16 N with yaw relaxed; giving motor 1
    back a little speed (below its idle speed) makes roll/pitch balance impossible. That is why the
    monotonicity property above is stated for limits at or above the idle fraction.
    """
    assert compute_envelope(s500, (0.0, 0.0, 1, 1), "relaxed").max_thrust_n == pytest.approx(16.0, abs=1e-3)
    assert compute_envelope(s500, (0.1, 0.0, 1, 1), "relaxed").max_thrust_n == 0.0
