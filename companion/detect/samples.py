"""The detector's inputs: small, frozen, timestamped samples (built by :mod:`companion.detect.adapters`).

Times are seconds on one clock chosen by the caller (the service's monotonic clock, or a record's ``t_s``).
Motors and ESCs are indexed from 0 here; reports use PX4's 1-based motor numbers. Unknown values are NaN.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class ActuatorSample:
    """Commanded motor outputs at ``t_s``: normalized commands in [0, 1] (NaN unknown), PX4 motor order.

    ``running[i]`` is False when output i holds the disarmed/stop value (PWM below the profile's minimum).
    """

    t_s: float
    commands: tuple[float, ...]
    running: tuple[bool, ...]

    @property
    def armed(self) -> bool:
        return any(self.running)


@dataclass(frozen=True, slots=True)
class EscSample:
    """ESC_STATUS: rotor speeds of ESCs ``index .. index + len(rpm) - 1`` (absolute rpm, NaN unknown)."""

    t_s: float
    index: int
    rpm: tuple[float, ...]
    current_a: tuple[float, ...]
    voltage_v: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class EscInfoSample:
    """ESC_INFO for ESCs ``index .. index + len(failure_flags) - 1``.

    ``online[k]`` is None when the autopilot does not report that ESC (beyond ``count``);
    ``failure_flags`` are MAVLink ESC_FAILURE_FLAGS bitmasks.
    """

    t_s: float
    index: int
    count: int
    online: tuple[bool | None, ...]
    failure_flags: tuple[int, ...]
    error_count: tuple[int, ...]
    temperature_c: tuple[float, ...]


Sample = ActuatorSample | EscSample | EscInfoSample
