"""The detector's thresholds, in one frozen dataclass (defaults are the benchmarked ones)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, fields

from companion.errors import InputError

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DetectorConfig:
    """Thresholds of every evidence path; see :mod:`companion.detect.detector` for how they combine.

    rpm evidence (ESC rpm against the lagged output-to-rpm curve):
    - ``rpm_noise_frac``, ``rpm_noise_abs_rpm``: one-sigma rpm noise of the ESC telemetry.
    - ``lag_uncertainty_frac``, ``timing_jitter_s``: how far the real motor lag and the sample time may be off;
      they widen the residual while the motor is still accelerating, so manoeuvres and spin-up do not look
      like faults.
    - ``residual_clip``: residuals are truncated at this many sigmas, so one sample adds at most
      ``residual_clip**2 / 2`` to any statistic (a single glitch can never trip the detector).
    - ``memory_s``: forgetting time of the evidence.
    - ``glr_on``: CUSUM of the log-likelihood ratio (degraded hypothesis against "healthy", less
      ``cusum_drift`` per sample) needed to trip; ``debounce_k`` of the last ``debounce_n`` samples must each
      favour a degraded hypothesis by ``sample_deficit``.
    - ``interval_delta``: log-likelihood drop that bounds the reported interval (2.0 ~ two sigmas).
    - ``degraded_below``: trip only when the whole interval is below this; clear only when it is above it.
    - ``failed_below``: an effectiveness below this is reported as "failed".
    - ``e_step``: resolution of the hypothesis grid (refined by interpolation).
    - ``arm_grace_s``: ignore rpm this long after a motor starts (ESC start-up is not a first-order lag).
    - ``actuator_timeout_s``: rpm is compared only with commands at most this old.

    ESC health: ``stale_s`` (PX4 calls an ESC offline after 300 ms), ``esc_failure_mask`` (ESC_FAILURE_FLAGS
    bits that mean failure), ``esc_info_debounce`` / ``esc_info_clear`` consecutive reports to set / clear.

    outputs-only evidence (diagonal partners' command difference, see :mod:`companion.detect.outputs`):
    ``outputs_window_s`` integration window; ``outputs_margin`` factor on the largest difference a healthy
    manoeuvre can sustain (already a worst-case bound: aggressive synthetic flight stays below half of it);
    ``outputs_min_diff`` floor on the threshold; ``outputs_trim_tau_s`` learning time of the vehicle's trim;
    ``outputs_min_command`` below which the vehicle is not flying; ``outputs_saturation`` command counted as
    saturated; ``outputs_estimate_tau_s`` averaging time of the estimate and ``outputs_sigma`` its one-sigma
    uncertainty; ``outputs_clear_s`` balance time needed to clear; ``outputs_max_rate_radps`` rate limit
    assumed for healthy flight (None: the profile's).

    ``history_s``: evidence history kept to estimate the onset. ``use_rpm`` / ``use_outputs`` switch paths.
    """

    rpm_noise_frac: float = 0.04
    rpm_noise_abs_rpm: float = 20.0
    lag_uncertainty_frac: float = 0.15
    timing_jitter_s: float = 0.005
    residual_clip: float = 4.0
    memory_s: float = 2.0
    glr_on: float = 20.0
    cusum_drift: float = 1.0
    sample_deficit: float = 3.0
    debounce_k: int = 3
    debounce_n: int = 5
    interval_delta: float = 2.0
    degraded_below: float = 0.9
    failed_below: float = 0.2
    e_step: float = 0.02
    arm_grace_s: float = 0.5
    actuator_timeout_s: float = 0.3
    stale_s: float = 0.3
    esc_failure_mask: int = 0xFFFF
    esc_info_debounce: int = 2
    esc_info_clear: int = 3
    outputs_window_s: float = 1.0
    outputs_margin: float = 1.0
    outputs_min_diff: float = 0.1
    outputs_trim_tau_s: float = 10.0
    outputs_min_command: float = 0.15
    outputs_saturation: float = 0.97
    outputs_estimate_tau_s: float = 2.0
    outputs_sigma: float = 0.05
    outputs_clear_s: float = 2.0
    outputs_max_rate_radps: float | None = None
    history_s: float = 5.0
    use_rpm: bool = True
    use_outputs: bool = True

    def __post_init__(self) -> None:
        bad = []
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or value is None:
                continue
            if not math.isfinite(value) or value < 0:
                bad.append(f"{f.name}={value!r} must be finite and >= 0")
        for name in ("memory_s", "e_step", "outputs_window_s", "outputs_trim_tau_s", "stale_s", "residual_clip"):
            if getattr(self, name) <= 0:
                bad.append(f"{name} must be > 0")
        if not 0 < self.e_step <= 0.25:
            bad.append(f"e_step={self.e_step} must be in (0, 0.25]")
        if not 1 <= self.debounce_k <= self.debounce_n:
            bad.append(f"need 1 <= debounce_k ({self.debounce_k}) <= debounce_n ({self.debounce_n})")
        if not 0.0 <= self.failed_below < self.degraded_below <= 1.0:
            bad.append(f"need 0 <= failed_below ({self.failed_below}) < degraded_below ({self.degraded_below}) <= 1")
        if self.esc_info_debounce < 1 or self.esc_info_clear < 1:
            bad.append("esc_info_debounce and esc_info_clear must be >= 1")
        if bad:
            raise InputError("invalid DetectorConfig: " + "; ".join(bad))
