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
from typing import Literal

import numpy as np
import numpy.typing as npt

from companion.detect.config import DetectorConfig
from companion.detect.samples import ActuatorSample, EscSample
from companion.model.motor import DegradationLaw, lag_step, rpm_from_command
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


@dataclass
class _Snapshot:
    t_s: float
    w: FloatArray  # (n, G) lag states of the cap hypotheses; the last column is the healthy model
    target: FloatArray  # (n, G) their held targets
    running: npt.NDArray[np.bool_]  # (n,)


@dataclass(frozen=True)
class _Evidence:
    """One ESC sample of one motor: measured rpm, its sigma and every hypothesis' standing prediction."""

    t_s: float
    rpm: float
    sigma: float
    pred: FloatArray  # (2G,)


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

    flags: deque[bool]
    history: deque[_Evidence]  # to restart L at the onset
    state: RpmState = "none"
    sudden: _Sudden | None = None  # the spin-down correction of the hypotheses after a trip
    latched: Estimate | None = None
    peak_glr: float = 0.0
    onset_s: float | None = None
    detected_s: float | None = None


class RpmEvidence:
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
        self.L = np.zeros((n_motors, 2 * self.g))
        self.C = np.zeros((n_motors, 2 * self.g))
        self.C_start = np.full((n_motors, 2 * self.g), math.nan)
        self.degraded_candidates = self.e_all < config.degraded_below
        self.n_eff = np.zeros(n_motors)
        self.t_last = np.full(n_motors, math.nan)
        self.running_since = np.full(n_motors, math.nan)
        self.snapshots: deque[_Snapshot] = deque(maxlen=_SNAPSHOTS)
        self.tracks = [_Track(flags=deque(maxlen=config.debounce_n), history=deque()) for _ in range(n_motors)]
        self._lag_gain = config.lag_uncertainty_frac + config.timing_jitter_s / vehicle.motor_time_constant_s

    # ---- inputs ---------------------------------------------------------------------------------------------

    def on_actuators(self, sample: ActuatorSample) -> None:
        t = sample.t_s
        last = self.snapshots[-1] if self.snapshots else None
        if last is not None and t <= last.t_s:
            return  # the lag model cannot be rewound; the adapter already orders each stream
        c = np.array(sample.commands[: self.n], dtype=np.float64)
        running = np.array(sample.running[: self.n], dtype=bool) & ~np.isnan(c)
        target = np.where(running, rpm_from_command(np.nan_to_num(c), self.vehicle), 0.0)
        w = np.zeros((self.n, self.g)) if last is None else lag_step(last.w, last.target, t - last.t_s, self.vehicle)
        self.snapshots.append(_Snapshot(t, w, np.minimum(target[:, None], self.caps[None, :]), running))
        started = running & np.isnan(self.running_since)
        self.running_since[started] = t
        self.running_since[~running] = math.nan

    def on_esc(self, sample: EscSample) -> None:
        cfg = self.config
        t = sample.t_s
        snap = next((s for s in reversed(self.snapshots) if s.t_s <= t), None)
        if snap is None or t - snap.t_s > cfg.actuator_timeout_s:
            return
        m = np.full(self.n, math.nan)
        for k, rpm in enumerate(sample.rpm):
            if 0 <= sample.index + k < self.n:
                m[sample.index + k] = rpm
        use = ~np.isnan(m) & snap.running & (t - self.running_since >= cfg.arm_grace_s)
        if not use.any():
            return
        w = lag_step(snap.w, snap.target, t - snap.t_s, self.vehicle)
        w_h = w[:, -1]
        pred = np.concatenate([w, self.e_grid[None, :] * w_h[:, None]], axis=1)
        gap = np.abs(snap.target[:, -1] - w_h)
        sigma = np.sqrt((cfg.rpm_noise_frac * m) ** 2 + cfg.rpm_noise_abs_rpm**2 + (self._lag_gain * gap) ** 2)
        ell = self._truncated((m[:, None] - pred) / sigma[:, None])
        for k, tr in enumerate(self.tracks):
            if tr.sudden is not None:
                ell[k] = self._score(t, float(m[k]), float(sigma[k]), pred[k], tr.sudden)
        lam = np.exp(-np.maximum(np.nan_to_num(t - self.t_last[use], nan=np.inf), 0.0) / cfg.memory_s)
        self.L[use] = lam[:, None] * self.L[use] + ell[use]
        self.n_eff[use] = lam * self.n_eff[use] + 1.0
        self.t_last[use] = t
        c_new = self.C[use] + (ell[use, self.healthy : self.healthy + 1] - ell[use]) - cfg.cusum_drift
        # a run starts at the first sample that lifts C above one sample's worth of noise; cap hypotheses
        # above the motor's speed score exactly like "healthy", so C can rest at a small value for long
        start = self.C_start[use]
        start = np.where(c_new <= cfg.sample_deficit, math.nan, np.where(np.isnan(start), t, start))
        self.C_start[use] = start
        self.C[use] = np.maximum(c_new, 0.0)
        for i in np.flatnonzero(use):
            self.tracks[i].history.append(_Evidence(t, float(m[i]), float(sigma[i]), pred[i].copy()))
            self._step(int(i), t, ell[i])

    def _truncated(self, r: FloatArray) -> FloatArray:
        return np.asarray(0.5 * np.minimum(r * r, self.config.residual_clip**2), dtype=np.float64)

    def _score(self, t: float, rpm: float, sigma: float, pred: FloatArray, sudden: _Sudden | None) -> FloatArray:
        """Every hypothesis' score for one sample of one motor; with a sudden fault, its rotor's spin-down from
        the healthy speed at the onset (whose lag uncertainty widens sigma while it lasts)."""
        if sudden is None:
            return self._truncated((rpm - pred) / sigma)
        corr = sudden.correction(t, self.vehicle.motor_time_constant_s)
        return self._truncated((rpm - pred - corr) / np.sqrt(sigma**2 + (self._lag_gain * corr) ** 2))

    # ---- per-motor state machine ------------------------------------------------------------------------

    def _step(self, i: int, t: float, ell: FloatArray) -> None:
        cfg = self.config
        tr = self.tracks[i]
        deg = self.degraded_candidates
        tr.flags.append(bool(ell[self.healthy] - ell[deg].min() > cfg.sample_deficit))
        while tr.history and t - tr.history[0].t_s > cfg.history_s:
            tr.history.popleft()
        if tr.sudden is not None and t - tr.sudden.t0_s > 10.0 * self.vehicle.motor_time_constant_s:
            tr.sudden = None  # the spin-down is over: the standing hypotheses hold again
        if tr.state != "degraded":
            tr.state = "healthy"
            cusum = np.where(deg, self.C[i], 0.0)
            j = int(np.argmax(cusum))
            if cusum[j] <= cfg.glr_on or sum(tr.flags) < cfg.debounce_k:
                return
            onset = float(self.C_start[i, j])
            sudden = self._sudden_at(i, onset)
            row, n_eff = self._likelihood_since(i, t, onset, sudden)
            est = self._estimate(row)
            if est.hi < cfg.degraded_below:
                self.L[i], self.n_eff[i] = row, n_eff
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

    def _sudden_at(self, i: int, onset_s: float) -> _Sudden | None:
        """The fault struck after the last sample before the onset, where the rotor still ran at the healthy
        speed: every hypothesis starts from there (scoring against hypotheses that had always been degraded
        reads the rotor's spin-down, a few lags long, as a milder fault)."""
        last = next((ev for ev in reversed(self.tracks[i].history) if ev.t_s < onset_s), None)
        if last is None:
            return None
        return _Sudden(last.t_s, last.pred[self.healthy] - last.pred)

    def _likelihood_since(
        self, i: int, t: float, onset_s: float, sudden: _Sudden | None
    ) -> tuple[FloatArray, float]:
        """L and n_eff from the evidence since the onset only (pre-fault data fit "healthy", not the fault)."""
        since = [ev for ev in self.tracks[i].history if ev.t_s >= onset_s]
        w = np.exp(-(t - np.array([ev.t_s for ev in since])) / self.config.memory_s)
        ell = np.array([self._score(ev.t_s, ev.rpm, ev.sigma, ev.pred, sudden) for ev in since])
        return w @ ell, float(w.sum())

    def _clear(self, i: int, t: float, why: str) -> None:
        tr = self.tracks[i]
        logger.info("motor %d: rpm evidence clears at %.3f s (%s)", i + 1, t, why)
        tr.state, tr.latched, tr.peak_glr, tr.onset_s, tr.detected_s = "healthy", None, 0.0, None, None
        tr.sudden = None
        self.C[i] = 0.0

    # ---- outputs --------------------------------------------------------------------------------------------

    def estimate(self, i: int) -> Estimate:
        return self._estimate(self.L[i])

    def _estimate(self, row: FloatArray) -> Estimate:
        cfg = self.config
        dl = row - row.min()
        inside = dl <= cfg.interval_delta
        j = int(np.argmin(row))
        law = _LAWS[j // self.g]
        k = j % self.g
        e, sigma = float(self.e_grid[k]), cfg.e_step / math.sqrt(12.0)
        if 0 < k < self.g - 1:
            lm, l0, lp = row[j - 1], row[j], row[j + 1]
            curv = lm - 2.0 * l0 + lp
            if curv > 1e-9:
                e += cfg.e_step * float(np.clip(0.5 * (lm - lp) / curv, -0.5, 0.5))
                sigma = max(sigma, cfg.e_step / math.sqrt(curv))
        half = 0.5 * cfg.e_step  # the grid's own resolution
        return Estimate(
            e=e,
            law=law,
            lo=max(0.0, float(self.e_all[inside].min()) - half),
            hi=min(1.0, float(self.e_all[inside].max()) + half),
            sigma=sigma,
            measured=not bool(inside[self.healthy]),
            index=j,
        )

    def view(self, i: int) -> RpmView:
        tr = self.tracks[i]
        if tr.state == "none":
            return RpmView("none", None, 0.0, None, None)
        if tr.state == "degraded":
            conf = 1.0 - math.exp(-tr.peak_glr / self.config.glr_on)
            return RpmView("degraded", tr.latched, conf, tr.onset_s, tr.detected_s)
        return RpmView("healthy", self.estimate(i), 1.0 - math.exp(-self.n_eff[i] / 10.0), None, None)
