"""The degraded-motor detector: pure, replayable, fed timestamped samples, asked for reports.

    det = MotorDetector(vehicle, DetectorConfig())
    det.update_actuators(sample); det.update_esc(sample); det.update_esc_info(sample)   # any order, as they come
    report = det.report(now_s)

No clock is read and nothing is awaited: the same samples give the same reports, live or replayed.

Evidence paths (each documented in its module) and how a motor's report combines them, strongest first:

1. ``esc_info`` (ESC_INFO): failure flags (``esc_failure_mask``) or an offline ESC in ``esc_info_debounce``
   consecutive reports -> **failed**; cleared by ``esc_info_clear`` clean reports.
2. ``rpm`` (:mod:`companion.detect.rpm`): ESC rpm against the lagged curve -> **degraded** (or **failed** when
   even the interval's top is below ``failed_below``) with a measured e or a latched estimate.
3. ``outputs`` (:mod:`companion.detect.outputs`): PX4 compensating one motor -> **degraded**, lower confidence,
   when the motor has no fresh rpm evidence (fresh rpm that fits the curve outranks it: the outputs' inference
   assumes the vehicle is under attitude control); when rpm also trips for the motor it corroborates
   (confidence combined).
4. otherwise **healthy** from whichever path has data; with no data at all, **unknown**.

``stale``: once ESC telemetry has been seen, a motor with no valid rpm for ``stale_s`` (and all motors when the
outputs stop for ``stale_s``) is never reported healthy: a healthy verdict becomes **unknown**; a degraded or
failed one is kept (it is still not healthy) at half confidence.

Per motor the report gives ``e_estimate`` (None unless measured), ``e_lower_bound`` / ``e_upper_bound``,
``sigma``, ``bound_kind`` (``measured`` or ``lower_bound``), the best-fitting law, ``confidence`` in [0, 1],
``onset_s`` / ``detected_s`` and the evidence used.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Literal

from companion.detect.config import DetectorConfig
from companion.detect.outputs import OutputsEvidence, OutputsView
from companion.detect.rpm import RpmEvidence, RpmView
from companion.detect.samples import ActuatorSample, EscInfoSample, EscSample, Sample
from companion.errors import InputError
from companion.model.motor import DegradationLaw, rpm_from_command_float
from companion.profile import Vehicle

logger = logging.getLogger(__name__)

MotorKind = Literal["healthy", "degraded", "failed", "unknown"]
BoundKind = Literal["measured", "lower_bound"]
Evidence = Literal["rpm", "outputs", "esc_info", "stale"]
EVIDENCE_ORDER: tuple[Evidence, ...] = ("rpm", "outputs", "esc_info", "stale")
_ESC_INFO_CONFIDENCE = 0.9


@dataclass(frozen=True)
class MotorReport:
    motor: int  # 1-based, PX4 order
    kind: MotorKind
    e_estimate: float | None
    e_lower_bound: float
    e_upper_bound: float
    sigma: float | None
    bound_kind: BoundKind
    law: DegradationLaw | None
    confidence: float
    onset_s: float | None
    detected_s: float | None
    evidence: tuple[Evidence, ...]

    @property
    def limit_estimate(self) -> float:
        """The fraction of max rotor speed to plan with: 1.0 if healthy, else the estimate or the lower bound."""
        if self.kind == "healthy":
            return 1.0
        return self.e_estimate if self.e_estimate is not None else self.e_lower_bound

    def to_dict(self) -> dict[str, object]:
        return {
            "motor": self.motor,
            "kind": self.kind,
            "e_estimate": _round(self.e_estimate),
            "e_lower_bound": _round(self.e_lower_bound),
            "e_upper_bound": _round(self.e_upper_bound),
            "sigma": _round(self.sigma),
            "bound_kind": self.bound_kind,
            "law": self.law,
            "confidence": _round(self.confidence),
            "onset_s": _round(self.onset_s),
            "detected_s": _round(self.detected_s),
            "evidence": list(self.evidence),
        }


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 4)


@dataclass(frozen=True)
class DetectionReport:
    t_s: float
    motors: tuple[MotorReport, ...]

    @property
    def degraded_motors(self) -> tuple[int, ...]:
        """1-based numbers of the motors reported degraded or failed."""
        return tuple(m.motor for m in self.motors if m.kind in ("degraded", "failed"))

    @property
    def motor_limits_estimate(self) -> tuple[float, ...]:
        return tuple(m.limit_estimate for m in self.motors)

    @property
    def any_fault(self) -> bool:
        return bool(self.degraded_motors)

    @property
    def evidence(self) -> tuple[Evidence, ...]:
        used = {e for m in self.motors for e in m.evidence}
        return tuple(e for e in EVIDENCE_ORDER if e in used)

    def to_dict(self) -> dict[str, object]:
        return {
            "t_s": _round(self.t_s),
            "degraded_motors": list(self.degraded_motors),
            "motor_limits_estimate": [_round(x) for x in self.motor_limits_estimate],
            "any_fault": self.any_fault,
            "evidence": list(self.evidence),
            "motors": [m.to_dict() for m in self.motors],
        }


@dataclass
class _EscHealth:
    """ESC_INFO verdict for one ESC, debounced both ways."""

    bad_run: int = 0
    good_run: int = 0
    failed: bool = False
    first_bad_s: float | None = None
    failed_s: float | None = None


class MotorDetector:
    """Per-motor degradation detector for one vehicle (see the module docstring)."""

    def __init__(self, vehicle: Vehicle, config: DetectorConfig | None = None) -> None:
        self.vehicle = vehicle
        self.config = config or DetectorConfig()
        self.n = len(vehicle.motor_xy_flu_m)
        self._rpm = RpmEvidence(vehicle, self.config, self.n)
        self._outputs = OutputsEvidence(vehicle, self.config, self.n)
        self._esc = [_EscHealth() for _ in range(self.n)]
        self._last_rpm_s = [math.nan] * self.n
        self._esc_seen = False
        self._last_actuators_s = math.nan

    # ---- inputs ---------------------------------------------------------------------------------------------

    def update(self, sample: Sample) -> None:
        """Dispatch any sample (what a replay does)."""
        if isinstance(sample, ActuatorSample):
            self.update_actuators(sample)
        elif isinstance(sample, EscSample):
            self.update_esc(sample)
        else:
            self.update_esc_info(sample)

    def update_actuators(self, sample: ActuatorSample) -> tuple[float, ...]:
        """Returns each command's healthy steady-state speed [rpm] (NaN read as 0), for callers that need it too."""
        if len(sample.commands) < self.n or len(sample.running) < self.n:
            raise InputError(f"actuator sample has {len(sample.commands)} outputs, the vehicle {self.n} motors")
        self._last_actuators_s = sample.t_s
        # each command's healthy speed, once for both paths (a stopped or unknown output: the idle speed)
        v = self.vehicle
        speeds = tuple(rpm_from_command_float(0.0 if math.isnan(c) else c, v) for c in sample.commands)
        if self.config.use_rpm:
            self._rpm.on_actuators(sample, speeds)
        if self.config.use_outputs:
            self._outputs.on_actuators(sample, speeds)
        return speeds

    def update_esc(self, sample: EscSample) -> None:
        if not self.config.use_rpm:
            return
        if not self._esc_seen:
            self._esc_seen = True
            self._last_rpm_s = [sample.t_s] * self.n  # a motor that never reports goes stale from here
        for k, rpm in enumerate(sample.rpm):
            i = sample.index + k
            if i < self.n and not math.isnan(rpm):
                self._last_rpm_s[i] = max(self._last_rpm_s[i], sample.t_s)
        self._rpm.on_esc(sample)

    def update_esc_info(self, sample: EscInfoSample) -> None:
        cfg = self.config
        for k, online in enumerate(sample.online):
            i = sample.index + k
            if i >= self.n:
                continue
            h = self._esc[i]
            flags = sample.failure_flags[k] & cfg.esc_failure_mask if k < len(sample.failure_flags) else 0
            if online is False or flags:
                h.bad_run, h.good_run = h.bad_run + 1, 0
                h.first_bad_s = sample.t_s if h.bad_run == 1 else h.first_bad_s
                if not h.failed and h.bad_run >= cfg.esc_info_debounce:
                    h.failed, h.failed_s = True, sample.t_s
                    logger.warning(
                        "motor %d: ESC reports failure at %.3f s (online=%s, flags=0x%x)",
                        i + 1,
                        sample.t_s,
                        online,
                        flags,
                    )
            else:
                h.bad_run, h.good_run = 0, h.good_run + 1
                if h.failed and h.good_run >= cfg.esc_info_clear:
                    logger.info("motor %d: ESC failure clears at %.3f s", i + 1, sample.t_s)
                    h.failed, h.failed_s = False, None

    # ---- output ---------------------------------------------------------------------------------------------

    def suspects_fault(self) -> bool:
        """False when no motor's report could say degraded or failed now, whatever the time: no latched rpm
        verdict, no outputs pair compensating, no ESC reporting a failure. A decision loop that acts only on
        faults asks this (a few attribute reads) before it pays for a :meth:`report`."""
        return (
            any(h.failed for h in self._esc)
            or self._rpm.any_degraded()
            or self._outputs.any_degraded()
        )

    def samples_to_trip(self, interval_s: float) -> float:
        """The fewest evidence samples (ESC and actuator samples, ``interval_s`` apart) before any motor's report
        could turn degraded or failed (inf: never; 1 while :meth:`suspects_fault`). A caller may hand over up to
        that many at a time without delaying a detection: none can trip before the last of them. ESC_INFO
        comes far less often than that: it only bounds this once a single more bad report would fail an ESC."""
        cfg = self.config
        if self.suspects_fault() or any(cfg.esc_info_debounce - h.bad_run <= 1 for h in self._esc):
            return 1.0
        rpm = self._rpm.samples_to_trip() if cfg.use_rpm else math.inf
        return min(rpm, self._outputs.samples_to_trip(interval_s) if cfg.use_outputs else math.inf)

    def report(self, now_s: float) -> DetectionReport:
        if not math.isfinite(now_s):
            raise InputError(f"report time must be finite, got {now_s}")
        outputs_stale = not math.isnan(self._last_actuators_s) and now_s - self._last_actuators_s > self.config.stale_s
        motors = tuple(self._motor(i, now_s, outputs_stale) for i in range(self.n))
        return DetectionReport(now_s, motors)

    def _motor(self, i: int, now_s: float, outputs_stale: bool) -> MotorReport:
        cfg = self.config
        rv = self._rpm.view(i)
        ov = self._outputs.view(i)
        h = self._esc[i]
        rpm_stale = self._esc_seen and now_s - self._last_rpm_s[i] > cfg.stale_s
        if h.failed:
            r = _from_rpm(i, rv, "failed") if rv.state == "degraded" else _blank(i, "failed")
            r = replace(
                r,
                confidence=_ESC_INFO_CONFIDENCE,
                onset_s=h.first_bad_s,
                detected_s=h.failed_s,
                evidence=(*r.evidence, "esc_info"),
            )
        elif rv.state == "degraded":
            assert rv.estimate is not None
            kind: MotorKind = "failed" if rv.estimate.hi < cfg.failed_below else "degraded"
            r = _from_rpm(i, rv, kind)
            if ov.state == "degraded":
                r = replace(
                    r, confidence=1.0 - (1.0 - rv.confidence) * (1.0 - ov.confidence), evidence=("rpm", "outputs")
                )
        elif ov.state == "degraded" and (rv.state == "none" or rpm_stale):
            # fresh rpm that fits the curve outranks the outputs' inference (which assumes attitude control)
            r = _from_outputs(i, ov, cfg)
        elif rv.state == "healthy":
            r = _from_rpm(i, rv, "healthy", ("rpm", "outputs") if ov.state == "healthy" else ("rpm",))
        elif ov.state == "healthy":
            r = _from_outputs(i, ov, cfg)
        else:
            r = _blank(i, "unknown")
        if rpm_stale or outputs_stale:
            if r.kind == "healthy":
                r = replace(r, kind="unknown", confidence=0.0)
            r = replace(r, confidence=0.5 * r.confidence, evidence=(*r.evidence, "stale"))
        return r


