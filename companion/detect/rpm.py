"""rpm evidence: ESC-measured rotor speed against what the commanded outputs should give.

Model. Between actuator samples the command is held (zero-order hold, as PX4's output is). A healthy motor i
reaches ``w*(c) = rpm_from_command(c)`` (the profile's curve) through a first-order lag with the profile's time
constant (:func:`companion.model.motor.lag_step`, exact for a held command). A degraded motor follows
one of the two laws of :mod:`companion.model.motor`:

- ``scale`` e: ``w = e * w*`` at any command. The lag is linear, so the lagged prediction is ``e`` times the
  healthy lagged one: visible at any command, ``e`` is measured directly.
- ``cap`` e: ``w = min(w*, e * max_rpm)``, lagged. Identical to healthy until ``w*`` exceeds the cap, so a
  capped motor is only *measurable* when it is asked for more than its cap. Before that the data say only
  ``e >= (highest speed reached) / max_rpm``: a lower bound, reported as such.

Estimator. A grid of hypotheses (law, e) with e in [0, 1] (``e_step``); e = 1 is "healthy". Every hypothesis
keeps its own lagged prediction (one lag state per cap value; scale needs none). Each ESC sample scores every
hypothesis with the truncated squared residual ``l = min(r^2, clip^2) / 2`` (r = residual / sigma, sigma from rpm
noise, lag and timing uncertainty). Truncation bounds what one sample can add to any statistic, so one glitch
never trips the detector and outliers do not move the estimate.

- detection (a fault is a CHANGE, so a change test, not a fit over the whole memory): one CUSUM per
  hypothesis below ``degraded_below``, ``C_j = max(0, C_j + l_healthy - l_j - cusum_drift)``. The drift matters:
  a cap just above the motor's current speed can never score worse than "healthy" there, so without it a
  slightly-off motor curve would let that hypothesis creep up forever. It trips when some ``C_j`` exceeds
  ``glr_on`` and ``debounce_k`` of the last ``debounce_n`` samples each favour a degraded hypothesis by
  ``sample_deficit``. The winning CUSUM's run started at the change point: that is ``onset_s``, the first sample
  showing the deficit (within one sample interval plus the motor lag after the fault became observable).
- estimate: from the discounted negative log-likelihood ``L_j`` (forgetting time ``memory_s``; restarted from the
  evidence history at the onset when a fault trips, so pre-fault data do not pull it): the best hypothesis
  (refined by a parabola on the grid), sigma from the curvature of ``L``, and the interval
  ``{L - min L <= interval_delta}`` over both laws (it holds the law ambiguity of a single operating point,
  where a cap at the measured speed and a scale at the measured ratio fit alike). If "healthy" is inside the
  interval only its lower end means anything: ``bound_kind = lower_bound``.
- hysteresis: once degraded, the estimate is latched while the motor is not observable (a capped motor asked
  for less than its cap), updated whenever it is measured again, and cleared only by data that reject it
  (the motor reaches well above the latched estimate) or by a measurement above ``degraded_below``.

Sudden faults: the standing hypotheses assume the degradation has been there for a while, so the rotor's
own spin-down right after a sudden fault (a few motor lags) would read as a milder fault. When a fault trips,
the evidence since the onset is re-scored with every hypothesis' rotor starting from the healthy speed at the
last sample before the onset (exact: the lag is linear in its state, so that start adds a decaying offset
``(w_healthy - w_j) * exp(-dt / tau)`` to hypothesis j's standing prediction), and new samples keep that
correction until it has died out. The interval reported at the trip then holds the true limit.

Limits: rpm is compared with the last command, so outputs should stream at least as fast as ESC. The curve must
be right to a few %: a motor whose rpm is off the profile by more than ``1 - degraded_below``
reads as degraded.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from companion.detect.config import DetectorConfig
from companion.detect.samples import ActuatorSample, EscSample
from companion.model.motor import DegradationLaw, lag_step
from companion.profile import Vehicle

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
RpmState = Literal["none", "healthy", "degraded"]
_LAWS: tuple[DegradationLaw, DegradationLaw] = ("cap", "scale")
_SNAPSHOTS = 32  # actuator snapshots kept for ESC samples that arrive slightly out of order


@dataclass(frozen=True)
class Estimate:
    """What the likelihood says about one motor."""

    e: float  # best hypothesis, refined
    law: DegradationLaw
    lo: float
    hi: float
    sigma: float
    measured: bool  # "healthy" is outside the interval
    index: int  # grid index of the best hypothesis


@dataclass(frozen=True)
class RpmView:
    state: RpmState
    estimate: Estimate | None  # current (healthy) or latched (degraded)
    confidence: float
    onset_s: float | None
    detected_s: float | None


class _Snapshot(NamedTuple):
    t_s: float
    w: FloatArray  # (n, G) lag states of the cap hypotheses; the last column is the healthy model
    target: FloatArray  # (n, G) their held targets
    target_healthy: tuple[float, ...]  # the last column, as floats
    running: tuple[bool, ...]


class _Evidence(NamedTuple):
    """One ESC sample of all motors: measured rpm, its sigma and every hypothesis' standing prediction."""

    t_s: float
    rpm: tuple[float, ...]
    sigma: tuple[float, ...]
    pred: FloatArray  # (n, 2G)
    used: tuple[bool, ...]  # the motors this sample was evidence for


