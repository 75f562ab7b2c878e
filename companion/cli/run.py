"""``companion run``: the service beside PX4 (what the systemd unit starts)."""

from __future__ import annotations

import asyncio
import logging
import signal
from pathlib import Path
from typing import Annotated

import typer

from companion.cli.options import fail
from companion.errors import CompanionError, LinkError
from companion.profile import load_profile
from companion.service.config import ServiceConfig, load_config, with_overrides
from companion.service.notify import SystemdNotifier
from companion.service.record import FlightRecord
from companion.service.service import CompanionService, ServiceResult

log = logging.getLogger(__name__)


async def run_service(cfg: ServiceConfig, stop: asyncio.Event | None = None) -> ServiceResult:
    """Run the service until a landing finishes or SIGTERM/SIGINT (which hands a flying vehicle to LAND)."""
    vehicle = load_profile(cfg.profile)
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    try:
        with FlightRecord(cfg.record.path) as record:
            service = CompanionService(cfg, vehicle, notifier=SystemdNotifier(), record=record)
            return await service.run(stop)
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.remove_signal_handler(sig)


def run(
    config: Annotated[Path | None, typer.Option("--config", help="Service TOML file (see README).")] = None,
    url: Annotated[str | None, typer.Option("--url", help="MAVSDK URL, e.g. udpin://0.0.0.0:14540.")] = None,
    profile: Annotated[Path | None, typer.Option("--profile", help="Vehicle profile TOML.")] = None,
    cost: Annotated[str | None, typer.Option("--cost", help="min-time or min-distance.")] = None,
    record: Annotated[Path | None, typer.Option("--record", help="Write the JSONL flight record here.")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Detect and plan, never take control.")] = False,
) -> None:
    """Watch PX4; when a motor degrades in flight, land the vehicle offboard at the best reachable site."""
    try:
        cfg = with_overrides(
            load_config(config),
            {
                "connection.url": url,
                "profile": str(profile) if profile else None,
                "planner.cost": cost,
                "record.path": str(record) if record else None,
                "dry_run": True if dry_run else None,
            },
        )
        result = asyncio.run(run_service(cfg))
    except LinkError as e:  # the autopilot cannot be reached: a failure to restart from, not bad input
        raise fail(e, 1) from None
    except CompanionError as e:
        raise fail(e) from None
    typer.echo(f"outcome: {result.outcome}" + (f" ({result.reason})" if result.reason else ""))
    if result.outcome in ("fallback", "aborted"):
        raise typer.Exit(1)
