"""Outputs-only evidence: which motor PX4 is compensating for, from ACTUATOR_OUTPUT_STATUS alone.

Physics (quad-X; motors 1/2 and 3/4 are diagonal partners: same spin, opposite corners). A thrust ``f`` at rotor
position ``p`` gives the moment ``p x f z``; for diagonal partners a, b (``p_b = -p_a``) the pair's moment is
``(f_a - f_b) (y_a, -x_a)``: only their DIFFERENCE acts, about the axis through the other pair (whose moment arm
about that axis is zero), and yaw only involves pair sums. So

    zero roll/pitch moment  <=>  f_1 = f_2  and  f_3 = f_4.

PX4's allocator does not know a motor is weak. With motor w capped at e, its rate loop raises w's command and
lowers its partner p's until the moments balance again: in steady flight ``f_w = f_p`` (plus the vehicle's trim,
below). With thrust ``f = b w^2`` and the curve ``w(c) = rpm_from_command(c)``:

- cap law (w at its cap whenever ``c_w > c_p`` persists): ``(e max_rpm)^2 = w(c_p)^2`` -> ``e = w(c_p) / max_rpm``;
- scale law: ``e^2 w(c_w)^2 = w(c_p)^2`` -> ``e = w(c_p) / w(c_w)``.

Without the law, ``w(c_p)/max_rpm <= e <= w(c_p)/w(c_w)``: a lower bound, and a measurement (both ends meet)
once the weak motor is saturated (``c_w ~ 1``), which it is at e <= 0.6 on the S500 (partner at 0.35 / 0.24 /
0.14 for e = 0.6 / 0.5 / 0.4, as PX4 SIH shows 0.36 / 0.27 / 0.16). Manoeuvres break the balance only for a
while (next paragraph), so the thrusts (``w(c)^2``, linear in thrust) are averaged since the onset with the
forgetting time ``outputs_estimate_tau_s`` before the balance is solved.

Telling a weak motor from a manoeuvre. In healthy flight the pair's moment only changes the body rate about
that axis, apart from the rotors' gyroscopic moment ``J_T Omega (q, -p)`` (eq. 14, ``Omega = sum s_i w_i``):

    int (f_a - f_b) |p_a| dt = I_axis delta_omega - int J_T Omega (q, -p).u dt

PX4 limits roll and pitch rates to ``omega_max`` each, so ``|delta_omega| <= 2 (|u_x| + |u_y|) omega_max``
about a diagonal axis u; the body-rate integral about a horizontal axis is the attitude excursion, at most
``2 tilt_max``. Over any window, then (thrust per unit command ``b (max^2 - idle^2)``):

    |int (c_a - c_b) dt| <= B + G = [2 (|u_x| + |u_y|) omega_max I_axis + 2 tilt_max J_T max|Omega|]
                                    / (|p_a| b (max^2 - idle^2))

with ``Omega`` taken from the commanded speeds over the window (S500: B = 0.124 s, G ~ 0.05 s in a hard yaw
manoeuvre; on the X500, with twice the rotor speed, G reaches 2.7 B). A weak motor's difference persists and
its integral grows without bound. The detector trips when the difference's mean over ``outputs_window_s`` W,
less the learned trim, exceeds ``max(outputs_min_diff, outputs_margin * (B + G) / W)``; the synthetic
aggressive flights stay below half of it on both profiles. Latency ~ ``margin (B + G) / d_weak`` after PX4
reacts: ~0.4 s at e = 0.6 (difference 0.65), ~0.7 s for a scale of 0.8 (difference 0.28). One sample moves
the mean by at most ``dt / W``, so a glitch cannot trip it.

Trim: a centre of gravity off the middle needs a steady difference ``d0`` in healthy flight too (1 cm is ~0.09
on the S500). It is learned slowly (``outputs_trim_tau_s``) while the pair looks balanced, frozen otherwise, and
subtracted; the balance then reads ``(e max)^2 = w(c_p)^2 +- span d0``.

Limits: a cap above the speed the flight needs does not show at all (nothing to compensate); two weak motors
on one diagonal cancel; while one weak motor is saturated the other pair cannot trip (the vehicle may be
losing attitude control, and the bound assumes it is not); faults are latched until the weak motor is
commanded above its estimated limit while balanced (outputs cannot tell a recovered motor from a capped one
that is asked for less).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from companion.detect.config import DetectorConfig
from companion.detect.samples import ActuatorSample
from companion.model.motor import rpm_from_command
from companion.profile import Vehicle

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
OutputsState = Literal["none", "healthy", "degraded"]
_MAX_GAP_S = 0.2  # outputs silent longer than this: restart the window instead of integrating across the gap
_CLEAR_MARGIN = 0.05
_SATURATED_SHARE = 0.9  # of the averaged time, for the weak motor to count as saturated


def diagonal_pairs(vehicle: Vehicle) -> list[tuple[int, int]]:
    """Diagonal partners (0-based): same spin direction, rotor positions opposite about the centre."""
    xy = vehicle.motor_xy_flu_m
    pairs: list[tuple[int, int]] = []
    for a in range(len(xy)):
        for b in range(a + 1, len(xy)):
            same_spin = vehicle.yaw_sign[a] == vehicle.yaw_sign[b]
            if same_spin and np.linalg.norm(xy[a] + xy[b]) < 0.25 * np.linalg.norm(xy[a]):
                pairs.append((a, b))
    return pairs


def pair_bounds(vehicle: Vehicle, config: DetectorConfig, a: int) -> tuple[float, float]:
    """``(B, G / max|Omega|)`` of the module doc for the pair of motor ``a``: what healthy flight can sustain."""
    x, y = vehicle.motor_xy_flu_m[a]
    arm = math.hypot(x, y)
    ux, uy = y / arm, -x / arm
    inertia = ux * ux * vehicle.inertia_kgm2[0] + uy * uy * vehicle.inertia_kgm2[1]
    rate = config.outputs_max_rate_radps or vehicle.limits.max_body_rate_radps
    # thrust per unit command at c = 0.5 is b (max^2 - idle^2) for any THR_MDL_FAC
    moment_per_command = arm * vehicle.thrust_coeff * (vehicle.max_rpm**2 - vehicle.idle_rpm**2)
    bound = 2.0 * (abs(ux) + abs(uy)) * rate * inertia / moment_per_command
    gyro = 2.0 * vehicle.limits.max_tilt_rad * vehicle.rotor_inertia_kgm2 / moment_per_command
    return float(bound), float(gyro)


@dataclass(frozen=True)
class OutputsEstimate:
    e: float | None  # measured only when the weak motor is saturated
    lo: float
    hi: float
    saturated: bool


@dataclass(frozen=True)
class OutputsView:
    state: OutputsState
    estimate: OutputsEstimate | None
    confidence: float
    onset_s: float | None
    detected_s: float | None


# (t_end, dt, the held commands, their w(c)^2, |Omega| [rad/s]) of one interval between two samples
_Segment = tuple[float, float, tuple[float, ...], list[float], float]


@dataclass
class _Pair:
    a: int
    b: int
    bound_s: float  # B
    gyro_s_per_radps: float  # G per rad/s of max|Omega|
    history: deque[tuple[float, float, float]]  # (t, dt, c_a - c_b) segments for the onset
    trim: float = 0.0
    weak: int | None = None
    latched: OutputsEstimate | None = None
    onset_s: float | None = None
    detected_s: float | None = None
    balanced_since: float | None = None
    margin: float = 0.0  # at its last step: how far its mean difference is below the lowest threshold it can have
    # discounted sums since the onset: time, squared speeds w(c)^2 of (weak, partner), time weak saturated
    acc_s: float = 0.0
    acc_rpm2: tuple[float, float] = (0.0, 0.0)
    acc_sat_s: float = 0.0


class OutputsEvidence:
    """The detector of the module doc, on plain floats: a sample moves a handful of scalars per motor."""

    def __init__(self, vehicle: Vehicle, config: DetectorConfig, n_motors: int) -> None:
        self.vehicle = vehicle
        self.config = config
        self.n = n_motors
        self.pairs = [_Pair(a, b, *pair_bounds(vehicle, config, a), deque()) for a, b in diagonal_pairs(vehicle)]
        self.span = vehicle.max_rpm**2 - vehicle.idle_rpm**2
        # (t_end, dt, held commands, their w(c)^2, |Omega| [rad/s]): the last outputs_window_s
        self.segments: deque[_Segment] = deque()
        self.omega_peaks: deque[tuple[float, float]] = deque()  # (t_end, |Omega|) of segments, |Omega| decreasing
        self.rpm_to_radps = (self.vehicle.yaw_sign * (2.0 * math.pi / 60.0)).tolist()
        self.sum = [0.0] * n_motors
        self.total_s = 0.0
        self.flying_s = 0.0
        self.last: tuple[float, tuple[float, ...], list[float]] | None = None  # t, commands, their healthy rpm
        self._reached: list[float] | None = None  # per motor: its mean command's speed / max_rpm (for the views)
        self._margin = math.inf  # the pairs' smallest margin (inf: motors stopped; 0: the window is filling)

    def _restart(self) -> None:
        self.segments.clear()
        self.omega_peaks.clear()
        self.sum = [0.0] * self.n
        self.total_s = 0.0
        self.last = None
        self._reached = None

    def on_actuators(self, sample: ActuatorSample, speeds: tuple[float, ...]) -> None:
        """``speeds``: each command's healthy steady-state rpm (:func:`~companion.model.motor.rpm_from_command`)."""
        cfg = self.config
        t = sample.t_s
        n = self.n
        c = sample.commands[:n]
        if not all(sample.running[:n]) or any(math.isnan(x) for x in c):
            self._restart()
            self._margin = math.inf  # stopped motors: nothing to compensate, and the window restarts
            return
        if self.last is not None and t <= self.last[0]:
            return  # not newer: the adapter orders the stream, a replay may not
        if self.last is None or t - self.last[0] > _MAX_GAP_S:
            self._restart()
            self.last = (t, c, list(speeds[:n]))
            return
        t_prev, c_prev, w_prev = self.last
        dt = t - t_prev
        self.last = (t, c, list(speeds[:n]))
        rpm2 = [w * w for w in w_prev]
        omega = abs(sum(w * k for w, k in zip(w_prev, self.rpm_to_radps, strict=True)))
        self.segments.append((t, dt, c_prev, rpm2, omega))
        peaks = self.omega_peaks  # the window's largest |Omega| at its front, without a scan per sample
        while peaks and peaks[-1][1] <= omega:
            peaks.pop()
        peaks.append((t, omega))
        acc = [s + x * dt for s, x in zip(self.sum, c_prev, strict=True)]
        self.total_s += dt
        while self.segments[0][0] <= t - cfg.outputs_window_s:
            _, dt_old, c_old, _, _ = self.segments.popleft()
            acc = [s - x * dt_old for s, x in zip(acc, c_old, strict=True)]
            self.total_s -= dt_old
        while peaks[0][0] <= t - cfg.outputs_window_s:
            peaks.popleft()
        self.sum = acc
        self._reached = None
        mean = [s / self.total_s for s in acc]
        if self.total_s < 0.8 * cfg.outputs_window_s or sum(mean) / n < cfg.outputs_min_command:
            self._margin = 0.0  # the next sample may be the first step, and trip at once
            return
        self.flying_s += dt
        omega_max = peaks[0][1]
        # a saturated weak motor leaves too little roll/pitch authority for the bound to hold on the other pair
        saturated = any(p.latched is not None and p.latched.saturated for p in self.pairs)
        for p in self.pairs:
            threshold = max(
                cfg.outputs_min_diff,
                cfg.outputs_margin * (p.bound_s + p.gyro_s_per_radps * omega_max) / cfg.outputs_window_s,
            )
            self._step(p, t, dt, c_prev, rpm2, mean, threshold, may_trip=not saturated)
        self._margin = min(p.margin for p in self.pairs) if self.pairs else math.inf

    def _step(
        self,
        p: _Pair,
        t: float,
        dt: float,
        c_prev: Sequence[float],
        rpm2: Sequence[float],
        mean: Sequence[float],
        threshold: float,
        may_trip: bool,
    ) -> None:
        cfg = self.config
        p.history.append((t, dt, float(c_prev[p.a] - c_prev[p.b])))
        while p.history and t - p.history[0][0] > cfg.history_s:
            p.history.popleft()
        dev = float(mean[p.a] - mean[p.b]) - p.trim
        balanced = abs(dev) < 0.5 * threshold
        # the threshold moves with the window's |Omega|: samples_to_trip() holds against its floor (|Omega| = 0)
        p.margin = max(cfg.outputs_min_diff, cfg.outputs_margin * p.bound_s / cfg.outputs_window_s) - abs(dev)
        if p.weak is None:
            if balanced:  # running mean at first, then forgetting: learns the trim during the first hover
                p.trim += dt / min(cfg.outputs_trim_tau_s, self.flying_s) * dev
            elif abs(dev) > threshold and may_trip:
                p.weak = p.a if dev > 0 else p.b
                p.detected_s = t
                p.onset_s = self._onset(p, 1.0 if dev > 0 else -1.0, threshold)
                p.acc_s, p.acc_rpm2, p.acc_sat_s = 0.0, (0.0, 0.0), 0.0
                for t_end, dt_k, c_k, rpm2_k, _ in self.segments:
                    if t_end > p.onset_s:
                        self._accumulate(p, dt_k, c_k, rpm2_k)
                p.latched = self._estimate(p)
                logger.info(
                    "motor %d: outputs evidence trips at %.3f s (difference %.3f, threshold %.3f)",
                    p.weak + 1,
                    t,
                    dev,
                    threshold,
                )
            return
        if not balanced:
            self._accumulate(p, dt, c_prev, rpm2)
            p.latched = self._estimate(p)
            p.balanced_since = None
            return
        assert p.latched is not None
        asked = float(rpm_from_command(mean[p.weak], self.vehicle)) / self.vehicle.max_rpm
        if asked <= p.latched.hi + _CLEAR_MARGIN:
            p.balanced_since = None
            return
        p.balanced_since = t if p.balanced_since is None else p.balanced_since
        if t - p.balanced_since >= cfg.outputs_clear_s:
            logger.info("motor %d: outputs evidence clears at %.3f s", p.weak + 1, t)
            p.weak = p.latched = p.onset_s = p.detected_s = p.balanced_since = None

    def _onset(self, p: _Pair, sign: float, threshold: float) -> float:
        times = np.array([h[0] - h[1] for h in p.history])  # segment starts: the command changed there
        excess = np.array([(sign * (h[2] - p.trim) - threshold) * h[1] for h in p.history])
        tail = np.cumsum(excess[::-1])[::-1]
        return float(times[tail.size - 1 - int(np.argmax(tail[::-1]))])

    def _accumulate(self, p: _Pair, dt: float, c: Sequence[float], rpm2: Sequence[float]) -> None:
        assert p.weak is not None
        partner = p.b if p.weak == p.a else p.a
        keep = math.exp(-dt / self.config.outputs_estimate_tau_s)
        p.acc_s = keep * p.acc_s + dt
        p.acc_rpm2 = (keep * p.acc_rpm2[0] + dt * rpm2[p.weak], keep * p.acc_rpm2[1] + dt * rpm2[partner])
        p.acc_sat_s = keep * p.acc_sat_s + (dt if c[p.weak] >= self.config.outputs_saturation else 0.0)

    def _estimate(self, p: _Pair) -> OutputsEstimate:
        """Solve the thrust balance on the averaged squared speeds (see the module doc)."""
        assert p.weak is not None
        sign = 1.0 if p.weak == p.a else -1.0
        weak_rpm2, partner_rpm2 = (x / p.acc_s for x in p.acc_rpm2)
        cap_rpm2 = max(0.0, partner_rpm2 + sign * self.span * p.trim)
        lo = math.sqrt(cap_rpm2) / self.vehicle.max_rpm
        hi = min(1.0, math.sqrt(cap_rpm2 / weak_rpm2))
        saturated = p.acc_sat_s >= _SATURATED_SHARE * p.acc_s
        return OutputsEstimate(lo if saturated else None, lo, hi, saturated)

    def any_degraded(self) -> bool:
        return any(p.weak is not None for p in self.pairs)

    def samples_to_trip(self, interval_s: float) -> float:
        """The fewest actuator samples, ``interval_s`` apart, before a pair can trip (inf: motors stopped; 1 once
        one has). A sample replaces ``interval_s`` of the window: a pair's mean difference (commands in [0, 1],
        so a difference in [-1, 1]) moves by at most ``2 interval_s`` over the window's length (at least
        ``0.8 outputs_window_s`` while stepping), and the trim only learns towards it."""
        if self.any_degraded() or self._margin <= 0.0:
            return 1.0
        per_sample = 2.0 * interval_s / (0.8 * self.config.outputs_window_s)
        return math.inf if math.isinf(self._margin) else math.floor(self._margin / per_sample) + 1.0

    def view(self, i: int) -> OutputsView:
        for p in self.pairs:
            if p.weak == i:
                conf = 0.6 if p.latched is not None and p.latched.saturated else 0.4
                return OutputsView("degraded", p.latched, conf, p.onset_s, p.detected_s)
        if self.flying_s <= 0.0 or self.total_s <= 0.0 or not any(i in (p.a, p.b) for p in self.pairs):
            return OutputsView("none", None, 0.0, None, None)
        # balanced at its command: the motor gives what its partner does, so it reaches about that speed
        if self._reached is None:  # every motor's at once, until the next sample
            mean = [s / self.total_s for s in self.sum]
            self._reached = (rpm_from_command(mean, self.vehicle) / self.vehicle.max_rpm).tolist()
        lo = self._reached[i]
        conf = 0.3 * (1.0 - math.exp(-self.flying_s / 5.0))
        return OutputsView("healthy", OutputsEstimate(None, lo, 1.0, False), conf, None, None)
