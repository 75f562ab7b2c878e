"""The flight record ("black box"): JSONL written by a background thread so the control loop never blocks.

Each line is one JSON object with ``type`` and ``t_s`` (seconds on the service's monotonic clock since start)
plus type-specific fields. Types written by the service: ``state`` (state-machine transitions), ``telemetry``
(position/velocity/attitude), ``actuator_outputs``, ``esc_status``, ``esc_info`` (the detector's inputs, in the
format ``companion detect`` replays), ``report`` (detector reports), ``plan`` (the companion.plan/1 document),
``setpoint`` (what was sent), ``param`` (parameter changes with old and new values) and ``event``.

A write only appends to a queue (no lock, no thread wakeup: the service writes ~160 lines a second while
monitoring); the writer thread wakes every ``FLUSH_PERIOD_S``, encodes what came and writes it with one flush,
so a process that dies without closing the record loses at most the last ``FLUSH_PERIOD_S`` of it. A field that
arrives as JSON text (MAVSDK's message fields) is written as it came, not decoded and encoded again.
"""

from __future__ import annotations

import json
import logging
import threading
from collections import deque
from pathlib import Path
from typing import Any, TextIO

from companion.errors import InputError
from companion.fileformats import check_writable, json_safe

log = logging.getLogger(__name__)

FLUSH_PERIOD_S = 0.1  # the writer's wakeup period: the most of the record a crash can lose
_SEPARATORS = (",", ":")
# what JSON text that json.loads accepts may hold and a JSONL line may not: NaN / Infinity tokens, a line break
# (of ASCII only these two; any other character str.splitlines breaks at is not ASCII)
_NOT_AS_IS = ("NaN", "Infinity", "\n", "\r")


def _line(item: dict[str, Any]) -> str:
    """One JSONL line; NaN and Inf (which JSON cannot hold) become null."""
    try:
        return json.dumps(item, separators=_SEPARATORS, allow_nan=False) + "\n"
    except ValueError:  # a NaN or Inf somewhere (rare): the recursive replacement only then
        return json.dumps(json_safe(item), separators=_SEPARATORS, allow_nan=False) + "\n"


def _encoded_line(type_: str, t_s: float, key: str, json_text: str) -> str:
    """One JSONL line whose field ``key`` is already JSON text (an object or array ``json.loads`` accepts)."""
    if not json_text.isascii() or any(token in json_text for token in _NOT_AS_IS):  # rare: made safe
        return _line({"type": type_, "t_s": t_s, key: json.loads(json_text)})
    return f'{{"type":{json.dumps(type_)},"t_s":{t_s!r},{json.dumps(key)}:{json_text}}}\n'


class FlightRecord:
    """Append-only JSONL writer; :meth:`write` never blocks (records are dropped if the disk cannot keep up).

    The file is opened when the record is entered, in the caller's thread: a path that cannot be written is an
    :class:`InputError` naming ``field`` (the option or key it came from) before anything runs without a record.
    """

    def __init__(self, path: str | Path | None, max_queue: int = 20000, field: str = "record.path") -> None:
        self._path = Path(path) if path is not None else None
        self._field = field
        self._max_queue = max_queue
        # deque.append and popleft are atomic: writers and the writer thread share it without a lock; an item is
        # (type, t, fields) or (type, t, key, JSON text)
        self._pending: deque[tuple[str, float, dict[str, Any]] | tuple[str, float, str, str]] = deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._refused = 0  # queue full (counted by writers)
        self._lost = 0  # not encodable, or after a write failed (counted by the writer thread)

    @property
    def dropped(self) -> int:
        """Records that did not reach the file (queue full, not encodable, or the disk failed)."""
        return self._refused + self._lost

    def __enter__(self) -> FlightRecord:
        if self._path is not None:
            check_writable(self._path, self._field, create_parents=True)
            try:
                self._path.parent.mkdir(parents=True, exist_ok=True)
                f = self._path.open("a", encoding="utf-8")
            except OSError as e:
                raise InputError(f"{self._field} {self._path}: cannot write: {e.strerror or e}") from None
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, args=(f,), name="flight-record", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def write(self, type_: str, t_s: float, **fields: Any) -> None:
        self._queue((type_, t_s, fields))

    def write_encoded(self, type_: str, t_s: float, key: str, json_text: str) -> None:
        """A line with one field, ``key``, whose value is JSON text already (a message's fields as MAVSDK delivers
        them, which ``json.loads`` accepted): written as it is; NaN and Infinity in it become null."""
        self._queue((type_, t_s, key, json_text))

    def _queue(self, item: tuple[str, float, dict[str, Any]] | tuple[str, float, str, str]) -> None:
        if self._thread is None:
            return
        if len(self._pending) >= self._max_queue:
            self._refused += 1
            return
        self._pending.append(item)

    def close(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=5.0)
            self._thread = None
            if self.dropped:
                log.warning("flight record dropped %d records (disk too slow or failed)", self.dropped)

    def _run(self, f: TextIO) -> None:
        writing = True
        try:
            while True:
                stopping = self._stop.wait(FLUSH_PERIOD_S)
                writing = self._write_batch(f, writing)
                if stopping:  # everything written before close() is in the batch just written
                    return
        finally:
            try:
                f.close()
            except OSError as e:
                if writing:
                    self._write_failed(e)

    def _write_batch(self, f: TextIO, writing: bool) -> bool:
        """Encode and write what is queued (one write and flush); returns whether the file still takes lines."""
        pending = self._pending
        n = len(pending)
        if not writing:  # keep draining so the queue never fills and writers never drop for it
            for _ in range(n):
                pending.popleft()
            self._lost += n
            return False
        lines = []
        for _ in range(n):
            item = pending.popleft()
            try:
                if len(item) == 4:
                    lines.append(_encoded_line(item[0], round(item[1], 6), item[2], item[3]))
                else:
                    lines.append(_line({"type": item[0], "t_s": round(item[1], 6), **item[2]}))
            except (TypeError, ValueError, RecursionError) as e:  # a value JSON cannot hold: lose the line
                log.warning("flight record: line dropped (%s)", e)
                self._lost += 1
        if not lines:
            return True
        try:
            f.write("".join(lines))
            f.flush()
        except OSError as e:  # disk full, device gone: the flight goes on without its record
            self._lost += len(lines)
            self._write_failed(e)
            return False
        return True

    def _write_failed(self, err: OSError) -> None:
        log.error("flight record %s: write failed (%s); recording stops", self._path, err.strerror or err)
