"""``companion report RECORD``: summarize (and plot) a flight record written by ``companion run``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from companion.cli.options import fail
from companion.errors import CompanionError
from companion.report import plot_flight_log, read_flight_log


def report(
    record: Annotated[Path, typer.Argument(help="JSONL flight record of companion run/demo.")],
    plot: Annotated[Path | None, typer.Option("--plot", help="Write a PNG of the flight.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Print what the service did (states, latencies, setpoint timing, estimates); plot it with --plot."""
    try:
        log = read_flight_log(record)
    except CompanionError as e:
        raise fail(e) from None
    summary = log.summary()
    if plot is not None:
        plot_flight_log(log, plot)
    if json_out:
        typer.echo(json.dumps(summary, indent=2))
        return
    for key, value in summary.items():
        if key == "states":
            typer.echo("states:")
            for line in value:
                typer.echo(f"  {line}")
        else:
            typer.echo(f"{key}: {value}")
