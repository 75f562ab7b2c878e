"""Contact detection from the vehicle's motion: fast on real contacts, silent in free air."""

from __future__ import annotations

import math

import numpy as np

from companion.control.touchdown import Contact, ContactConfig, ContactDetector

CFG = ContactConfig(window_height_m=4.0, floor_m=1.0, touchdown_limit_mps=0.5, gravity_mps2=9.81)
HOVER = 0.52
RATE_HZ = 50.0


def descend(
    speeds: list[float], heights: list[float], thrusts: list[float], rng: np.random.Generator, noise_mps: float = 0.03,
    tilt_rad: float = 0.02, descending: bool = True,
) -> tuple[Contact | None, float]:
    det = ContactDetector(CFG)
    t = 0.0
    for v, h, thrust in zip(speeds, heights, thrusts, strict=True):
        t += 1.0 / RATE_HZ
        vn, ve = rng.normal(0.0, noise_mps, 2)
        c = det.update(t, (vn, ve, v + rng.normal(0.0, noise_mps)), tilt_rad, h, descending, 0.3, thrust, HOVER)
        if c is not None:
            return c, t
    return None, t


def test_soft_touchdown_is_seen_within_0_3_s() -> None:
    rng = np.random.default_rng(1)
    n_air, n_ground = 150, 50  # 3 s of descent at 0.3 m/s, then the legs touch at t = 3 s
    speeds = [0.3] * n_air + [0.0] * n_ground
    heights = [2.5 - 0.3 * k / RATE_HZ for k in range(n_air)] + [0.7] * n_ground  # the estimate reads 0.7 m high
    # on the ground the tracker keeps asking to descend: its thrust falls below hover
    thrusts = [HOVER] * n_air + [HOVER - 0.01 * k for k in range(n_ground)]
    contact, t = descend(speeds, heights, thrusts, rng)
    assert contact is not None and contact.cue == "stall"
    assert t - n_air / RATE_HZ <= 0.3
    assert not contact.crash and 0.25 <= contact.vertical_speed_mps <= 0.45


def test_impact_is_a_crash() -> None:
    rng = np.random.default_rng(2)
    speeds = [3.0] * 50 + [0.0] * 20  # falling at 3 m/s, then stopped by the ground in one sample
    heights = [3.0] * 70
    contact, t = descend(speeds, heights, [0.9] * 70, rng, descending=False)
    assert contact is not None and contact.cue == "impact" and contact.crash
    assert t - 50 / RATE_HZ <= 0.15
    assert contact.vertical_speed_mps > 2.5


def test_tipping_over_is_an_upset() -> None:
    rng = np.random.default_rng(3)
    contact, _ = descend([0.0] * 10, [1.0] * 10, [0.3] * 10, rng, tilt_rad=math.radians(75.0))
    assert contact is not None and contact.cue == "upset" and contact.crash


def test_no_contact_in_free_air_braking_and_hovering() -> None:
    rng = np.random.default_rng(4)
    # braking a 3 m/s descent to a hover within a second at 3 m (thrust above hover explains it), then hovering
    speeds = [3.0 - 3.0 * min(k / 50.0, 1.0) for k in range(100)] + [0.0] * 100
    thrusts = [HOVER * 1.35] * 50 + [HOVER] * 150
    contact, _ = descend(speeds, [3.2] * 200, thrusts, rng, descending=False)
    assert contact is None
    # a descent that has not started yet (the final descent's first second, the vehicle still at rest)
    contact, _ = descend([0.0] * 50, [3.0] * 50, [HOVER] * 50, rng)
    assert contact is None


def test_above_the_window_nothing_counts() -> None:
    rng = np.random.default_rng(5)
    contact, _ = descend([3.0] * 20 + [0.0] * 20, [8.0] * 40, [0.3] * 40, rng, descending=False)
    assert contact is None


def test_repeated_sample_times_are_ignored() -> None:
    det = ContactDetector(CFG)
    assert det.update(1.0, (0.0, 0.0, 2.0), 0.0, 2.0, False, 0.3, HOVER, HOVER) is None
    # the same sample seen again by a late tick must not be read as a sudden stop
    assert det.update(1.0, (0.0, 0.0, 0.0), 0.0, 2.0, False, 0.3, HOVER, HOVER) is None


IMU_RATE_HZ = 250.0  # the MAVSDK link's flight rate
SIH_ACCEL_NOISE_MPS2 = 1.7  # SIH's accelerometer, per sample, its noisiest axis


