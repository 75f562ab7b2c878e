"""Scenario record: ground truth and events as JSON lines, for tests and plots.

Line kinds: ``header`` (first line: profile, rates, home, config), ``state`` (true state in the paper's ENU /
FLU frame, rotor speeds, commands, motor effectiveness and laws, mode, armed) and ``event`` (fault onset,
mode changes, arming, touchdown with its speed, crash, failsafes ...). Every line has the sim time ``t``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from companion.errors import InputError
from companion.fileformats import json_safe

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Event:
    """Something that happened at sim time ``t_s``."""

    t_s: float
    kind: str
    data: Mapping[str, Any] = field(default_factory=dict)


class Recorder:
    """Appends JSON lines to a file; flushes at most every ``flush_every`` lines to keep the loop cheap."""

    def __init__(self, path: Path, header: Mapping[str, Any], flush_every: int = 50) -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._f: IO[str] | None = path.open("w", encoding="utf-8")
        except OSError as e:
            raise InputError(f"record {path}: cannot open for writing: {e.strerror or e}") from None
        self.path = path
        self._flush_every = flush_every
        self._pending = 0
        self._write({"kind": "header", "t": 0.0, **header})

    def _write(self, obj: Mapping[str, Any]) -> None:
        if self._f is None:
            return
        self._f.write(json.dumps(json_safe(dict(obj)), separators=(",", ":")) + "\n")
        self._pending += 1
        if self._pending >= self._flush_every:
            self._f.flush()
            self._pending = 0

    def state(self, t_s: float, fields: Mapping[str, Any]) -> None:
        self._write({"kind": "state", "t": round(t_s, 6), **fields})

    def event(self, ev: Event) -> None:
        self._write({"kind": "event", "t": round(ev.t_s, 6), "event": ev.kind, **ev.data})
        if self._f is not None:
            self._f.flush()
            self._pending = 0

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def read_record(path: Path) -> list[dict[str, Any]]:
    """Load a record (one dict per line)."""
    with path.open(encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]
