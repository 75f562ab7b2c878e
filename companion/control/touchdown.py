"""Ground contact and impact from what the vehicle does, trusting neither PX4's landed state nor its altitude.

On PX4 SITL the altitude estimate read 0.5-0.8 m high at touchdown, and PX4's land detector stays silent while
offboard thrust is near hover: a companion waiting for either kept streaming hover thrust and yaw torque to a
vehicle on the ground for 10-56 s. The cues here use the velocity estimate, the attitude and the commanded
thrust, all of which react within a few samples of the contact:

- **stall**: the final descent was established, the tracker keeps asking to descend with at most hover thrust,
  its reference at or below the vehicle, and the vertical speed has stalled (under 30 % of the commanded descent,
  not merely halved: the estimate wanders that much in the air): in free air less than hover thrust
  cannot stop a descent (PX4 SITL: a vehicle that had sunk below its reference and was braked towards it stalled
  2.6 m up with the command 3 % under a hover estimate 2 % high: a false stall, before the reference mattered),
  and only where the altitude estimate's error could put the vehicle on the ground (``floor_m``);
- **impact**: the descent speed collapses faster than the commanded thrust could brake it;
- **upset**: the vehicle tilts beyond anything the tracker commands (it tipped over on the ground, or hit
  something);
- **carried**: the command has stayed well under hover for a second and the vehicle did not speed up its
  descent as a free vehicle must (PX4 SITL, spinning on SIH's ground: the estimate read a climb while the command
  was at 40 % of hover, with no other cue firing);
- **touch** (accelerometer): the jolt of the touchdown. The specific force along the body's thrust axis beyond
  what the highest thrust commanded within the rotors' lag could produce is the push of something else; its
  departures from its own running mean beyond ``TOUCH_EXCESS_MPS2`` (a jolt; a gust is gentler), summed over
  ``TOUCH_WINDOW_S``, are the speed the ground took away. The
  threshold adapts to the accelerometer's noise (``TOUCH_SIGMAS`` of it, never below ``TOUCH_IMPULSE_MPS``): a
  touchdown at the final descent's 0.2 m/s gives ~0.15 m/s on the fake (noise 0.05 m/s^2). PX4 SITL's IMU (SIH,
  ~1-1.7 m/s^2 of noise per sample) leaves it a threshold of ~0.15 m/s at 250 Hz (the link's flight rate), where
  SIH's one-step stop of a 0.1-0.4 m/s touchdown is a single 25-55 m/s^2 sample; at 50 Hz that sample is missed
  four times in five and the threshold is ~0.2 m/s. Only once the final descent is established (as for the
  stall): at the end of a faster descent the drag and the braking read as more than the thrust (PX4 SITL: a
  false touch 3.2 m up);
- **floor**: the last resort, when the estimate does not show the stop at all (PX4's SIH holds a vehicle with
  hover thrust on its ground without a jolt in the velocity estimate): the estimated height went below the site
  by more than the estimate's possible error (``floor_m``).

The altitude estimate only opens the window (contact is looked for below ``window_height_m`` of estimated
height), so an error of the estimate inside that window changes nothing.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

# Descent below this share of the commanded descent speed is a stall, once it lasted STALL_TIME_S. Not a drop to
# half of the recent peak: PX4 SITL's estimate of a 0.2 m/s descent wanders 0.09-0.25 m/s, and such a halving
# 1.4 m up (cap 0.4, thrust 4 % under hover) idled the vehicle into a 4.1 m/s hit; a vehicle SIH stops on its
# ground (the estimate creeping on at 0.1-0.2 m/s) is felt by the touch cue at the IMU's full rate instead.
STALL_SPEED_FRACTION = 0.3
STALL_TIME_S = 0.2
# ... and only where the estimate's own error (``floor_m``) could put the vehicle on the ground, with no slack.
# PX4 SITL: a 0.2 m/s final descent slowed to 0.1 m/s 2.7 m up (cap 0.5) with the command 3 % under hover; with
# the estimate 0.4 m high its vertical speed read 0.04 m/s for 0.2 s while the vehicle climbed at 0.15 m/s 0.95 m
# up (scale 0.8, estimate 1.33 m, the command 4 % under a hover estimate that was high). Each, taken for the
# ground, idled the vehicle into a 3-4.5 m/s hit; PX4's estimate read 0.04-0.87 m high at contact.
ESTABLISHED_FRACTION = 0.6  # the descent counts as established once it reached this share of the command ...
ESTABLISH_MIN_S = 0.5  # ... after being commanded for this long (what is left of an earlier motion does not count)
# "below hover thrust": the command at least 2 % under the hover estimate. On PX4 SITL a steady 0.2 m/s descent in
# the air kept the command within 1 % of hover while the estimate's vertical speed wandered 0.09-0.25 m/s (a
# stall cue at 1.0 fired 2 m up); on the ground the tracker's feedback pulls the command 2-5 % under hover.
HOVER_SLACK = 0.98
# ... and at least 5 % under the mean command of the descent while it ran near the commanded speed: a steady
# descent is flown at the vehicle's true hover thrust, which the hover estimate can overstate (fake, cap 0.72
# with zero yaw feedback: an estimate 10 % high; the vehicle descended at 0.05-0.1 m/s with the command at its true
# hover 0.2 m up, read as a stall; idled, it hit at 2.1 m/s). On the ground the tracker's feedback keeps pulling
# the command down, so it gets there.
DESCENT_SLACK = 0.95
DESCENT_MIN_SAMPLES = 10  # commands of the steady descent before their mean counts
IMPACT_DECEL_MPS2 = 9.0  # descent speed lost per second beyond what the thrust explains ...
IMPACT_WINDOW_S = 0.1  # ... measured over at least this long (one sample's noise over 20 ms is 2-3 m/s^2)
IMPACT_MIN_SPEED_MPS = 0.6  # an impact needs a descent at least this fast just before
UPSET_TILT_RAD = math.radians(60.0)
CARRIED_THRUST_FRACTION = 0.9  # a command under this share of hover ...
CARRIED_TIME_S = 1.0  # ... for this long would speed a free vehicle's descent by (1 - share) g per second;
CARRIED_GAIN_SHARE = 0.5  # gaining less than this share of that, the ground carries the vehicle
HISTORY_S = 0.5  # speed history kept for the contact speeds
TOUCH_EXCESS_MPS2 = 1.5  # a sample counts when it departs this far from the mean (a jolt, not a gust: ~1) ...
TOUCH_IMPULSE_MPS = 0.05  # ... and the counted speed change over TOUCH_WINDOW_S is at least this ...
TOUCH_SIGMAS = 5.0  # ... and at least this many standard deviations of the accelerometer's noise over it
TOUCH_WINDOW_S = 0.1
TOUCH_NOISE_TIME_S = 2.0  # the excess's running mean and spread forget over this long
TOUCH_MIN_SAMPLES = 25  # samples of spread before the cue may fire
MAX_IMU_GAP_S = 0.05  # a sample stands for at most this long (a gap in the stream adds nothing)
MOTOR_LAG_S = 0.15  # ~4 motor time constants: the highest command within it bounds the thrust now


@dataclass(frozen=True)
class Contact:
    t_s: float
    cue: str  # stall, impact, upset, carried, touch, floor
    vertical_speed_mps: float  # the fastest descent in the last HISTORY_S (positive down)
    horizontal_speed_mps: float
    crash: bool


@dataclass(frozen=True)
class ContactConfig:
    window_height_m: float  # look for contact below this estimated height above the site
    floor_m: float  # an estimated height this far below the site means the vehicle is on the ground
    touchdown_limit_mps: float  # faster than this (or an upset) is a crash
    gravity_mps2: float


class ContactDetector:
    """Call :meth:`update` with each new estimate sample (its own time stamp) while landing; it returns the
    contact once."""

    def __init__(self, config: ContactConfig) -> None:
        self._c = config
        self._history: deque[tuple[float, float, float]] = deque()  # t, descent speed, horizontal speed
        self._established = False
        self._descent_thrust = (0.0, 0)  # sum and count of the commands while the descent ran near its speed
        self._descending_since: float | None = None
        self._low_thrust_since: tuple[float, float] | None = None  # (t, descent speed) when the command went low
        self._stall_since: float | None = None
        self._commands: deque[tuple[float, float]] = deque()  # t, command over hover (within MOTOR_LAG_S)
        self._in_window = False  # the latest estimate was low enough to look for contact
        self._jolts: deque[tuple[float, float, float]] = deque()  # t, (excess - mean) x dt, dt
        self._jolt_sum = 0.0  # of the window's jolts, and of its dt^2: kept as samples come and go (250 Hz)
        self._dt2_sum = 0.0
        self._excess_mean = 0.0
        self._excess_var = 0.0
        self._excess_n = 0
        self._last_imu_s = -math.inf
        self.contact: Contact | None = None

    def _carried(self, t_s: float, down: float, thrust: float, hover_thrust: float) -> bool:
        share = thrust / max(hover_thrust, 1e-3)
        if share > CARRIED_THRUST_FRACTION:
            self._low_thrust_since = None
            return False
        if self._low_thrust_since is None:
            self._low_thrust_since = (t_s, down)
            return False
        t0, down0 = self._low_thrust_since
        if t_s - t0 < CARRIED_TIME_S:
            return False
        expected = (1.0 - CARRIED_THRUST_FRACTION) * self._c.gravity_mps2 * (t_s - t0)
        return down - down0 < CARRIED_GAIN_SHARE * expected

    def _under_hover(self, thrust: float, hover_thrust: float) -> bool:
        """Less thrust than the vehicle needs to hold its height: under the hover estimate and under what its
        steady descent was flown with."""
        total, n = self._descent_thrust
        steady = total / n if n >= DESCENT_MIN_SAMPLES else math.inf
        return thrust <= HOVER_SLACK * hover_thrust and thrust <= DESCENT_SLACK * steady

    def _speeds(self) -> tuple[float, float]:
        return max(h[1] for h in self._history), max(h[2] for h in self._history)

    def update(
        self, t_s: float, velocity_ned_mps: tuple[float, float, float], tilt_rad: float, height_est_m: float,
        descending: bool, descent_speed_mps: float, thrust: float, hover_thrust: float, pulled_down: bool = True,
    ) -> Contact | None:
        """One sample: ``descending`` = the tracker is asking to descend at ``descent_speed_mps`` right now;
        ``pulled_down`` = its reference is at or below the vehicle (a vehicle below its reference is being braked
        towards it: a slower descent then is the tracker's doing, not the ground's)."""
        if self.contact is not None:
            return None
        down = velocity_ned_mps[2]
        horizontal = math.hypot(velocity_ned_mps[0], velocity_ned_mps[1])
        if self._history and t_s <= self._history[-1][0]:
            return None  # not a new sample
        previous = next((h for h in reversed(self._history) if h[0] <= t_s - IMPACT_WINDOW_S), None)
        self._history.append((t_s, down, horizontal))
        while self._history and self._history[0][0] < t_s - HISTORY_S:
            self._history.popleft()
        self._commands.append((t_s, thrust / max(hover_thrust, 1e-3)))
        while self._commands and self._commands[0][0] < t_s - MOTOR_LAG_S:
            self._commands.popleft()
        self._in_window = height_est_m <= self._c.window_height_m
        if not self._in_window:
            self._established = False
            self._descent_thrust = (0.0, 0)
            self._stall_since = None
            return None
        cue = None
        if tilt_rad > UPSET_TILT_RAD:
            cue = "upset"
        elif descending and height_est_m < -self._c.floor_m:
            cue = "floor"
        elif self._carried(t_s, down, thrust, hover_thrust):
            cue = "carried"
        elif previous is not None:
            dt = t_s - previous[0]
            # braking the thrust can explain: (thrust/hover - 1) g; the rest of a sudden stop is the ground
            braking = max(thrust / max(hover_thrust, 1e-3) - 1.0, 0.0) * self._c.gravity_mps2
            decel = (previous[1] - down) / dt - braking
            if previous[1] >= IMPACT_MIN_SPEED_MPS and decel > IMPACT_DECEL_MPS2 and down < 0.5 * previous[1]:
                cue = "impact"
        if cue is None and not descending:
            # holding (e.g. for the sideways motion to die out) is no stall, and a descent that resumes must
            # be established again before its stopping can mean the ground
            self._stall_since = None
            self._established = False
            self._descent_thrust = (0.0, 0)
            self._descending_since = None
        elif cue is None:
            if self._descending_since is None:
                self._descending_since = t_s
            settled_from = self._descending_since + ESTABLISH_MIN_S
            if t_s >= settled_from and down >= ESTABLISHED_FRACTION * descent_speed_mps:
                self._established = True
                total, n = self._descent_thrust
                self._descent_thrust = (total + thrust, n + 1)
            slow = STALL_SPEED_FRACTION * descent_speed_mps
            low_enough = height_est_m <= self._c.floor_m
            stalled = down < slow and self._under_hover(thrust, hover_thrust) and pulled_down and low_enough
            if self._established and stalled:
                self._stall_since = t_s if self._stall_since is None else self._stall_since
                if t_s - self._stall_since >= STALL_TIME_S:
                    cue = "stall"
            else:
                self._stall_since = None
        if cue is None:
            return None
        return self._found(t_s, cue)

    def update_imu(self, t_s: float, accel_frd_mps2: tuple[float, float, float]) -> Contact | None:
        """One accelerometer sample (specific force, body FRD): the **touch** cue."""
        if self.contact is not None or t_s <= self._last_imu_s:
            return None
        dt = min(t_s - self._last_imu_s, MAX_IMU_GAP_S)
        self._last_imu_s = t_s
        if not self._commands:
            return None
        excess = -accel_frd_mps2[2] - max(share for _, share in self._commands) * self._c.gravity_mps2
        deviation = excess - self._excess_mean
        jolt = deviation * dt if deviation > TOUCH_EXCESS_MPS2 else 0.0
        self._jolts.append((t_s, jolt, dt))
        self._jolt_sum += jolt
        self._dt2_sum += dt * dt
        while self._jolts[0][0] <= t_s - TOUCH_WINDOW_S:
            _, old_jolt, old_dt = self._jolts.popleft()
            self._jolt_sum -= old_jolt
            self._dt2_sum -= old_dt * old_dt
        # the threshold from the spread so far (the jolt itself must not raise it), then learn from this sample
        spread = math.sqrt(self._excess_var * max(self._dt2_sum, 0.0))
        threshold = max(TOUCH_IMPULSE_MPS, TOUCH_SIGMAS * spread)
        k = min(1.0, dt / TOUCH_NOISE_TIME_S)
        self._excess_mean += k * deviation
        self._excess_var += k * (deviation * deviation - self._excess_var)
        self._excess_n += 1
        armed = self._in_window and self._established and self._excess_n >= TOUCH_MIN_SAMPLES
        if not armed or self._jolt_sum < threshold:
            return None
        return self._found(t_s, "touch")

    def _found(self, t_s: float, cue: str) -> Contact:
        vertical, horizontal_max = self._speeds()
        crash = cue == "upset" or vertical > self._c.touchdown_limit_mps
        self.contact = Contact(t_s, cue, max(vertical, 0.0), horizontal_max, crash)
        return self.contact