def test_contact_felt_although_the_estimate_creeps_on() -> None:
    """PX4 SITL, spinning vehicle: SIH stops it dead on its ground (one 4 ms step: a 0.3 m/s touchdown is one
    ~75 m/s^2 sample) while the estimate still reads 0.2 m/s of descent; no cue from the estimate, the touch
    cue at the IMU's full rate has it within that sample."""
    rng = np.random.default_rng(6)
    det = ContactDetector(CFG)
    g = CFG.gravity_mps2
    n_air, n_ground = 2500, 250  # 10 s of final descent, then 1 s on the ground, at 250 Hz
    seen = None
    for k in range(n_air + n_ground):
        t = k / IMU_RATE_HZ
        if k % 5 == 0:  # the estimate at 50 Hz
            on_ground = k >= n_air
            det.update(t, (0.0, 0.0, 0.2 + rng.normal(0.0, 0.02)), 0.02, 0.6 if on_ground else 1.2, True, 0.2,
                       0.585 if on_ground else 0.598, 0.598)
        jolt = 0.3 * IMU_RATE_HZ if k == n_air else 0.0
        c = det.update_imu(t, (0.0, 0.0, -(g + jolt + rng.normal(0.0, SIH_ACCEL_NOISE_MPS2))))
        if c is not None:
            seen = (c, t)
            break
    assert seen is not None and seen[0].cue == "touch"
    assert seen[1] == n_air / IMU_RATE_HZ


def test_no_stall_from_an_estimate_halving_its_descent_in_the_air() -> None:
    """PX4 SITL, cap 0.4, 1.4 m up (estimate 1.1 m): the estimate of the 0.2 m/s descent fell from 0.22 to
    0.085 m/s for 0.3 s with the command 4 % under hover; taken for the ground (a halved descent), the idled
    vehicle hit at 4.1 m/s."""
    det = ContactDetector(CFG)
    t = 0.0
    profile = [0.2] * 100 + [0.22, 0.2, 0.18, 0.15, 0.13, 0.11] + [0.09, 0.085] * 8 + [0.1, 0.12, 0.18, 0.2]
    for k, down in enumerate(profile):
        t += 1.0 / RATE_HZ
        height = 1.4 - 0.2 * t
        assert det.update(t, (0.2, 0.1, down), 0.02, height, True, 0.2, 0.524, 0.545) is None, k


def test_no_contact_when_a_paused_descent_resumes_slowly() -> None:
    """PX4 SITL (instance 3): the descent paused for sideways motion, the leftover sink decayed, the descent
    resumed with thrust just below hover while the vehicle was still slowing: that is no ground contact."""
    det = ContactDetector(CFG)
    t = 0.0
    # paused: the vehicle brakes its 0.44 m/s sink with more than hover thrust
    for k in range(30):
        t += 1.0 / RATE_HZ
        assert det.update(t, (0.3, 0.0, 0.44 - 0.006 * k), 0.1, 3.1, False, 0.0, 0.57, 0.54) is None
    # resumed: still 0.26 m/s of sink decaying to 0.12 before the new descent builds up
    for k in range(40):
        t += 1.0 / RATE_HZ
        down = max(0.12, 0.26 - 0.01 * k) if k < 25 else 0.12 + 0.02 * (k - 25)
        assert det.update(t, (0.2, 0.0, down), 0.1, 3.0, True, 0.3, 0.52, 0.54) is None


def test_an_estimate_below_the_floor_is_the_ground() -> None:
    """SIH holds a vehicle on its ground at hover thrust and the estimate keeps reading 0.25 m/s of descent."""
    det = ContactDetector(CFG)
    t, h = 0.0, 0.5
    contact = None
    while contact is None and t < 20.0:
        t += 1.0 / RATE_HZ
        h -= 0.25 / RATE_HZ
        contact = det.update(t, (0.0, 0.0, 0.25), 0.02, h, True, 0.3, 0.53, 0.53)
    assert contact is not None and contact.cue == "floor"
    assert h < -CFG.floor_m and h > -CFG.floor_m - 0.05


def test_no_stall_at_the_command_the_descent_was_flown_with() -> None:
    """Fake, cap 0.72, zero yaw feedback: the hover estimate 10 % high, the 0.2 m/s descent flown at 0.515 (the true
    hover) slowed to 0.05 m/s 0.2 m up with the command unchanged: under the estimate, not under what the vehicle
    needs; taken for the ground, the idled vehicle hit at 2.1 m/s."""
    det = ContactDetector(CFG)
    for k in range(200):
        down = 0.2 if k < 100 else 0.05
        thrust = 0.515 + 0.008 * math.sin(k)
        assert det.update(k / RATE_HZ, (0.0, 0.0, down), 0.02, 0.5 - 0.001 * k, True, 0.2, thrust, 0.561) is None, k


