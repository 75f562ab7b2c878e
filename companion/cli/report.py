"""``companion report RECORD``: summarize (and plot) a flight record written by ``companion run``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from companion.cli.options import check_plot, fail, flag
from companion.errors import CompanionError
from companion.report import plot_flight_log, read_flight_log

# Summary keys printed with a unit in the text form.
_UNITS = {
    "detected_s": "s", "engaged_s": "s", "touchdown_s": "s", "touchdown_speed_mps": "m/s", "landing_error_m": "m",
    "setpoint_interval_p50_s": "s", "setpoint_interval_p99_s": "s",
}


def _text(summary: dict[str, Any]) -> list[str]:
    lines = [f"outcome: {summary['outcome']}" + (f" ({summary['reason']})" if summary["reason"] else "")]
    for key, value in summary.items():
        if key in ("outcome", "reason"):
            continue
        if key == "states":
            lines.append("states:")
            lines += [f"  {line}" for line in value]
        elif value is None:
            lines.append(f"{key}: -")
        else:
            lines.append(f"{key}: {value}" + (f" {_UNITS[key]}" if key in _UNITS else ""))
    return lines


def report(
    record: Annotated[Path, typer.Argument(help="JSONL flight record of companion run/demo --record.")],
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Write a figure of the flight (format by suffix: png, svg, pdf).")
    ] = None,
    json_out: Annotated[bool, flag("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Print what the service did (outcome, states, latencies, touchdown, setpoint timing, estimates)."""
    try:
        check_plot(plot)
        log = read_flight_log(record)
        summary = log.summary()
        if plot is not None:
            plot_flight_log(log, plot)
    except CompanionError as e:
        raise fail(e) from None
    if json_out:
        typer.echo(json.dumps(summary, indent=2))
    else:
        typer.echo("\n".join(_text(summary)))
