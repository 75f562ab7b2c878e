"""Synthetic flights shared by the detector tests: one batch of closed-loop flights, simulated once."""

from __future__ import annotations

import numpy as np
import pytest

from companion.detect.synth import Fault, FlightSpec, SimulatedFlight, simulate_flights
from companion.profile import Vehicle

# name -> (faults, manoeuvres start [s]); manoeuvres run before and after the fault, except in the hover flights
CASES: dict[str, tuple[tuple[Fault, ...], float]] = {
    "healthy": ((), 6.0),
    "cap_0.6": ((Fault(2, 0.6, "cap", 12.0),), 6.0),
    "scale_0.8": ((Fault(3, 0.8, "scale", 12.3),), 6.0),
    "cap_0.5": ((Fault(4, 0.5, "cap", 12.1),), 6.0),
    "cap_0.4": ((Fault(1, 0.4, "cap", 12.6),), 6.0),
    "cap_0.9_hover": ((Fault(1, 0.9, "cap", 8.0),), 1e9),
    "healthy_hover": ((), 1e9),
}


@pytest.fixture(scope="session")
def flights(s500: Vehicle) -> dict[str, SimulatedFlight]:
    rng = np.random.default_rng(20240604)
    specs = [
        FlightSpec(duration_s=20.0, altitude_m=10.0, manoeuvre_start_s=start, faults=faults)
        for faults, start in CASES.values()
    ]
    return dict(zip(CASES, simulate_flights(s500, specs, rng), strict=True))