def test_no_stall_from_a_wandering_estimate_at_hover_thrust() -> None:
    """PX4 SITL, 2.3 m up: a 0.2 m/s descent whose estimate dipped to 0.09 m/s for 0.35 s, thrust within 1 %
    of hover: that is the estimate, not the ground."""
    det = ContactDetector(CFG)
    t = 0.0
    profile = [0.2] * 60 + [0.24, 0.25, 0.22, 0.19, 0.17, 0.13, 0.11, 0.11, 0.13, 0.11, 0.09, 0.11, 0.09, 0.09,
                            0.1, 0.19, 0.22, 0.2] * 2
    for k, down in enumerate(profile):
        t += 1.0 / RATE_HZ
        thrust = 0.589 * (1.0 - 0.008 * math.sin(k))
        assert det.update(t, (0.1, 0.1, down), 0.02, 2.3, True, 0.2, thrust, 0.589) is None


def test_a_vehicle_carried_by_the_ground_is_seen_whatever_the_estimate_reads() -> None:
    """PX4 SITL, spinning on SIH's ground: the estimate wandered (even read a climb) while the tracker's command
    sank under hover; nothing else fired for 30 s."""
    rng = np.random.default_rng(7)
    det = ContactDetector(CFG)
    t, contact = 0.0, None
    while contact is None and t < 10.0:
        t += 1.0 / RATE_HZ
        thrust = 0.52 * max(0.3, 1.0 - 0.02 * t)  # the command falls 2 % of hover per second
        down = 0.1 * math.sin(t) + rng.normal(0.0, 0.05)
        contact = det.update(t, (0.3, 0.2, down), 0.05, 0.4, False, 0.0, thrust, 0.52)
    assert contact is not None and contact.cue == "carried"
    assert t < 7.0  # 5 s to reach 90 % of hover, then a second


def test_a_free_vehicle_under_low_thrust_falls_and_is_not_carried() -> None:
    """A plan that drops the command to start a descent: the vehicle speeds up as physics says, no contact."""
    det = ContactDetector(CFG)
    t, down = 0.0, 0.0
    for _ in range(100):
        t += 1.0 / RATE_HZ
        thrust = 0.52 * 0.8
        down += (1.0 - 0.8) * 9.81 / RATE_HZ * 0.9  # 90 % of the free-fall gain (drag)
        assert det.update(t, (0.0, 0.0, down), 0.05, 3.5, False, 0.0, thrust, 0.52) is None


def fly_with_imu(
    up_force: list[float], thrusts: list[float], rng: np.random.Generator, height_m: float = 2.0,
    noise_mps2: float = 0.05,
) -> tuple[Contact | None, float]:
    """A steady 0.2 m/s descent estimate (the EKF sees no stop) with accelerometer samples at 50 Hz."""
    det = ContactDetector(CFG)
    t = 0.0
    for f, thrust in zip(up_force, thrusts, strict=True):
        t += 1.0 / RATE_HZ
        det.update(t, (0.0, 0.0, 0.2), 0.02, height_m, True, 0.2, thrust, HOVER)
        c = det.update_imu(t, (0.0, 0.0, -(f + rng.normal(0.0, noise_mps2))))
        if c is not None:
            return c, t
    return None, t


def test_the_touchdown_jolt_is_felt_at_once() -> None:
    # fake at a 0.17 m/s touchdown: one 20 ms sample at 16.4 m/s^2, then 11.2, then g: the ground took ~0.15 m/s
    g = CFG.gravity_mps2
    force = [g] * 100 + [16.4, 11.2] + [g] * 50
    contact, t = fly_with_imu(force, [HOVER] * len(force), np.random.default_rng(2))
    assert contact is not None and contact.cue == "touch"
    assert abs(t - 101 / RATE_HZ) < 1e-9  # the jolt's own sample
    # the same jolt well above the ground window (a bump in flight, a bird) is not a contact
    assert fly_with_imu(force, [HOVER] * len(force), np.random.default_rng(2), height_m=10.0)[0] is None


def test_gusts_and_a_thrust_cut_are_not_a_touch() -> None:
    g = CFG.gravity_mps2
    rng = np.random.default_rng(3)
    # a 1.5 m/s^2 updraft for 2 s: below the per-sample threshold, never summed
    assert fly_with_imu([g] * 50 + [g + 1.5] * 100 + [g] * 50, [HOVER] * 200, rng)[0] is None
    # the command drops to half of hover; the rotors keep the thrust up for ~0.1 s: the lag window covers it
    lag = [g * (0.5 + 0.5 * math.exp(-k / (RATE_HZ * 0.04))) for k in range(50)]
    assert fly_with_imu([g] * 50 + lag, [HOVER] * 50 + [HOVER / 2] * 50, rng)[0] is None


