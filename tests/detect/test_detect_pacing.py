"""``MotorDetector.samples_to_trip``: handing evidence over a few ESC frames at a time never delays a detection.

The service's link hands ESC frames over ``evidence_pace()`` at a time while the detector cannot trip within that
many samples. Replayed here the way the link batches: every sample in arrival order, a batch ending with its
``pace``-th ESC frame, the pace asked again after each batch. A trip must then come after the batch's
second-to-last ESC frame: it is handed over with the next frame, as a frame-by-frame hand-over would.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.detect.detector import MotorDetector
from companion.detect.samples import EscSample, Sample
from companion.detect.synth import SimulatedFlight, TelemetrySpec, observe
from companion.profile import Vehicle
from companion.service.monitoring import MAX_EVIDENCE_BATCH, evidence_batch

ESC = TelemetrySpec(esc_hz=50.0, rpm_glitch_prob=0.002)
INTERVAL_S = 1.0 / 50.0
HOVERING_S = 5.0  # the synthetic flights have taken off and settled by then


def paced_replay(vehicle: Vehicle, samples: tuple[Sample, ...]) -> tuple[list[tuple[float, int]], int | None, bool]:
    """((end time, pace) of every batch, the index of the sample that tripped, whether the trip was delay-free)."""
    det = MotorDetector(vehicle)
    paces: list[tuple[float, int]] = []
    pace, frames = MAX_EVIDENCE_BATCH, 0  # frames: of the batch being filled, before this sample
    for k, sample in enumerate(samples):
        det.update(sample)
        if det.suspects_fault():  # handed over with the batch's last frame: the next one, or this one
            return paces, k, frames == pace - 1
        if isinstance(sample, EscSample):
            frames += 1
            if frames == pace:  # the batch is handed over: the pace is asked again
                paces.append((sample.t_s, pace))
                pace = evidence_batch(det.samples_to_trip(INTERVAL_S))
                frames = 0
    return paces, None, True


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_no_trip_waits_for_the_rest_of_a_batch(s500: Vehicle, flights: dict[str, SimulatedFlight], seed: int) -> None:
    tripped = 0
    for name, flight in flights.items():
        record = observe(flight, s500, ESC, np.random.default_rng(seed))
        paces, trip, on_time = paced_replay(s500, record.samples)
        assert on_time, f"{name}: the trip at sample {trip} came inside a batch"
        tripped += trip is not None
        assert max(p for _, p in paces) == MAX_EVIDENCE_BATCH, f"{name}: never paced"
    assert tripped >= 4  # the fault flights trip (the mild hover cap and the healthy flights need not)


def test_a_calm_healthy_hover_is_handed_over_in_full_batches(
    s500: Vehicle, flights: dict[str, SimulatedFlight]
) -> None:
    record = observe(flights["healthy_hover"], s500, ESC, np.random.default_rng(4))
    paces, trip, _ = paced_replay(s500, record.samples)
    assert trip is None
    airborne = [p for t_s, p in paces if t_s > HOVERING_S]
    in_full_batches = sum(p for p in airborne if p == MAX_EVIDENCE_BATCH)
    assert in_full_batches >= 0.85 * sum(airborne)  # of the ESC frames


def test_a_suspected_fault_hands_every_frame_over(s500: Vehicle, flights: dict[str, SimulatedFlight]) -> None:
    det = MotorDetector(s500)
    for sample in observe(flights["cap_0.6"], s500, ESC, np.random.default_rng(5)).samples:
        det.update(sample)
    assert det.suspects_fault()
    assert det.samples_to_trip(INTERVAL_S) == 1