@dataclass(frozen=True)
class _Sudden:
    """A fault that struck at ``t0_s``: each hypothesis' rotor started from the healthy speed there, so its
    prediction is the standing one plus ``offset * exp(-(t - t0) / tau)`` (the lag is linear in its state)."""

    t0_s: float
    offset: FloatArray  # (2G,) rpm

    def correction(self, t_s: float, tau_s: float) -> FloatArray:
        return np.asarray(self.offset * math.exp(-max(t_s - self.t0_s, 0.0) / tau_s), dtype=np.float64)


@dataclass
class _Track:
    """Per-motor detection state."""

    flags: deque[FloatArray]  # the scores of the last debounce_n samples (row: the motor)
    state: RpmState = "none"
    sudden: _Sudden | None = None  # the spin-down correction of the hypotheses after a trip
    latched: Estimate | None = None
    peak_glr: float = 0.0
    onset_s: float | None = None
    detected_s: float | None = None


class RpmEvidence:
    """The estimator of the module doc. Every hypothesis of every motor is one column of an (n, 2G) array and one
    sample updates them all with a fixed handful of array operations; per-motor Python work is a few scalars."""

    def __init__(self, vehicle: Vehicle, config: DetectorConfig, n_motors: int) -> None:
        self.vehicle = vehicle
        self.config = config
        self.n = n_motors
        g = round(1.0 / config.e_step)
        self.e_grid = np.linspace(0.0, 1.0, g + 1)
        self.g = self.e_grid.size
        self.e_all = np.concatenate([self.e_grid, self.e_grid])  # cap block, then scale block
        self.healthy = self.g - 1  # cap at 1.0
        self.caps = self.e_grid * vehicle.max_rpm
        self._max_cap_rpm = float(self.caps[-1])
        self.L = np.zeros((n_motors, 2 * self.g))
        self.C = np.zeros((n_motors, 2 * self.g))
        self.C_start = np.full((n_motors, 2 * self.g), math.nan)
        self.degraded_candidates = self.e_all < config.degraded_below
        self.n_eff = [0.0] * n_motors
        self.t_last = [-math.inf] * n_motors  # never: no memory to discount
        self.running_since = [math.nan] * n_motors
        self.snapshots: deque[_Snapshot] = deque(maxlen=_SNAPSHOTS)
        self.history: deque[_Evidence] = deque()  # to restart L at the onset
        self.tracks = [_Track(flags=deque(maxlen=config.debounce_n)) for _ in range(n_motors)]
        self._lag_gain = config.lag_uncertainty_frac + config.timing_jitter_s / vehicle.motor_time_constant_s
        self._estimates: list[Estimate] | None = None  # of every motor's L, until L changes
        self._peaks = [0.0] * n_motors  # each motor's largest CUSUM after its last sample

    # ---- inputs ---------------------------------------------------------------------------------------------

    def on_actuators(self, sample: ActuatorSample, speeds: tuple[float, ...]) -> None:
        """``speeds``: each command's healthy steady-state rpm (:func:`~companion.model.motor.rpm_from_command`
        of the commands, NaN read as 0)."""
        t = sample.t_s
        last = self.snapshots[-1] if self.snapshots else None
        if last is not None and t <= last.t_s:
            return  # the lag model cannot be rewound; the adapter already orders each stream
        n = self.n
        running = tuple(r and not math.isnan(c) for c, r in zip(sample.commands[:n], sample.running[:n], strict=True))
        healthy = tuple(s if r else 0.0 for s, r in zip(speeds[:n], running, strict=True))
        target = np.minimum(np.array(healthy)[:, None], self.caps)
        w = np.zeros((n, self.g)) if last is None else lag_step(last.w, last.target, t - last.t_s, self.vehicle)
        # the last column is the healthy model (cap 1.0: max_rpm, which no healthy target exceeds)
        self.snapshots.append(_Snapshot(t, w, target, tuple(min(x, self._max_cap_rpm) for x in healthy), running))
        since = self.running_since
        for i in range(n):
            if not running[i]:
                since[i] = math.nan
            elif math.isnan(since[i]):
                since[i] = t

    def on_esc(self, sample: EscSample) -> None:
        cfg = self.config
        t = sample.t_s
        snap = next((s for s in reversed(self.snapshots) if s.t_s <= t), None)
        if snap is None or t - snap.t_s > cfg.actuator_timeout_s:
            return
        n = self.n
        m = [math.nan] * n
        for k, rpm in enumerate(sample.rpm):
            if 0 <= sample.index + k < n:
                m[sample.index + k] = rpm
        grace, since = cfg.arm_grace_s, self.running_since
        # NaN compares False: no rpm, or not running (running_since NaN)
        used = tuple(snap.running[i] and not math.isnan(m[i]) and t - since[i] >= grace for i in range(n))
        motors = [i for i in range(n) if used[i]]
        if not motors:
            return
        # a few array operations on (n, 2G) per sample: this runs at the ESC rate for as long as the service does
        w = lag_step(snap.w, snap.target, t - snap.t_s, self.vehicle)
        pred = np.concatenate((w, self.e_grid * w[:, -1:]), axis=1)
        sigma, lam = [], []
        noise_abs2, lag_gain, t_last = cfg.rpm_noise_abs_rpm**2, self._lag_gain, self.t_last
        for i, (rpm, target, speed) in enumerate(zip(m, snap.target_healthy, w[:, -1].tolist(), strict=True)):
            noise, lag = cfg.rpm_noise_frac * rpm, lag_gain * abs(target - speed)
            sigma.append(math.sqrt(noise * noise + noise_abs2 + lag * lag))
            lam.append(math.exp(-max(t - t_last[i], 0.0) / cfg.memory_s))  # never seen: 0
        m_col, sigma_col, lam_col = np.array((m, sigma, lam))[:, :, None]
        ell = self._truncated((m_col - pred) / sigma_col)
        for i in motors:
            sudden = self.tracks[i].sudden
            if sudden is not None:
                ell[i] = self._score(t, m[i], sigma[i], pred[i], sudden)
        if len(motors) == n:  # the common case: every row, in place
            likelihood, cusum, start = self.L, self.C, self.C_start
            likelihood *= lam_col
            likelihood += ell
            cusum += ell[:, self.healthy : self.healthy + 1] - ell
        else:  # the motors this sample is evidence for: copies, written back
            rows = np.array(motors)
            ell_u = ell[rows]
            likelihood, cusum, start = self.L[rows], self.C[rows], self.C_start[rows]
            likelihood *= lam_col[rows]
            likelihood += ell_u
            cusum += ell_u[:, self.healthy : self.healthy + 1] - ell_u
        self._estimates = None
        cusum -= cfg.cusum_drift
        # a run starts at the first sample that lifts C above one sample's worth of noise; cap hypotheses
        # above the motor's speed score exactly like "healthy", so C can rest at a small value for long
        quiet = cusum <= cfg.sample_deficit
        np.copyto(start, t, where=np.isnan(start))
        np.copyto(start, math.nan, where=quiet)
        np.maximum(cusum, 0.0, out=cusum)
        if len(motors) < n:
            self.L[rows], self.C[rows], self.C_start[rows] = likelihood, cusum, start
        history = self.history
        history.append(_Evidence(t, tuple(m), tuple(sigma), pred, used))
        while t - history[0].t_s > cfg.history_s:
            history.popleft()
        # the largest CUSUM of any hypothesis bounds that of the degraded ones: most samples stop there
        for i, peak in zip(motors, cusum.max(axis=1).tolist(), strict=True):
            self._peaks[i] = peak
            self.n_eff[i] = lam[i] * self.n_eff[i] + 1.0
            t_last[i] = t
            self._step(i, t, ell, peak)

    def _truncated(self, r: FloatArray) -> FloatArray:
        """``min(r^2, clip^2) / 2``, in place (``r`` is a temporary)."""
        np.multiply(r, r, out=r)
        np.minimum(r, self.config.residual_clip**2, out=r)
        r *= 0.5
        return r

    def _score(self, t: float, rpm: float, sigma: float, pred: FloatArray, sudden: _Sudden | None) -> FloatArray:
        """Every hypothesis' score for one sample of one motor; with a sudden fault, its rotor's spin-down from
        the healthy speed at the onset (whose lag uncertainty widens sigma while it lasts)."""
        if sudden is None:
            return self._truncated((rpm - pred) / sigma)
        corr = sudden.correction(t, self.vehicle.motor_time_constant_s)
        return self._truncated((rpm - pred - corr) / np.sqrt(sigma**2 + (self._lag_gain * corr) ** 2))

    # ---- per-motor state machine ------------------------------------------------------------------------

    def _step(self, i: int, t: float, ell: FloatArray, peak: float) -> None:
        """One sample of motor ``i``: ``ell`` the sample's scores (row i), ``peak`` motor i's largest CUSUM."""
        cfg = self.config
        tr = self.tracks[i]
        tr.flags.append(ell)
        if tr.sudden is not None and t - tr.sudden.t0_s > 10.0 * self.vehicle.motor_time_constant_s:
            tr.sudden = None  # the spin-down is over: the standing hypotheses hold again
        if tr.state != "degraded":
            tr.state = "healthy"
            if peak <= cfg.glr_on:
                return
            cusum = np.where(self.degraded_candidates, self.C[i], 0.0)
            j = int(np.argmax(cusum))
            if cusum[j] <= cfg.glr_on or self._favouring(i) < cfg.debounce_k:
                return
            onset = float(self.C_start[i, j])
            sudden = self._sudden_at(i, onset)
            row, n_eff = self._likelihood_since(i, t, onset, sudden)
            est = self._estimate(row)
            if est.hi < cfg.degraded_below:
                self.L[i], self.n_eff[i] = row, n_eff
                self._estimates = None
                tr.state, tr.latched, tr.onset_s, tr.detected_s = "degraded", est, onset, t
                tr.sudden = sudden
                tr.peak_glr = float(cusum[j])
                logger.info(
                    "motor %d: rpm evidence trips at %.3f s: e=%.3f (%s), onset %.3f s", i + 1, t, est.e, est.law, onset
                )
            return
        row = self.L[i]
        est = self.estimate(i)
        if est.measured:
            tr.latched = est
            tr.peak_glr = max(tr.peak_glr, float(row[self.healthy] - row.min()))
            if est.lo > cfg.degraded_below:
                self._clear(i, t, "measured above the threshold")
        elif tr.latched is not None and row[tr.latched.index] - row[self.healthy] > cfg.glr_on:
            self._clear(i, t, "reached well above its latched limit")

    def _favouring(self, i: int) -> int:
        """How many of motor i's last ``debounce_n`` samples favour a degraded hypothesis by ``sample_deficit``."""
        deg, h, deficit = self.degraded_candidates, self.healthy, self.config.sample_deficit
        return sum(bool(ell[i, h] - ell[i, deg].min() > deficit) for ell in self.tracks[i].flags)

    def _sudden_at(self, i: int, onset_s: float) -> _Sudden | None:
        """The fault struck after the last sample before the onset, where the rotor still ran at the healthy
        speed: every hypothesis starts from there (scoring against hypotheses that had always been degraded
        reads the rotor's spin-down, a few lags long, as a milder fault)."""
        last = next((ev for ev in reversed(self.history) if ev.used[i] and ev.t_s < onset_s), None)
        if last is None:
            return None
        return _Sudden(last.t_s, last.pred[i, self.healthy] - last.pred[i])

    def _likelihood_since(
        self, i: int, t: float, onset_s: float, sudden: _Sudden | None
    ) -> tuple[FloatArray, float]:
        """L and n_eff from the evidence since the onset only (pre-fault data fit "healthy", not the fault)."""
        since = [ev for ev in self.history if ev.used[i] and ev.t_s >= onset_s]
        w = np.exp(-(t - np.array([ev.t_s for ev in since])) / self.config.memory_s)
        ell = np.array([self._score(ev.t_s, ev.rpm[i], ev.sigma[i], ev.pred[i], sudden) for ev in since])
        return w @ ell, float(w.sum())

    def _clear(self, i: int, t: float, why: str) -> None:
        tr = self.tracks[i]
        logger.info("motor %d: rpm evidence clears at %.3f s (%s)", i + 1, t, why)
        tr.state, tr.latched, tr.peak_glr, tr.onset_s, tr.detected_s = "healthy", None, 0.0, None, None
        tr.sudden = None
        self.C[i] = 0.0

    # ---- outputs --------------------------------------------------------------------------------------------

    def estimate(self, i: int) -> Estimate:
        if self._estimates is None:
            self._estimates = self._estimate_rows(self.L)
        return self._estimates[i]

    def _estimate(self, row: FloatArray) -> Estimate:
        return self._estimate_rows(row[None, :])[0]

    def _estimate_rows(self, rows: FloatArray) -> list[Estimate]:
        """The estimate of each row of negative log-likelihoods (m, 2G), all rows at once."""
        cfg = self.config
        g = self.g
        inside = rows - rows.min(axis=1)[:, None] <= cfg.interval_delta
        lo = np.where(inside, self.e_all, math.inf).min(axis=1).tolist()
        hi = np.where(inside, self.e_all, -math.inf).max(axis=1).tolist()
        measured = (~inside[:, self.healthy]).tolist()
        half = 0.5 * cfg.e_step  # the grid's own resolution
        out = []
        for r, j in enumerate(rows.argmin(axis=1).tolist()):
            k = j % g
            e, sigma = float(self.e_grid[k]), cfg.e_step / math.sqrt(12.0)
            if 0 < k < g - 1:
                lm, l0, lp = rows[r, j - 1 : j + 2].tolist()
                curv = lm - 2.0 * l0 + lp
                if curv > 1e-9:
                    e += cfg.e_step * min(max(0.5 * (lm - lp) / curv, -0.5), 0.5)
                    sigma = max(sigma, cfg.e_step / math.sqrt(curv))
            out.append(Estimate(e, _LAWS[j // g], max(0.0, lo[r] - half), min(1.0, hi[r] + half), sigma,
                                measured[r], j))
        return out

    def any_degraded(self) -> bool:
        return any(tr.state == "degraded" for tr in self.tracks)

    def samples_to_trip(self) -> float:
        """The fewest ESC samples before any motor can trip (inf: never; 1 once one has): the winning CUSUM must
        pass ``glr_on``, and one sample adds at most ``residual_clip^2 / 2 - cusum_drift`` to it."""
        cfg = self.config
        per_sample = cfg.residual_clip**2 / 2.0 - cfg.cusum_drift
        peak = max(self._peaks)
        if self.any_degraded() or not peak < cfg.glr_on:  # (a NaN peak: as if it could trip now)
            return 1.0
        if per_sample <= 0.0:
            return math.inf
        return math.floor((cfg.glr_on - peak) / per_sample) + 1.0

    def view(self, i: int) -> RpmView:
        tr = self.tracks[i]
        if tr.state == "none":
            return RpmView("none", None, 0.0, None, None)
        if tr.state == "degraded":
            conf = 1.0 - math.exp(-tr.peak_glr / self.config.glr_on)
            return RpmView("degraded", tr.latched, conf, tr.onset_s, tr.detected_s)
        return RpmView("healthy", self.estimate(i), 1.0 - math.exp(-self.n_eff[i] / 10.0), None, None)
