"""The service's MAVSDK link alone: the same subscriptions and requested rates as `companion run`, no detector,
no planner, nobody reading the hub. What the telemetry costs before the service does anything with it.

    python benchmarks/link_only.py URL [--exclusive]

Runs until SIGTERM or SIGINT; started by ``benchmarks/footprint.py``.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import time

from companion.service.config import ServiceConfig
from companion.service.hub import TelemetryHub
from companion.service.mavsdk_link import MavsdkLink


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("url")
    parser.add_argument("--exclusive", action="store_true")
    args = parser.parse_args()
    rate_hz = ServiceConfig().setpoints.rate_hz  # what the service asks for (setpoint rate, ESC at the same)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    async with MavsdkLink(args.url, TelemetryHub.create(time.monotonic), exclusive=args.exclusive) as link:
        await link.request_rates(rate_hz, rate_hz)
        async with asyncio.TaskGroup() as tg:
            streams = [tg.create_task(c) for c in link.stream_coroutines()]
            await stop.wait()
            for task in streams:
                task.cancel()


if __name__ == "__main__":
    asyncio.run(main())
