"""``companion run``: the service beside PX4 (what the systemd unit starts)."""

from __future__ import annotations

import asyncio
import logging
import signal
import sys
from pathlib import Path
from typing import Annotated

import typer

from companion.cli.options import check_output, fail, flag
from companion.errors import CompanionError, InputError, LinkError
from companion.profile import load_profile
from companion.service.config import ServiceConfig, check_url, load_config, with_overrides
from companion.service.notify import SystemdNotifier
from companion.service.record import FlightRecord
from companion.service.service import CompanionService, ServiceResult

log = logging.getLogger(__name__)


async def run_service(
    cfg: ServiceConfig, stop: asyncio.Event | None = None, record_field: str = "record.path"
) -> ServiceResult:
    """Run the service until a landing finishes or SIGTERM/SIGINT (which hands a flying vehicle to LAND).

    ``record_field`` names where the record's path came from, for the message when it cannot be written.
    """
    vehicle = load_profile(cfg.profile)
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    try:
        with FlightRecord(cfg.record.path, field=record_field) as record:
            service = CompanionService(cfg, vehicle, notifier=SystemdNotifier(), record=record)
            live = asyncio.create_task(_live_status(service)) if sys.stderr.isatty() else None
            try:
                return await service.run(stop)
            finally:
                if live is not None:
                    live.cancel()
                    sys.stderr.write("\n")
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.remove_signal_handler(sig)


LIVE_STATUS_S = 0.5


async def _live_status(service: CompanionService) -> None:
    """On a terminal: the service's state in one line, rewritten in place (log lines still scroll above)."""
    while True:
        sys.stderr.write("\r" + service.status_line() + "\x1b[K")
        sys.stderr.flush()
        await asyncio.sleep(LIVE_STATUS_S)


def run(
    config: Annotated[Path | None, typer.Option("--config", help="Service TOML file (see README).")] = None,
    url: Annotated[
        str | None, typer.Option("--url", help="MAVSDK URL: udpin://HOST:PORT, udpout://, tcpin://, tcpout://, "
                                 "serial:///dev/DEVICE:BAUD (default udpin://0.0.0.0:14540).")
    ] = None,
    profile: Annotated[
        str | None, typer.Option("--profile", metavar="NAME|PATH", help="Vehicle profile: s500, x500 or a TOML file.")
    ] = None,
    cost: Annotated[str | None, typer.Option("--cost", help="min-time or min-distance.")] = None,
    record: Annotated[Path | None, typer.Option("--record", help="Write the JSONL flight record here.")] = None,
    dry_run: Annotated[bool, flag("--dry-run", help="Detect and plan, never take control.")] = False,
) -> None:
    """Watch PX4; when a motor degrades in flight, land the vehicle offboard at the best reachable site."""
    try:
        if url is not None:
            try:
                check_url(url)
            except ValueError as e:
                raise InputError(f"--url {e}") from None
        cfg = with_overrides(
            load_config(config),
            {
                "connection.url": url,
                "profile": profile,
                "planner.cost": cost,
                "record.path": str(record) if record else None,
                "dry_run": True if dry_run else None,
            },
        )
        record_field = "--record" if record else "record.path"
        check_output(cfg.record.path, record_field, create_parents=True)
        load_profile(cfg.profile)  # a bad profile is bad input, before any connection is tried
        result = asyncio.run(run_service(cfg, record_field=record_field))
    except LinkError as e:  # the autopilot cannot be reached: a failure to restart from, not bad input
        raise fail(e, 1) from None
    except CompanionError as e:
        raise fail(e) from None
    typer.echo(f"outcome: {result.outcome}" + (f" ({result.reason})" if result.reason else ""))
    if result.outcome in ("fallback", "aborted"):
        raise typer.Exit(1)
