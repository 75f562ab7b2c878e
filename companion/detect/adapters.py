"""Telemetry -> detector samples: MAVSDK's ActuatorOutputStatus and MavlinkDirect ESC_STATUS / ESC_INFO JSON.

Defensive by design, because this is where the link's mess arrives:
- missing fields, wrong types, ``null`` (MAVSDK's rendering of NaN/Inf) and absurd values become NaN / None;
  a message that is not even a JSON object is dropped (and counted);
- duplicated and out-of-order messages are dropped per stream and per ESC batch: by ``time_usec`` when the
  message has one (PX4 stamps every batch of one update with the same ``time_usec``, so the key is the batch
  ``index``), otherwise by the caller's ``t_s``. A ``time_usec`` that jumps back by more than a second is an
  autopilot reboot, and restarts the stream;
- more than four ESCs arrive as several messages with ``index`` 0, 4, 8 ...; each becomes one sample;
- ``active`` of ACTUATOR_OUTPUT_STATUS is an output COUNT on PX4 (the MAVLink spec calls it a bitmask);
  ``active_is_count=False`` reads it as the bitmask;
- ESC_INFO's ``info`` is PX4's global online bitmask (bit j = ESC j, whichever batch carries it).

MAVSDK 4.1's ``ActuatorOutputStatus`` has only ``active`` and ``actuator`` (no timestamp), so ``t_s`` is always
the caller's receive time. Outputs are PWM microseconds on PX4 (``output_units="normalized"`` for 0..1 values,
NaN = stopped); a PWM below the midpoint between the disarmed value and the profile's minimum is "stopped".
"""

from __future__ import annotations

import json
import logging
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Literal, Protocol

from companion.detect.samples import ActuatorSample, EscInfoSample, EscSample, Sample
from companion.errors import InputError
from companion.model.motor import command_from_pwm_float
from companion.profile import Vehicle

logger = logging.getLogger(__name__)

OutputUnits = Literal["pwm_us", "normalized"]
ESC_BATCH = 4  # ESC_STATUS / ESC_INFO carry four ESCs per message
_MAX_RPM_PLAUSIBLE = 1.0e6
_INT16_MAX = 32767
_REBOOT_JUMP_US = 1_000_000
_REBOOT_CONFIRM_FRAMES = 5  # consecutive in-order frames of a new timeline that confirm a reboot


class ActuatorOutputStatusLike(Protocol):
    """The shape of ``mavsdk.asyncio.plugins.telemetry.ActuatorOutputStatus`` (read-only is enough)."""

    @property
    def active(self) -> int: ...

    @property
    def actuator(self) -> Sequence[float]: ...


class MavlinkMessageLike(Protocol):
    """The shape of ``mavsdk.asyncio.plugins.mavlink_direct.MavlinkMessage`` (read-only is enough)."""

    @property
    def message_name(self) -> str: ...

    @property
    def fields_json(self) -> str: ...


def _number(value: object) -> float:
    """A finite float, or NaN for anything else (None, bool, strings, Inf)."""
    if type(value) is float:  # the common cases first: this runs for every field of every sample
        return value if math.isfinite(value) else math.nan
    if type(value) is int:  # JSON's integers (rpm)
        return float(value)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return math.nan
    f = float(value)
    return f if math.isfinite(f) else math.nan


def _integer(value: object) -> int | None:
    if type(value) is int:
        return value if value >= 0 else None
    f = _number(value)
    return int(f) if not math.isnan(f) and f == int(f) and f >= 0 else None


def _floats(value: object, n: int) -> tuple[float, ...]:
    if not isinstance(value, list | tuple):
        return (math.nan,) * n
    m = len(value)
    return tuple(_number(value[k]) if k < m else math.nan for k in range(n))


def _counts(value: object, n: int) -> tuple[int, ...]:
    """Non-negative integers (flags, counters); 0 for anything else or missing."""
    if not isinstance(value, list | tuple):
        return (0,) * n
    m = len(value)
    return tuple((_integer(value[k]) or 0) if k < m else 0 for k in range(n))


