"""Detection benchmark: latency, effectiveness error, false alarms and cost of the degraded-motor detector.

Flights come from :mod:`companion.detect.synth` (closed-loop PX4-like control, aggressive attitude steps before
and after the fault, torque gusts, a centre of gravity off the middle, motors a few % off the profile's curve
and lag) and are observed three ways: ESC rpm at 50 Hz, ESC rpm at 10 Hz (PX4's default), outputs only
(no ESC telemetry, as on PX4 SIH). rpm telemetry has 3 % noise and 0.2 % garbage readings.

    python benchmarks/detection.py                 # full run (a few minutes)
    python benchmarks/detection.py --flights 4 --hours 0.1   # quick look

Latency is measured from the fault onset and, for ``cap`` faults, also from the moment the motor was first
asked for more than its cap ("observable": before that no evidence of any kind exists). The effectiveness error
is taken 1 s after detection, on the reported estimate (or the lower bound when only a bound is known).
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.detect.config import DetectorConfig
from companion.detect.detector import MotorDetector
from companion.detect.replay import Record, replay
from companion.detect.synth import (
    Fault,
    FlightSpec,
    SimulatedFlight,
    TelemetrySpec,
    observable_onset_s,
    observe,
    simulate_flights,
)
from companion.model.motor import DegradationLaw
from companion.profile import Vehicle, load_profile

logger = logging.getLogger(__name__)

MODES: dict[str, TelemetrySpec] = {
    "ESC 50 Hz": TelemetrySpec(esc_hz=50.0, rpm_glitch_prob=0.002),
    "ESC 10 Hz": TelemetrySpec(esc_hz=10.0, rpm_glitch_prob=0.002),
    "outputs only": TelemetrySpec(esc_hz=None, esc_info_hz=None),
}
TARGET_S = {"ESC 50 Hz": 0.2, "ESC 10 Hz": 0.5, "outputs only": 1.0}
CASES: tuple[tuple[float, DegradationLaw], ...] = (
    (0.8, "scale"),
    (0.8, "cap"),
    (0.6, "cap"),
    (0.6, "scale"),
    (0.4, "cap"),
    (0.4, "scale"),
)
FLIGHT_S = 22.0
MANOEUVRES_S = 6.0


@dataclass(frozen=True)
class Outcome:
    latency_s: float | None  # from onset; None: missed
    observable_latency_s: float | None
    e_error: float | None  # |reported - true| 1 s after detection
    measured: bool
    wrong_motor: bool
    covered: bool  # the true e is inside the interval reported at detection
    safe: bool  # its conservative end (what a first plan uses) is at or below the true e


def _outcome(flight: SimulatedFlight, vehicle: Vehicle, record: Record, fault: Fault) -> Outcome:
    result = replay(record, vehicle, DetectorConfig(), every_s=0.05)
    wrong = any(
        m.motor != fault.motor and m.kind in ("degraded", "failed") for rep in result.timeline for m in rep.motors
    )
    hit = next(
        (rep.motors[fault.motor - 1] for rep in result.timeline if rep.motors[fault.motor - 1].detected_s is not None),
        None,
    )
    if hit is None or hit.detected_s is None:
        return Outcome(None, None, None, False, wrong, False, False)
    detected = hit.detected_s
    later = next(
        (rep.motors[fault.motor - 1] for rep in result.timeline if rep.t_s >= detected + 1.0),
        result.final.motors[fault.motor - 1],
    )
    reported = later.e_estimate if later.e_estimate is not None else later.e_lower_bound
    observable = observable_onset_s(flight, vehicle, fault)
    return Outcome(
        latency_s=detected - fault.onset_s,
        observable_latency_s=None if observable is None else detected - observable,
        e_error=abs(reported - fault.e),
        measured=later.e_estimate is not None,
        wrong_motor=wrong,
        covered=hit.e_lower_bound - 1e-9 <= fault.e <= hit.e_upper_bound + 1e-9,
        safe=hit.e_lower_bound <= fault.e + 1e-9,
    )


def _fmt(values: list[float]) -> str:
    if not values:
        return "      -      -      -"
    a = np.array(values)
    return f"{np.median(a):6.3f} {np.percentile(a, 90):6.3f} {a.max():6.3f}"


def latency_table(vehicle: Vehicle, n_flights: int, rng: np.random.Generator) -> None:
    specs = [
        FlightSpec(
            duration_s=FLIGHT_S,
            altitude_m=10.0,
            manoeuvre_start_s=MANOEUVRES_S,
            faults=(Fault(int(rng.integers(1, 5)), e, law, float(rng.uniform(12.0, 16.0))),),
        )
        for e, law in CASES
        for _ in range(n_flights)
    ]
    t0 = time.perf_counter()
    flights = simulate_flights(vehicle, specs, rng)
    print(f"simulated {len(flights)} faulty flights of {FLIGHT_S:.0f} s in {time.perf_counter() - t0:.1f} s\n")
    print("Detection latency [s] (median / p90 / max), from onset and, for caps, from when the motor was first")
    print("asked for more than its cap; effectiveness error 1 s after detection (median / max); misses; wrong motor;")
    print("at the trip: 'in interval' = the reported interval holds the true e, 'safe' = its conservative end (what")
    print("a first plan uses) is at or below the true e")
    header = (
        f"{'mode':<13}{'fault':<11}{'target':>7}  {'latency from onset':>20}  {'from observable':>20}  "
        f"{'|e err|':>13}  {'measured':>8} {'missed':>6} {'wrong':>5} {'in interval':>11} {'safe':>7}"
    )
    print(header)
    print("-" * len(header))
    for mode, tel in MODES.items():
        for k, (e, law) in enumerate(CASES):
            group = list(
                zip(
                    specs[k * n_flights : (k + 1) * n_flights],
                    flights[k * n_flights : (k + 1) * n_flights],
                    strict=True,
                )
            )
            outs = [_outcome(f, vehicle, observe(f, vehicle, tel, rng), s.faults[0]) for s, f in group]
            lat = [o.latency_s for o in outs if o.latency_s is not None]
            obs = [o.observable_latency_s for o in outs if o.observable_latency_s is not None]
            err = [o.e_error for o in outs if o.e_error is not None]
            err_s = f"{np.median(err):6.3f} {max(err):6.3f}" if err else "     -      -"
            print(
                f"{mode:<13}{law + ' ' + str(e):<11}{TARGET_S[mode]:>7.1f}  {_fmt(lat):>20}  "
                f"{_fmt(obs) if law == 'cap' else '':>20}  {err_s:>13}  "
                f"{sum(o.measured for o in outs):>4}/{len(outs):<3} {len(outs) - len(lat):>6} "
                f"{sum(o.wrong_motor for o in outs):>5} {sum(o.covered for o in outs):>7}/{len(lat):<3}"
                f" {sum(o.safe for o in outs):>3}/{len(lat):<3}"
            )
        print()


def false_alarms_and_cost(vehicle: Vehicle, hours: float, rng: np.random.Generator) -> None:
    n = max(1, round(hours * 60.0))
    t0 = time.perf_counter()
    flights = simulate_flights(
        vehicle, [FlightSpec(duration_s=60.0, altitude_m=10.0, manoeuvre_start_s=MANOEUVRES_S) for _ in range(n)], rng
    )
    print(f"simulated {n} healthy aggressive flights of 60 s ({n / 60:.2f} h) in {time.perf_counter() - t0:.1f} s")
    print(
        f"{'mode':<13}{'flight time':>12}{'false alarms':>14}{'motors not healthy at end':>27}"
        f"{'us/sample':>11}{'us/report':>11}"
    )
    for mode, tel in MODES.items():
        alarms = unhealthy = n_samples = n_reports = 0
        update_s = report_s = 0.0
        for f in flights:
            record = observe(f, vehicle, tel, rng)
            det = MotorDetector(vehicle, DetectorConfig())
            next_report = 0.0
            flagged: set[int] = set()
            for sample in record.samples:
                t1 = time.perf_counter()
                det.update(sample)
                update_s += time.perf_counter() - t1
                if sample.t_s >= next_report:  # the service's 10 Hz decision loop
                    t1 = time.perf_counter()
                    rep = det.report(sample.t_s)
                    report_s += time.perf_counter() - t1
                    n_reports += 1
                    next_report += 0.1
                    flagged.update(rep.degraded_motors)
            n_samples += len(record.samples)
            final = det.report(record.samples[-1].t_s)
            alarms += len(flagged | set(final.degraded_motors))
            unhealthy += sum(m.kind != "healthy" for m in final.motors)
        print(
            f"{mode:<13}{n / 60:>10.2f} h{alarms:>14}{unhealthy:>27}"
            f"{1e6 * update_s / n_samples:>11.1f}{1e6 * report_s / n_reports:>11.1f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--profile", type=Path, default=Path("profiles/s500.toml"))
    parser.add_argument("--flights", type=int, default=20, help="faulty flights per case and mode")
    parser.add_argument("--hours", type=float, default=1.0, help="healthy flight time for false alarms")
    parser.add_argument("--seed", type=int, default=2024)
    args = parser.parse_args()
    vehicle = load_profile(args.profile)
    rng = np.random.default_rng(args.seed)
    print(f"profile {vehicle.name} ({args.profile}), seed {args.seed}\n")
    latency_table(vehicle, args.flights, rng)
    false_alarms_and_cost(vehicle, args.hours, rng)


if __name__ == "__main__":
    main()
