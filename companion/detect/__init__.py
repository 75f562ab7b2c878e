"""Degraded-motor detection from PX4 telemetry: which motor is weak, and how weak.

Pure and replayable (no asyncio, no MAVSDK, no clock reads): :class:`TelemetryAdapter` turns MAVSDK
telemetry into samples, :class:`MotorDetector` turns samples into :class:`DetectionReport` s,
:func:`replay` runs it over a recorded flight.
"""

from companion.detect.adapters import TelemetryAdapter
from companion.detect.config import DetectorConfig
from companion.detect.detector import DetectionReport, MotorDetector, MotorReport
from companion.detect.replay import Record, ReplayResult, read_record, replay, samples_from_records
from companion.detect.samples import ActuatorSample, EscInfoSample, EscSample, Sample

__all__ = [
    "ActuatorSample",
    "DetectionReport",
    "DetectorConfig",
    "EscInfoSample",
    "EscSample",
    "MotorDetector",
    "MotorReport",
    "Record",
    "ReplayResult",
    "Sample",
    "TelemetryAdapter",
    "read_record",
    "replay",
    "samples_from_records",
]
