"""Every telemetry sample into what watches the vehicle, as it arrives (telemetry -> detection).

The hub calls these feeds inside each publish: the motor detector's evidence (actuator outputs, ESC telemetry),
the in-flight calibration, the flight record, the sink history that corroborates outputs-only evidence, home,
and the active landing's contact detector (every accelerometer sample: a touchdown's jolt is one sample). One bad
sample, or a bug behind a feed, is counted and logged at most every ``FEED_ERROR_LOG_S``, never fatal: the
service keeps watching on the next sample.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from typing import TypeVar

from companion.detect import MotorDetector, TelemetryAdapter
from companion.service.calibrated import CalibratedVehicle
from companion.service.config import DetectionConfig
from companion.service.hub import TelemetryHub
from companion.service.record import FlightRecord
from companion.service.telemetry import ActuatorOutputs, HomePosition, Imu, Kinematics, RawMessage

log = logging.getLogger(__name__)
T = TypeVar("T")

SINK_WINDOW_S = 0.3  # the vertical motion that corroborates outputs-only evidence
FEED_ERROR_LOG_S = 5.0
# While the detector cannot trip within that many samples, the link may hand ESC frames over up to this many at a
# time (fewer wakeups of a process that mostly sleeps): 60 ms at 50 Hz, below ESC_INFO's 100 ms, whose failure
# flags ride along and need two reports
MAX_EVIDENCE_BATCH = 3

ImuSink = Callable[[float, Imu], None]  # (receive time on the hub's clock, sample)


def evidence_batch(samples_to_trip: float) -> int:
    """The ESC frames that may go in one hand-over when the detector needs ``samples_to_trip`` to trip: no more
    than that (so a trip only comes with a batch's last frame), at most ``MAX_EVIDENCE_BATCH``, at least one (also
    for NaN)."""
    if samples_to_trip >= MAX_EVIDENCE_BATCH:
        return MAX_EVIDENCE_BATCH
    return int(samples_to_trip) if samples_to_trip >= 1.0 else 1


class SampleFeeds:
    """The service's subscribers on the hub; times handed on are on the service's clock (``clock() - t0_s``)."""

    def __init__(self, hub: TelemetryHub, detector: MotorDetector, adapter: TelemetryAdapter,
                 calibrated: CalibratedVehicle, record: FlightRecord, detection: DetectionConfig,
                 clock: Callable[[], float], t0_s: float, evidence_interval_s: float) -> None:
        """``evidence_interval_s``: the interval the ESC frames and actuator outputs were asked for."""
        self._hub = hub
        self._detector = detector
        self._adapter = adapter
        self._calibrated = calibrated
        self._record = record
        self._detection = detection
        self._clock = clock
        self._t0_s = t0_s
        self._evidence_interval_s = evidence_interval_s
        self.contact_imu: ImuSink | None = None  # the active landing's contact detector, while one is flown
        # called after a sample of evidence once the detector suspects a fault (the decision loop sleeps until then)
        self.on_suspicion: Callable[[], None] | None = None
        self.home_lat_lon: tuple[float, float] | None = None
        self.errors = 0
        self._last_error_log = -math.inf
        self._sink_history: deque[tuple[float, float]] = deque()  # (t, down speed) over SINK_WINDOW_S

    def subscribe(self) -> None:
        hub = self._hub
        hub.actuators.subscribe(self._feed(hub.actuators.name, self._on_actuators))
        hub.esc_status.subscribe(self._feed(hub.esc_status.name, self._on_esc_status))
        hub.esc_info.subscribe(self._feed(hub.esc_info.name, self._on_esc_info))
        hub.kinematics.subscribe(self._feed(hub.kinematics.name, self._on_kinematics))
        hub.home.subscribe(self._feed(hub.home.name, self._on_home))
        hub.imu.subscribe(self._feed(hub.imu.name, self._on_imu))

    def evidence_pace(self) -> int:
        """How many ESC frames the link may hand over at a time now (``Link.pace_evidence``): no more than the
        detector needs to trip, so a trip can only come with a batch's last frame and never waits for the rest."""
        return evidence_batch(self._detector.samples_to_trip(self._evidence_interval_s))

    def sinking(self) -> bool:
        """The vehicle sinks faster and faster: the corroboration outputs-only evidence needs (see config)."""
        c = self._detection
        h = self._sink_history
        if len(h) < 2 or h[-1][0] - h[0][0] < SINK_WINDOW_S / 2:
            return False
        (t0, v0), (t1, v1) = h[0], h[-1]
        return v1 >= c.corroborating_sink_mps and (v1 - v0) / (t1 - t0) >= c.corroborating_accel_mps2

    def _feed(self, name: str, handle: Callable[[T, float], None]) -> Callable[[T, float], None]:
        """``handle`` as a hub subscriber: every sample of a topic, on the service's clock, errors contained."""

        def take(value: T, t_s: float) -> None:
            try:
                handle(value, t_s - self._t0_s)
            except Exception:  # one bad sample (or a detector bug) must not take the service down
                self.errors += 1
                if self._clock() - self._last_error_log >= FEED_ERROR_LOG_S:
                    self._last_error_log = self._clock()
                    log.exception("%s: handling a sample failed (%d so far)", name, self.errors)

        return take

    def _on_actuators(self, value: ActuatorOutputs, t_s: float) -> None:
        sample = self._adapter.actuator_outputs(value, t_s)
        if sample is not None:
            speeds = self._detector.update_actuators(sample)
            self._suspicion()
            self._calibrated.calibrator.on_commands(t_s, sample.commands, speeds)
            self._record.write("actuator_outputs", t_s, active=value.active, actuator=list(value.actuator))

    def _on_esc_status(self, value: RawMessage, t_s: float) -> None:
        fields = self._adapter.parse_fields("esc_status", value.fields_json, "ESC_STATUS")
        sample = None if fields is None else self._adapter.esc_status_fields(fields, t_s)
        if sample is not None:
            self._detector.update_esc(sample)
            self._suspicion()
            self._calibrated.calibrator.on_rpm(t_s, sample.index, sample.rpm)
            self._record.write_encoded("esc_status", t_s, "fields", value.fields_json)

    def _on_esc_info(self, value: RawMessage, t_s: float) -> None:
        fields = self._adapter.parse_fields("esc_info", value.fields_json, "ESC_INFO")
        sample = None if fields is None else self._adapter.esc_info_fields(fields, t_s)
        if sample is not None:
            self._detector.update_esc_info(sample)
            self._suspicion()
            self._record.write_encoded("esc_info", t_s, "fields", value.fields_json)

    def _suspicion(self) -> None:
        if self.on_suspicion is not None and self._detector.suspects_fault():
            self.on_suspicion()

    def _on_imu(self, imu: Imu, t_s: float) -> None:
        if self.contact_imu is not None:
            self.contact_imu(t_s + self._t0_s, imu)

    def _on_home(self, home: HomePosition, t_s: float) -> None:
        self.home_lat_lon = (home.lat_deg, home.lon_deg)

    def _on_kinematics(self, k: Kinematics, t_s: float) -> None:
        h = self._sink_history
        h.append((t_s, k.velocity_ned_mps[2]))
        while h and h[0][0] < t_s - SINK_WINDOW_S:
            h.popleft()
        att, status = self._hub.attitude.value, self._hub.status.value
        if att is not None and status is not None:
            self._calibrated.calibrator.on_kinematics(
                t_s, -k.velocity_ned_mps[2], -k.position_ned_m[2], att.euler_ned_rad[0], att.euler_ned_rad[1],
                status.armed and status.in_air,
            )
        self._record.write(
            "telemetry", t_s, position_ned_m=list(k.position_ned_m), velocity_ned_mps=list(k.velocity_ned_mps),
            euler_ned_rad=list(att.euler_ned_rad) if att is not None else None,
        )