def test_a_noisy_accelerometer_raises_the_bar() -> None:
    # PX4 SITL's IMU (SIH): ~1 m/s^2 of noise at 50 Hz. A minute of it in the final descent is no touch ...
    g = CFG.gravity_mps2
    rng = np.random.default_rng(4)
    assert fly_with_imu([g] * 3000, [HOVER] * 3000, rng, noise_mps2=1.0)[0] is None
    # ... while a firm touchdown (0.4 m/s stopped within two samples) still is
    force = [g] * 200 + [g + 12.0, g + 8.0] + [g] * 20
    contact, _ = fly_with_imu(force, [HOVER] * len(force), rng, noise_mps2=1.0)
    assert contact is not None and contact.cue == "touch"


def test_a_vehicle_braked_towards_its_reference_above_is_no_stall() -> None:
    # PX4 SITL: sunk below its reference, the vehicle was braked towards it and its descent stalled in the air
    # with the command under a hover estimate 2 % high: not the ground while the reference is above it
    det = ContactDetector(CFG)
    t = 0.0
    for k in range(150):
        t = k / RATE_HZ
        down = 0.3 if k < 50 else 0.02
        thrust = HOVER if k < 50 else 0.97 * HOVER
        assert det.update(t, (0.0, 0.0, down), 0.02, 2.2, True, 0.3, thrust, HOVER, pulled_down=k < 50) is None
    # the reference comes down past the vehicle, on the ground with its estimate 0.9 m high, the tracker pulling
    # the command further down (6 % under what the descent was flown with): now a stall is it
    contact = None
    for k in range(150, 170):
        contact = contact or det.update(k / RATE_HZ, (0.0, 0.0, 0.02), 0.02, 0.9, True, 0.3, 0.94 * HOVER, HOVER)
    assert contact is not None and contact.cue == "stall"


def test_no_stall_from_an_estimate_that_reads_a_climb_as_a_slow_descent() -> None:
    """PX4 SITL, scale 0.8, 0.95 m up: the vehicle climbed at 0.15 m/s, PX4's estimate (1.33 m, 0.4 m high) read
    0.03-0.07 m/s of descent with the command 4 % under a hover estimate that was too high: above the estimate's
    error (``floor_m``) a stall is no contact."""
    det = ContactDetector(CFG)
    t = 0.0
    for k in range(200):
        t = k / RATE_HZ
        down = 0.2 if k < 60 else 0.04 + 0.02 * math.sin(k / 3.0)
        height = 1.8 - 0.2 * min(t, 1.2) if k < 60 else 1.33
        assert det.update(t, (0.05, 0.0, down), 0.02, height, True, 0.2, 0.955 * 0.597, 0.597) is None, k


def test_no_stall_higher_up_than_the_estimates_error() -> None:
    """PX4 SITL, cap 0.5 at the site: the 0.2 m/s final descent slowed to 0.1 m/s 2.7 m up (estimate and truth
    alike) with the command 3 % under hover and the reference below: the same slowing 0.8 m up, the command 6 %
    under the descent's, is the ground."""
    def fly(height_m: float) -> Contact | None:
        det = ContactDetector(CFG)
        found = None
        for k in range(120):
            down = 0.2 if k < 60 else 0.1 - 0.001 * (k - 60)
            thrust = HOVER if k < 60 else 0.94 * HOVER
            found = found or det.update(k / RATE_HZ, (0.0, 0.0, down), 0.02, height_m, True, 0.2, thrust, HOVER)
        return found

    assert fly(2.7) is None
    low = fly(0.8)
    assert low is not None and low.cue == "stall"


def test_braking_from_a_fast_descent_is_no_stall() -> None:
    # no plan, full thrust: the vehicle came down at 0.8 m/s and brakes to the final descent's 0.2 in the air,
    # with the command under a hover estimate that is a little high: halving its speed is not the ground
    det = ContactDetector(CFG)
    for k in range(120):
        down = max(0.2, 0.8 - 0.6 * max(k - 40, 0) / 40)
        c = det.update(k / RATE_HZ, (0.0, 0.0, down), 0.02, 3.0, True, 0.2, 0.97 * HOVER, HOVER)
        assert c is None, k
