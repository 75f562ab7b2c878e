"""``companion campaign GRID.toml --out DIR [--workers N] [--ray ADDRESS]`` and ``companion campaign report FILE``.

The first flies every case of the grid (companion and PX4 alone) in simulated time and writes
``DIR/results.parquet``, ``DIR/map.png`` and ``DIR/summary.json``; run again, it skips the finished cases. The
second re-renders the map and the summary next to a results file.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Annotated

import typer

from companion.cli.options import fail
from companion.errors import CompanionError, InputError

log = logging.getLogger(__name__)

REPORT = "report"
PROGRESS_WIDTH = 30
PROGRESS_LINES = 20  # not on a terminal: a line every 5 %


def _clock(seconds: float) -> str:
    minutes, s = divmod(round(seconds), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{s:02d}" if minutes >= 60 else f"{minutes}:{s:02d}"


class _Progress:
    """A progress bar with ETA on stderr (redrawn in place on a terminal, a line every 5 % otherwise)."""

    def __init__(self) -> None:
        self._tty = sys.stderr.isatty()
        self._last_step = -1

    def __call__(self, done: int, total: int, elapsed_s: float) -> None:
        share = done / total if total else 1.0
        eta = "-" if done == 0 else _clock(elapsed_s / done * (total - done))
        bar = "#" * round(share * PROGRESS_WIDTH)
        line = (f"[{bar:<{PROGRESS_WIDTH}}] {done}/{total} cases {100 * share:5.1f} %  "
                f"elapsed {_clock(elapsed_s)}  ETA {eta}")
        if self._tty:
            sys.stderr.write("\r" + line + ("\n" if done == total else ""))
            sys.stderr.flush()
            return
        step = int(share * PROGRESS_LINES)
        if step != self._last_step:
            self._last_step = step
            typer.echo(line, err=True)


def _workers(value: int | None) -> int | None:
    if value is not None and value < 1:
        raise InputError(f"--workers {value}: must be at least 1")
    return value


def campaign(
    target: Annotated[str, typer.Argument(metavar="GRID.toml | report",
                                          help="The grid file to fly, or 'report' to re-render a results file.")],
    results_file: Annotated[Path | None, typer.Argument(metavar="[FILE]",
                                                        help="With 'report': the results.parquet.")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Output folder (results, map, summary).")] = None,
    workers: Annotated[int | None, typer.Option("--workers", help="Local worker processes (default: all cores).")]
    = None,
    ray: Annotated[str | None, typer.Option(
        "--ray", metavar="ADDRESS",
        help="Run the tasks on Ray: 'auto' (the running cluster), 'local' (start one here) or ray://HOST:PORT.")]
    = None,
) -> None:
    """Survivability campaign: which motor faults the companion saves, against PX4 alone, in simulated time."""
    try:
        if target == REPORT:
            _report(results_file)
        else:
            _fly(Path(target), results_file, out, _workers(workers), ray)
    except CompanionError as e:
        raise fail(e) from None


def _report(results_file: Path | None) -> None:
    from companion.campaign.report import render, smallest_table
    from companion.campaign.results import read_rows

    if results_file is None:
        raise InputError("campaign report: give the results file (DIR/results.parquet)")
    if not results_file.is_file():
        raise InputError(f"campaign report {results_file}: no such file")
    rows = read_rows(results_file)
    if not rows:
        raise InputError(f"campaign report {results_file}: no flights in it")
    doc = render(rows, results_file.parent)
    typer.echo(smallest_table(doc["smallest_savable"]))


def _fly(grid_path: Path, extra: Path | None, out: Path | None, workers: int | None, ray: str | None) -> None:
    from companion.campaign.grid import load_grid
    from companion.campaign.report import RunInfo, render, smallest_table
    from companion.campaign.runner import run_campaign

    if extra is not None:
        raise InputError(f"campaign {grid_path}: unexpected argument {extra} (the output folder goes in --out)")
    if out is None:
        raise InputError("--out: give the output folder")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: is a file, expected a folder")
    if ray is not None and workers is not None:
        raise InputError("--workers: not with --ray (Ray uses the cluster's CPUs)")
    grid = load_grid(grid_path)
    run = run_campaign(grid, out, workers, ray, _Progress())
    doc = render(run.rows, out, RunInfo(run.wall_s, run.workers, run.engine, 2 * run.flown_cases))
    typer.echo(smallest_table(doc["smallest_savable"]))
    counts = doc["counts"]
    typer.echo(f"{doc['flights']} flights ({run.skipped_cases} cases already done); companion saved "
               f"{doc['saved']['companion']}, PX4 alone {doc['saved']['px4']}; "
               f"{counts['companion']['crashed']} / {counts['px4']['crashed']} crashed; "
               f"{doc['flights_per_core_minute'] or 0:.1f} flights per core-minute; wall {run.wall_s:.0f} s")
