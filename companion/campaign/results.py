"""The results file: one parquet row per flight, written so that a killed campaign loses at most a few seconds.

The whole table is rewritten to a temporary file and renamed over ``results.parquet`` (atomic on POSIX) every
few seconds; a restarted campaign reads it and skips every case whose two flights are in it.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from companion.campaign.flight import PILOTS
from companion.errors import InputError

log = logging.getLogger(__name__)

SCHEMA = pa.schema([
    ("case_id", pa.string()), ("pilot", pa.string()), ("profile", pa.string()),
    ("motor", pa.int64()), ("law", pa.string()), ("fraction", pa.float64()), ("altitude_m", pa.float64()),
    ("telemetry", pa.string()), ("seed", pa.int64()), ("onset_s", pa.float64()), ("gust_mps2", pa.float64()),
    ("start_east_m", pa.float64()), ("start_north_m", pa.float64()), ("planner_latency_s", pa.float64()),
    ("observe_s", pa.float64()), ("max_flight_s", pa.float64()),
    ("outcome", pa.string()), ("service_outcome", pa.string()), ("service_reason", pa.string()),
    ("detection_latency_s", pa.float64()), ("engage_latency_s", pa.float64()),
    ("calibrated_thrust_to_weight", pa.float64()),
    ("impact_vertical_mps", pa.float64()), ("impact_horizontal_mps", pa.float64()),
    ("distance_from_site_m", pa.float64()), ("max_tilt_deg", pa.float64()), ("max_spin_dps", pa.float64()),
    ("flight_s", pa.float64()), ("cpu_s", pa.float64()),
])
RESULTS_NAME = "results.parquet"
# columns added after the first results files were written: an older file reads them as null
LATER_COLUMNS = frozenset({"calibrated_thrust_to_weight"})


def read_rows(path: Path) -> list[dict[str, Any]]:
    """Rows of a results file ([] when there is none); a file that is not one of ours is an InputError."""
    if not path.exists():
        return []
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as e:
        raise InputError(f"{path}: not a readable results file ({e})") from None
    missing = set(SCHEMA.names) - set(table.column_names)
    if missing - LATER_COLUMNS:
        raise InputError(f"{path}: not a campaign results file (no column {sorted(missing - LATER_COLUMNS)[0]})")
    rows: list[dict[str, Any]] = table.select([n for n in SCHEMA.names if n not in missing]).to_pylist()
    return [{**r, **dict.fromkeys(missing)} for r in rows]


def finished_cases(rows: Iterable[dict[str, Any]]) -> set[str]:
    """Case ids with both flights (companion and PX4 alone) present."""
    pilots: dict[str, set[str]] = {}
    for r in rows:
        pilots.setdefault(r["case_id"], set()).add(r["pilot"])
    return {case for case, flown in pilots.items() if flown >= set(PILOTS)}


def write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    """Replace ``path`` with ``rows`` atomically."""
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(pa.Table.from_pylist(rows, schema=SCHEMA), tmp)
    os.replace(tmp, path)