def _blank(i: int, kind: MotorKind) -> MotorReport:
    return MotorReport(i + 1, kind, None, 0.0, 1.0, None, "lower_bound", None, 0.0, None, None, ())


def _from_rpm(i: int, rv: RpmView, kind: MotorKind, evidence: tuple[Evidence, ...] = ("rpm",)) -> MotorReport:
    est = rv.estimate
    if est is None:
        return _blank(i, kind)
    return MotorReport(
        motor=i + 1,
        kind=kind,
        e_estimate=est.e if est.measured else None,
        e_lower_bound=est.lo,
        e_upper_bound=est.hi,
        sigma=est.sigma if est.measured else None,
        bound_kind="measured" if est.measured else "lower_bound",
        law=est.law if est.measured else None,
        confidence=rv.confidence,
        onset_s=rv.onset_s,
        detected_s=rv.detected_s,
        evidence=evidence,
    )


def _from_outputs(i: int, ov: OutputsView, cfg: DetectorConfig) -> MotorReport:
    est = ov.estimate
    if est is None:
        return _blank(i, "unknown")
    if ov.state == "healthy":
        return MotorReport(
            i + 1, "healthy", None, est.lo, 1.0, None, "lower_bound", None, ov.confidence, None, None, ("outputs",)
        )
    measured = est.e is not None
    sigma = cfg.outputs_sigma
    # the thrust balance holds only on average (trim error; PX4's rate loop still pulling the partner down
    # after the onset): the balance bounds carry the same uncertainty as a measured value
    lo = max(0.0, est.lo - 2.0 * sigma)
    hi = min(1.0, est.hi + 2.0 * sigma)
    kind: MotorKind = "failed" if hi < cfg.failed_below else "degraded"
    return MotorReport(
        motor=i + 1,
        kind=kind,
        e_estimate=est.e,
        e_lower_bound=lo,
        e_upper_bound=hi,
        sigma=sigma if measured else None,
        bound_kind="measured" if measured else "lower_bound",
        law=None,
        confidence=ov.confidence,
        onset_s=ov.onset_s,
        detected_s=ov.detected_s,
        evidence=("outputs",),
    )
