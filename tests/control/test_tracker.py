"""The tracker in closed loop with the model's translational dynamics (attitude assumed tracked)."""

from __future__ import annotations

import numpy as np
import pytest

from companion import frames
from companion.control.tracker import Reference, Tracker, TrackerGains
from companion.envelope import compute_envelope
from companion.model import S, hover_state, rk4_step
from companion.profile import Vehicle

TRUE_HOVER = 0.52


def _hold_reference(point: tuple[float, float, float], duration_s: float = 30.0) -> Reference:
    t = np.array([0.0, duration_s])
    pos = np.array([point, point], dtype=float)
    zero = np.zeros((2, 3))
    return Reference(t, pos, zero, zero)


def _fly(v: Vehicle, tracker: Tracker, x: np.ndarray, seconds: float, dt: float = 0.02) -> list[np.ndarray]:
    states = [x]
    for k in range(int(seconds / dt)):
        pos_ned = frames.enu_to_ned(x[S.X : S.Z + 1])
        vel_ned = frames.enu_to_ned(x[S.VX : S.VZ + 1])
        sp, _ = tracker.update(k * dt, pos_ned, vel_ned, frames.euler_enu_to_ned(x[S.ROLL : S.YAW + 1])[2])
        assert sp.is_finite() and 0.0 <= sp.thrust <= 1.0
        euler_enu = frames.euler_ned_to_enu([sp.roll_rad, sp.pitch_rad, sp.yaw_rad])
        x = x.copy()
        x[S.ROLL : S.YAW + 1] = euler_enu
        thrust_n = sp.thrust / TRUE_HOVER * v.weight_n
        u = np.array([thrust_n, 0.0, 0.0, 0.0])
        x = rk4_step(x, u, dt, v)
        x[S.P :] = 0.0
        states.append(x)
    return states


def test_converges_to_reference_and_learns_hover_thrust(s500: Vehicle) -> None:
    env = compute_envelope(s500, (1, 1, 1, 1))
    tracker = Tracker(s500, env, _hold_reference((0.0, 0.0, 10.0)), hover_thrust=0.42)
    x = hover_state((3.0, -2.0, 8.0))
    states = _fly(s500, tracker, x, 25.0)
    final = states[-1]
    assert np.linalg.norm(final[S.X : S.Z + 1] - [0.0, 0.0, 10.0]) < 0.15
    assert tracker.hover_thrust == pytest.approx(TRUE_HOVER, abs=0.02)


def test_tilt_and_thrust_stay_in_envelope(s500: Vehicle) -> None:
    env = compute_envelope(s500, (1, 0.6, 1, 1), "relaxed")
    tracker = Tracker(s500, env, _hold_reference((50.0, 0.0, 10.0)), hover_thrust=TRUE_HOVER)
    states = _fly(s500, tracker, hover_state((0.0, 0.0, 10.0)), 6.0)
    tilts = [np.arccos(np.cos(x[S.ROLL]) * np.cos(x[S.PITCH])) for x in states[1:]]
    assert max(tilts) <= env.max_tilt_rad + 1e-6
    # the vertical channel keeps priority: a 50 m step does not cost more than a metre of altitude
    assert min(x[S.Z] for x in states) > 9.0


def test_final_descent_is_slow_and_over_the_target(s500: Vehicle) -> None:
    env = compute_envelope(s500, (1, 1, 1, 1))
    ref = Reference(
        np.array([0.0, 4.0]),
        np.array([[0.0, 0.0, 4.0], [0.0, 0.0, 0.0]]),
        np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]]),
        np.zeros((2, 3)),
    )
    tracker = Tracker(s500, env, ref, hover_thrust=TRUE_HOVER, ground_z_m=0.0)
    x = hover_state((0.0, 0.0, 4.0))
    x[S.VZ] = -1.0
    # the final descent starts 3 m up (final_descent_height_m) and goes straight down at 0.2 m/s
    states = _fly(s500, tracker, x, 25.0)
    low = [x for x in states if x[S.Z] < 0.5]
    assert low, "never reached the ground"
    assert max(abs(x[S.VZ]) for x in low) <= 0.25
    assert all(abs(x[S.X]) < 0.3 and abs(x[S.Y]) < 0.3 for x in low)


def test_marginal_vehicle_arrests_a_sink_despite_a_low_hover_estimate(s500: Vehicle) -> None:
    """T/W 1.11 (motor 2 capped at 0.4, yaw relaxed), PX4's hover thrust 4 % low, sinking at 2 m/s: the ceiling
    is the physical one, so the sink stops within seconds instead of persisting at a ceiling scaled by the error."""
    env = compute_envelope(s500, (1, 0.4, 1, 1), "relaxed")
    tracker = Tracker(s500, env, _hold_reference((0.0, 0.0, 15.0)), hover_thrust=0.50)
    x = hover_state((0.0, 0.0, 15.0))
    x[S.VZ] = -2.0
    states = _fly(s500, tracker, x, 4.0)
    assert max(s[S.VZ] for s in states) > 0.0  # 1.06 x weight: arrested in ~3.5 s (at 0.55 m/s^2)
    assert min(s[S.Z] for s in states) > 11.0


