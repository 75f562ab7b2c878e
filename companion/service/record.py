"""The flight record ("black box"): JSONL written by a background thread so the control loop never blocks.

Each line is one JSON object with ``type`` and ``t_s`` (seconds on the service's monotonic clock since start)
plus type-specific fields. Types written by the service: ``state`` (state-machine transitions), ``telemetry``
(position/velocity/attitude), ``actuator_outputs``, ``esc_status``, ``esc_info`` (the detector's inputs, in the
format ``companion detect`` replays), ``report`` (detector reports), ``plan`` (the companion.plan/1 document),
``setpoint`` (what was sent), ``param`` (parameter changes with old and new values) and ``event``.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from pathlib import Path
from typing import Any, TextIO

from companion.errors import InputError
from companion.fileformats import check_writable, json_safe

log = logging.getLogger(__name__)

_STOP = object()


class FlightRecord:
    """Append-only JSONL writer; :meth:`write` never blocks (records are dropped if the disk cannot keep up).

    The file is opened when the record is entered, in the caller's thread: a path that cannot be written is an
    :class:`InputError` naming ``field`` (the option or key it came from) before anything runs without a record.
    """

    def __init__(self, path: str | Path | None, max_queue: int = 20000, field: str = "record.path") -> None:
        self._path = Path(path) if path is not None else None
        self._field = field
        self._queue: queue.Queue[object] = queue.Queue(maxsize=max_queue)
        self._thread: threading.Thread | None = None
        self.dropped = 0

    def __enter__(self) -> FlightRecord:
        if self._path is not None:
            check_writable(self._path, self._field, create_parents=True)
            try:
                self._path.parent.mkdir(parents=True, exist_ok=True)
                f = self._path.open("a", encoding="utf-8")
            except OSError as e:
                raise InputError(f"{self._field} {self._path}: cannot write: {e.strerror or e}") from None
            self._thread = threading.Thread(target=self._run, args=(f,), name="flight-record", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def write(self, type_: str, t_s: float, **fields: Any) -> None:
        if self._thread is None:
            return
        try:
            self._queue.put_nowait({"type": type_, "t_s": round(t_s, 6), **fields})
        except queue.Full:
            self.dropped += 1

    def close(self) -> None:
        if self._thread is not None:
            self._queue.put(_STOP)
            self._thread.join(timeout=5.0)
            self._thread = None
            if self.dropped:
                log.warning("flight record dropped %d records (disk too slow or failed)", self.dropped)

    def _run(self, f: TextIO) -> None:
        writing = True
        try:
            while (item := self._queue.get()) is not _STOP:
                if not writing:  # keep draining so writers and close() never block
                    self.dropped += 1
                    continue
                try:
                    line = json.dumps(json_safe(item), separators=(",", ":"))
                except (TypeError, ValueError) as e:  # a value JSON cannot hold: lose the line, not the record
                    log.warning("flight record: line dropped (%s)", e)
                    self.dropped += 1
                    continue
                try:
                    f.write(line + "\n")
                    if self._queue.empty():
                        f.flush()
                except OSError as e:  # disk full, device gone: the flight goes on without its record
                    self._write_failed(e)
                    writing = False
        finally:
            try:
                f.close()
            except OSError as e:
                if writing:
                    self._write_failed(e)

    def _write_failed(self, err: OSError) -> None:
        log.error("flight record %s: write failed (%s); recording stops", self._path, err.strerror or err)
