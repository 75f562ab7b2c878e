"""What a person looks at after a campaign: the survivability map, the smallest savable fraction, the summary.

- ``map.png``: fraction vs altitude, one row of panels per law and telemetry mode, the companion beside PX4
  alone; each cell coloured by the share of its flights saved (not crashed), annotated ``saved/flown``.
- the smallest savable fraction per law, telemetry, motor and altitude: the smallest fraction from which on
  every flight of that row was saved (``-`` when even the largest fraction was not), companion vs PX4 alone.
- ``summary.json`` (``companion.campaign/1``): counts by outcome per pilot, the table, and the throughput.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.campaign.flight import OUTCOMES, PILOTS

log = logging.getLogger(__name__)

SCHEMA = "companion.campaign/1"
MAP_NAME = "map.png"
SUMMARY_NAME = "summary.json"
PILOT_TITLES = {"companion": "companion", "px4": "PX4 alone"}
SECONDS_PER_MINUTE = 60.0
MAP_DPI = 120


def saved(row: dict[str, Any]) -> bool:
    return bool(row["outcome"] != "crashed")


@dataclass(frozen=True)
class RunInfo:
    """How the results were produced (absent when re-rendering from the results file alone)."""

    wall_s: float
    workers: int
    engine: str
    flights: int  # flown by that run


def _smallest(rows: list[dict[str, Any]]) -> float | None:
    by_fraction: dict[float, bool] = {}
    for r in rows:
        by_fraction[r["fraction"]] = by_fraction.get(r["fraction"], True) and saved(r)
    smallest = None
    for fraction in sorted(by_fraction, reverse=True):
        if not by_fraction[fraction]:
            break
        smallest = fraction
    return smallest


def smallest_savable(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per (law, telemetry, motor, altitude): the smallest savable fraction for each pilot."""
    groups: dict[tuple[str, str, int, float], dict[str, list[dict[str, Any]]]] = {}
    for r in rows:
        key = (r["law"], r["telemetry"], r["motor"], r["altitude_m"])
        groups.setdefault(key, {p: [] for p in PILOTS})[r["pilot"]].append(r)
    return [
        {"law": law, "telemetry": telemetry, "motor": motor, "altitude_m": altitude,
         **{pilot: _smallest(flights[pilot]) for pilot in PILOTS}}
        for (law, telemetry, motor, altitude), flights in sorted(groups.items())
    ]


def _fmt(fraction: float | None) -> str:
    return "-" if fraction is None else f"{fraction:.2f}"


def smallest_table(entries: list[dict[str, Any]]) -> str:
    """The smallest-savable table as Markdown."""
    lines = ["| law | telemetry | motor | altitude m | companion | PX4 alone |", "|---|---|---|---|---|---|"]
    lines += [f"| {e['law']} | {e['telemetry']} | {e['motor']} | {e['altitude_m']:g} | {_fmt(e['companion'])} | "
              f"{_fmt(e['px4'])} |" for e in entries]
    return "\n".join(lines)


def summary(rows: list[dict[str, Any]], run: RunInfo | None = None) -> dict[str, Any]:
    """The ``companion.campaign/1`` document."""
    counts = {p: dict.fromkeys(OUTCOMES, 0) for p in PILOTS}
    for r in rows:
        counts[r["pilot"]][r["outcome"]] += 1
    cpu_s = sum(r["cpu_s"] for r in rows)
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "flights": len(rows),
        "cases": len({r["case_id"] for r in rows}),
        "counts": counts,
        "saved": {p: sum(saved(r) for r in rows if r["pilot"] == p) for p in PILOTS},
        "cpu_s_per_flight": cpu_s / len(rows) if rows else None,
        # CPU time of the flights themselves (what a core spends per flight, without pool or start-up overhead)
        "flights_per_core_minute": SECONDS_PER_MINUTE * len(rows) / cpu_s if cpu_s > 0 else None,
        "smallest_savable": smallest_savable(rows),
    }
    if run is not None:
        doc["run"] = {
            "engine": run.engine, "workers": run.workers, "wall_s": run.wall_s, "flights": run.flights,
            # wall clock on all workers: the throughput an operator sees, start-up and stragglers included
            "flights_per_core_minute": (SECONDS_PER_MINUTE * run.flights / (run.wall_s * run.workers)
                                        if run.wall_s > 0 and run.flights else None),
        }
    return doc


def plot_map(rows: list[dict[str, Any]], path: Path) -> None:
    """The survivability map (see the module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(r["law"], r["telemetry"]) for r in rows})
    fractions = sorted({r["fraction"] for r in rows})
    altitudes = sorted({r["altitude_m"] for r in rows})
    panel_w = 1.2 + 0.3 * len(fractions)
    panel_h = 1.0 + 0.35 * len(altitudes)
    fig, axes = plt.subplots(len(panels), len(PILOTS), squeeze=False, layout="constrained",
                             figsize=(len(PILOTS) * panel_w + 1.2, len(panels) * panel_h + 0.5))
    image = None
    for i, (law, telemetry) in enumerate(panels):
        for j, pilot in enumerate(PILOTS):
            ax = axes[i][j]
            share = [[float("nan")] * len(fractions) for _ in altitudes]
            for a, altitude in enumerate(altitudes):
                for f, fraction in enumerate(fractions):
                    cell = [r for r in rows if r["pilot"] == pilot and r["law"] == law
                            and r["telemetry"] == telemetry and r["altitude_m"] == altitude
                            and r["fraction"] == fraction]
                    if not cell:
                        continue
                    n_saved = sum(saved(r) for r in cell)
                    share[a][f] = n_saved / len(cell)
                    ax.text(f, a, f"{n_saved}/{len(cell)}", ha="center", va="center", fontsize=6)
            image = ax.imshow(share, origin="lower", aspect="auto", cmap="RdYlGn", vmin=0.0, vmax=1.0)
            ax.set_xticks(range(len(fractions)), [f"{x:g}" for x in fractions], fontsize=7, rotation=90)
            ax.set_yticks(range(len(altitudes)), [f"{a:g}" for a in altitudes], fontsize=7)
            ax.set_title(f"{PILOT_TITLES[pilot]}: {law}, {telemetry}", fontsize=9)
            ax.set_xlabel("motor limit (fraction)", fontsize=8)
            ax.set_ylabel("altitude [m]", fontsize=8)
    if image is not None:
        fig.colorbar(image, ax=axes, label="share saved (not crashed)", shrink=0.8)
    fig.suptitle(f"Survivability: {len(rows)} flights, {rows[0]['profile'] if rows else ''}", fontsize=10)
    fig.savefig(path, dpi=MAP_DPI)
    plt.close(fig)


def render(rows: list[dict[str, Any]], out: Path, run: RunInfo | None = None) -> dict[str, Any]:
    """Write ``map.png`` and ``summary.json`` into ``out``; returns the summary."""
    doc = summary(rows, run)
    plot_map(rows, out / MAP_NAME)
    tmp = out / f".{SUMMARY_NAME}.tmp"
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    tmp.replace(out / SUMMARY_NAME)
    return doc