def test_descent_reference_goes_straight_down_at_its_speed() -> None:
    ref = Reference.descent(np.array([5.0, -3.0, 20.0]), 3.0, 1.0)
    assert ref.duration_s == pytest.approx(17.0)
    p, v, a = ref.sample(8.5)
    assert p == pytest.approx([5.0, -3.0, 11.5])
    assert v == pytest.approx([0.0, 0.0, -1.0]) and a == pytest.approx([0.0, 0.0, 0.0])
    assert ref.end_m == pytest.approx([5.0, -3.0, 3.0])
    # from below its end: nothing to descend, the tracker's final descent takes over at once
    low = Reference.descent(np.array([0.0, 0.0, 2.0]), 3.0, 1.0)
    assert low.end_m[2] == pytest.approx(2.0)
    assert low.sample(0.05)[1] == pytest.approx([0.0, 0.0, 0.0])


def test_follow_down_never_asks_a_sinking_vehicle_to_climb_back(s500: Vehicle) -> None:
    # a vehicle 4 m below a hold reference: without follow_down the tracker asks for a climb (more thrust than
    # hover); with it the reference comes down to the vehicle, which is only braked to the reference's speed
    env = compute_envelope(s500, (1, 1, 1, 1))
    here = frames.enu_to_ned([0.0, 0.0, 6.0])
    sinking = frames.enu_to_ned([0.0, 0.0, -0.5])
    plain = Tracker(s500, env, _hold_reference((0.0, 0.0, 10.0)), hover_thrust=TRUE_HOVER)
    following = Tracker(s500, env, _hold_reference((0.0, 0.0, 10.0)), hover_thrust=TRUE_HOVER,
                        gains=TrackerGains(follow_down=True))
    sp_plain, _ = plain.update(0.0, here, sinking, 0.0)
    sp_follow, status = following.update(0.0, here, sinking, 0.0)
    assert sp_plain.thrust > 1.4 * TRUE_HOVER
    assert TRUE_HOVER < sp_follow.thrust < 1.15 * TRUE_HOVER  # only the 0.5 m/s sink is braked
    assert status.reference_m[2] == pytest.approx(6.3)  # FOLLOW_DOWN_SLACK_M above it


def test_a_vehicle_fallen_ahead_of_its_descent_slows_to_the_final_descent_where_it_is(s500: Vehicle) -> None:
    # no plan: straight down from 20 m at 0.75 m/s; the vehicle fell ahead of that timeline and is 2 m up after
    # 2 s, where the reference would still be at ~18.5 m: the final descent (0.2 m/s) starts where it is
    env = compute_envelope(s500, (1, 1, 1, 1))
    gains = TrackerGains(follow_down=True)
    ref = Reference.descent(np.array([0.0, 0.0, 20.0]), gains.final_descent_height_m, 0.75)
    tracker = Tracker(s500, env, ref, hover_thrust=TRUE_HOVER, ground_z_m=0.0, gains=gains)
    _, status = tracker.update(2.0, frames.enu_to_ned([0.0, 0.0, 2.0]), frames.enu_to_ned([0.0, 0.0, -0.75]), 0.0)
    assert status.final_descent
    assert status.descent_speed_mps == pytest.approx(gains.final_descent_speed_mps)
    sp, _ = tracker.update(2.02, frames.enu_to_ned([0.0, 0.0, 1.985]), frames.enu_to_ned([0.0, 0.0, -0.75]), 0.0)
    assert sp.thrust > TRUE_HOVER  # braking the 0.75 m/s towards 0.2 m/s


def test_on_the_ground_the_final_descent_pulls_the_command_under_hover(s500: Vehicle) -> None:
    # SITL scale 0.8: on the ground PX4's estimate (1 m high) crept down at ~0.1 m/s while the final descent asked
    # 0.2 m/s; lowering the hover estimate for that kept the command at hover and hid the contact for 7 s
    env = compute_envelope(s500, (1, 1, 1, 1))
    tracker = Tracker(s500, env, _hold_reference((0.0, 0.0, 1.0)), hover_thrust=TRUE_HOVER, ground_z_m=0.0)
    rate_hz, sp, status = 50.0, None, None
    for k in range(int(3.0 * rate_hz)):
        z_m = 1.0 - 0.1 * k / rate_hz
        sp, status = tracker.update(k / rate_hz, frames.enu_to_ned([0.0, 0.0, z_m]),
                                    frames.enu_to_ned([0.0, 0.0, -0.1]), 0.0)
    assert sp is not None and status is not None and status.final_descent
    assert status.hover_thrust == pytest.approx(TRUE_HOVER)
    assert sp.thrust < 0.95 * TRUE_HOVER
