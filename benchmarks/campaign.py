"""Campaign throughput: CPU per flight in simulated time, and flights per core-minute on 1 and 2 local workers
and on a local Ray instance.

    python benchmarks/campaign.py [--no-ray] [--reference-only]

1. The reference flights: S500 from (100, 100, 20) m, motor 2 capped at 0.6 at 2 s, landing site at home, flown
   by the service (in-process link, simulated time) and by PX4 alone; CPU seconds and x real time (best of 3).
   Then the fake alone as a landing drives it: 30 s of PX4 holding a 0.9 cap, the in-process link asking the
   service's streams and decoding them into a hub that nobody reads (the fake's share of a landing).
2. A small grid (motor 2, caps 0.4-0.8, 10 and 20 m, both telemetry modes) run as a campaign on each engine:
   wall time, flights per core-minute (flights / (wall minutes x workers)) and the same from the flights' own
   CPU time. The machine is shared: compare rows of one run.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import logging
import tempfile
import time
from pathlib import Path

from companion.campaign.flight import PILOTS, Case, fake_config, fly
from companion.campaign.grid import FlightSettings, Grid, GridAxes, GridFile
from companion.campaign.report import SECONDS_PER_MINUTE
from companion.campaign.runner import RAY_LOCAL, run_campaign
from companion.profile import Vehicle, load_profile
from companion.service.config import SetpointConfig
from companion.service.hub import TelemetryHub
from companion.sim import FakeAutopilot
from companion.sim.inprocess import InProcessLink
from companion.sim.virtual_time import run_virtual

REFERENCE = Case("s500", 2, "cap", 0.6, 20.0, "esc", 1, onset_s=2.0)
REPEATS = 3
FAKE_ALONE = Case("s500", 2, "cap", 0.9, 20.0, "esc", 1, onset_s=2.0)  # PX4 holds it: 30 s in the air
FAKE_ALONE_S = 30.0
GRID = GridAxes(motors=[2], laws=["cap"], fractions=[0.4, 0.6, 0.8], altitudes_m=[10.0, 20.0],
                telemetry=["esc", "outputs"], seeds=[1])


def reference_flights() -> None:
    vehicle = load_profile(REFERENCE.profile)
    fly(REFERENCE, "px4", vehicle)  # imports, dialect, caches: not part of a flight
    print("| flight | sim s | CPU s (best of 3) | x real time | outcome |")
    print("|---|---|---|---|---|")
    for pilot in PILOTS:
        rows = [fly(REFERENCE, pilot, vehicle) for _ in range(REPEATS)]
        best = min(rows, key=lambda r: r["cpu_s"])
        print(f"| {pilot} | {best['flight_s']:.1f} | {best['cpu_s']:.2f} | {best['flight_s'] / best['cpu_s']:.1f} | "
              f"{best['outcome']} |")


async def _fake_alone(vehicle: Vehicle) -> None:
    loop = asyncio.get_running_loop()
    fake = FakeAutopilot(vehicle, fake_config(FAKE_ALONE))
    try:
        async with InProcessLink(fake, TelemetryHub.create(loop.time, gated=False), loop.time) as link:
            await fake.start(udp=False)
            rate_hz = SetpointConfig().rate_hz
            await link.request_rates(rate_hz, rate_hz)
            await asyncio.sleep(FAKE_ALONE_S)
    finally:
        await fake.stop()


def fake_alone() -> None:
    vehicle = load_profile(FAKE_ALONE.profile)
    cpu = []
    for _ in range(REPEATS):
        t0 = time.process_time()
        run_virtual(_fake_alone(vehicle))
        cpu.append(time.process_time() - t0)
    print(f"| fake alone, service's streams | {FAKE_ALONE_S:.1f} | {min(cpu):.2f} | {FAKE_ALONE_S / min(cpu):.1f} | "
          "flying |")


def engines(with_ray: bool) -> None:
    grid = Grid(GridFile(profile="s500", grid=GRID, flight=FlightSettings()), "s500", "benchmark")
    runs: list[tuple[str, int, str | None]] = [("pool, 1 worker", 1, None), ("pool, 2 workers", 2, None)]
    if with_ray:
        runs.append(("Ray (local, 2 CPUs)", 2, RAY_LOCAL))
    print(f"\n{2 * len(grid.cases())} flights per engine")
    print("| engine | wall s | flights per core-minute (wall) | flights per core-minute (flight CPU) |")
    print("|---|---|---|---|")
    for name, workers, ray in runs:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run = run_campaign(grid, Path(tmp), workers=None if ray else workers, ray_address=ray)
            wall = time.perf_counter() - t0
        flights = len(run.rows)
        cpu = sum(r["cpu_s"] for r in run.rows)
        print(f"| {name} | {wall:.0f} | {SECONDS_PER_MINUTE * flights / (wall * workers):.1f} | "
              f"{SECONDS_PER_MINUTE * flights / cpu:.1f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--no-ray", action="store_true", help="skip the Ray row")
    parser.add_argument("--reference-only", action="store_true", help="only the reference flights (step 1)")
    args = parser.parse_args()
    logging.getLogger("companion").setLevel(logging.CRITICAL)
    reference_flights()
    fake_alone()
    if not args.reference_only:
        engines(not args.no_ray and importlib.util.find_spec("ray") is not None)


if __name__ == "__main__":
    main()