class TelemetryAdapter:
    """Turns raw telemetry into samples for one vehicle; keeps only what ordering needs (last stamps)."""

    def __init__(
        self,
        vehicle: Vehicle,
        *,
        n_motors: int = 4,
        output_units: OutputUnits = "pwm_us",
        active_is_count: bool = True,
    ) -> None:
        self.vehicle = vehicle
        self.n_motors = n_motors
        self.output_units = output_units
        self.active_is_count = active_is_count
        self._last: dict[tuple[str, int], tuple[int | None, float]] = {}
        self._reboot: dict[tuple[str, int], tuple[int, int]] = {}  # candidate new timeline: last stamp, frames
        self.dropped: Counter[str] = Counter()  # reason -> count, for the caller's logs

    # ---- ordering -------------------------------------------------------------------------------------

    def _accept(self, stream: str, index: int, time_usec: int | None, t_s: float) -> bool:
        if not math.isfinite(t_s):
            raise InputError(f"{stream}: receive time must be finite, got {t_s}")
        key = (stream, index)
        last = self._last.get(key)
        if last is not None:
            last_us, last_t = last
            if time_usec is not None and last_us is not None:
                if time_usec == last_us:
                    self.dropped[f"{stream}: duplicate"] += 1
                    return False
                if time_usec < last_us and (
                    last_us - time_usec <= _REBOOT_JUMP_US or not self._reboot_confirmed(key, time_usec)
                ):
                    # out of order, or one old (replayed, spoofed) frame: a reboot shows as a new timeline
                    self.dropped[f"{stream}: out of order"] += 1
                    return False
                if time_usec < last_us:
                    logger.warning(
                        "%s[%d]: time_usec jumped back %.1f s and went on from there (autopilot reboot?): restarting",
                        stream,
                        index,
                        (last_us - time_usec) * 1e-6,
                    )
            elif t_s <= last_t:
                self.dropped[f"{stream}: not newer"] += 1
                return False
        self._last[key] = (time_usec, t_s)
        self._reboot.pop(key, None)
        return True

    def _reboot_confirmed(self, key: tuple[str, int], time_usec: int) -> bool:
        """A backwards jump is a reboot only once ``_REBOOT_CONFIRM_FRAMES`` frames go on from it, in order."""
        prev = self._reboot.get(key)
        count = prev[1] + 1 if prev is not None and prev[0] < time_usec <= prev[0] + _REBOOT_JUMP_US else 1
        self._reboot[key] = (time_usec, count)
        return count >= _REBOOT_CONFIRM_FRAMES

    def parse_fields(self, stream: str, fields_json: str, expected_name: str) -> Mapping[str, object] | None:
        """A MavlinkDirect ``fields_json`` as a mapping, or None (counted in :attr:`dropped`) if unusable."""
        try:
            fields = json.loads(fields_json)
        except (TypeError, ValueError):
            self.dropped[f"{stream}: malformed"] += 1
            return None
        if not isinstance(fields, dict):
            self.dropped[f"{stream}: malformed"] += 1
            return None
        name = fields.get("message_name")
        if name is not None and name != expected_name:
            self.dropped[f"{stream}: wrong message {name!r}"] += 1
            return None
        return fields

    # ---- actuator outputs -------------------------------------------------------------------------------

    def actuator_outputs(self, status: ActuatorOutputStatusLike, t_s: float) -> ActuatorSample | None:
        """A MAVSDK ``ActuatorOutputStatus`` received at ``t_s``."""
        actuator = status.actuator
        return self._actuator_sample(
            None, status.active, actuator if isinstance(actuator, list | tuple) else list(actuator), t_s
        )

    def actuator_outputs_fields(self, fields: Mapping[str, object], t_s: float) -> ActuatorSample | None:
        """ACTUATOR_OUTPUT_STATUS fields (``active``, ``actuator``, optional ``time_usec``)."""
        return self._actuator_sample(fields.get("time_usec"), fields.get("active"), fields.get("actuator"), t_s)

    def _actuator_sample(self, time_usec: object, active_field: object, actuator: object,
                         t_s: float) -> ActuatorSample | None:
        if not self._accept("actuator_outputs", 0, _integer(time_usec), t_s):
            return None
        raw = _floats(actuator, self.n_motors)
        active = _integer(active_field)
        if active is not None:
            valid = [k < active if self.active_is_count else bool(active >> k & 1) for k in range(self.n_motors)]
            raw = tuple(v if ok else math.nan for v, ok in zip(raw, valid, strict=True))
        # a handful of scalars: plain floats (NaN compares False, and maps to NaN)
        if self.output_units == "pwm_us":
            v = self.vehicle
            stopped_below = 0.5 * (v.pwm_disarmed_us + v.pwm_min_us)
            commands = tuple(command_from_pwm_float(x, v) for x in raw)
            running = tuple(x >= stopped_below for x in raw)
        else:
            commands = tuple(math.nan if math.isnan(x) else min(max(x, 0.0), 1.0) for x in raw)
            running = tuple(x >= 0.0 for x in raw)
        return ActuatorSample(t_s, commands, running)

    # ---- ESC telemetry -----------------------------------------------------------------------------------

    def esc_status_json(self, fields_json: str, t_s: float) -> EscSample | None:
        """MavlinkDirect ESC_STATUS ``fields_json`` received at ``t_s``."""
        fields = self.parse_fields("esc_status", fields_json, "ESC_STATUS")
        return None if fields is None else self.esc_status_fields(fields, t_s)

    def esc_status_fields(self, fields: Mapping[str, object], t_s: float) -> EscSample | None:
        index = _integer(fields.get("index"))
        if index is None:
            self.dropped["esc_status: no index"] += 1
            return None
        if not self._accept("esc_status", index, _integer(fields.get("time_usec")), t_s):
            return None
        rpm = tuple(
            abs(r) if abs(r) <= _MAX_RPM_PLAUSIBLE else math.nan  # signed when the ESC reports reverse rotation
            for r in _floats(fields.get("rpm"), ESC_BATCH)
        )
        return EscSample(
            t_s, index, rpm, _floats(fields.get("current"), ESC_BATCH), _floats(fields.get("voltage"), ESC_BATCH)
        )

    def esc_info_json(self, fields_json: str, t_s: float) -> EscInfoSample | None:
        """MavlinkDirect ESC_INFO ``fields_json`` received at ``t_s``."""
        fields = self.parse_fields("esc_info", fields_json, "ESC_INFO")
        return None if fields is None else self.esc_info_fields(fields, t_s)

    def esc_info_fields(self, fields: Mapping[str, object], t_s: float) -> EscInfoSample | None:
        index = _integer(fields.get("index"))
        if index is None:
            self.dropped["esc_info: no index"] += 1
            return None
        if not self._accept("esc_info", index, _integer(fields.get("time_usec")), t_s):
            return None
        count = _integer(fields.get("count")) or 0
        info = _integer(fields.get("info"))
        online: list[bool | None] = []
        for k in range(ESC_BATCH):
            esc = index + k
            beyond = count > 0 and esc >= count
            online.append(None if info is None or beyond or esc >= 8 else bool(info >> esc & 1))
        flags = _counts(fields.get("failure_flags"), ESC_BATCH)
        errors = _counts(fields.get("error_count"), ESC_BATCH)
        temps = tuple(
            math.nan if math.isnan(c) or c >= _INT16_MAX else c / 100.0
            for c in _floats(fields.get("temperature"), ESC_BATCH)
        )
        return EscInfoSample(t_s, index, count, tuple(online), flags, errors, temps)

    # ---- dispatch ------------------------------------------------------------------------------------------

    def mavlink_message(self, message: MavlinkMessageLike, t_s: float) -> Sample | None:
        """A MavlinkDirect message of any type; those the detector does not use give None."""
        if message.message_name == "ESC_STATUS":
            return self.esc_status_json(message.fields_json, t_s)
        if message.message_name == "ESC_INFO":
            return self.esc_info_json(message.fields_json, t_s)
        if message.message_name == "ACTUATOR_OUTPUT_STATUS":
            fields = self.parse_fields("actuator_outputs", message.fields_json, "ACTUATOR_OUTPUT_STATUS")
            return None if fields is None else self.actuator_outputs_fields(fields, t_s)
        return None
