"""Shared file-format helpers: validated TOML documents, JSONL records read defensively, JSON without NaN."""

from __future__ import annotations

import json
import math
import os
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from companion.errors import ConfigError, InputError

M = TypeVar("M", bound=BaseModel)

# Recorded times (seconds on the recorder's clock) beyond this are not a clock anyone flies with: a corrupt
# line. A service left running for a year stays three orders of magnitude below it.
MAX_RECORD_TIME_S = 1e10


def _format_loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part + 1}]"  # list items (motors, landing sites) are numbered from 1, as in PX4
        else:
            out += ("." if out else "") + part
    return out or "<document>"


def validation_problems(err: ValidationError) -> list[str]:
    """One ``section.field: reason`` line per pydantic error."""
    problems = []
    for e in err.errors():
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif e["type"] == "missing":
            msg = "missing field"
        elif e["type"] == "value_error":
            msg = msg.removeprefix("Value error, ")
        loc = tuple(e["loc"])
        problems.append(f"{_format_loc(loc)}: {msg}" if loc else msg)
    return problems


def parse_toml_model(text: str, source: str, model: type[M]) -> M:
    """Parse TOML text and validate it as ``model``; any failure is a :class:`ConfigError` naming the field."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(source, [f"not valid TOML: {e}"]) from None
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise ConfigError(source, validation_problems(e)) from None


def read_text(path: str | Path) -> tuple[str, str]:
    """(text, source name) of a file; an unreadable file is a :class:`ConfigError` naming it."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8"), str(p)
    except OSError as e:
        raise ConfigError(str(p), [f"cannot read: {e.strerror or e}"]) from None
    except UnicodeDecodeError as e:
        raise ConfigError(str(p), [f"not a text file (invalid UTF-8 at byte {e.start})"]) from None


def record_time(value: object) -> float | None:
    """A record line's time stamp in seconds, or None when it is missing, not a number or implausible."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    t = float(value)
    return t if math.isfinite(t) and abs(t) <= MAX_RECORD_TIME_S else None


def iter_jsonl(path: Path) -> Iterator[dict[str, Any] | None]:
    """The JSON objects of a JSONL file, one per non-blank line, streamed (never the whole file in memory).

    A line that is not a JSON object (bad syntax, a 5000-digit integer, an array) yields None so the caller
    can count it; a file that cannot be read or is not text is an :class:`InputError` naming it.
    """
    try:
        with path.open(encoding="utf-8") as f:
            for line in f:
                if not line.strip():
                    continue
                try:
                    obj = json.loads(line)
                except (ValueError, RecursionError):  # JSONDecodeError, int digit limit, absurd nesting
                    yield None
                    continue
                yield obj if isinstance(obj, dict) else None
    except OSError as e:
        raise InputError(f"{path}: cannot read: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: not a JSONL text file ({e.reason})") from None


def json_safe(value: Any) -> Any:
    """JSON has no NaN or Inf: replace them by null, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def check_writable(path: str | Path, field: str, create_parents: bool = False) -> Path:
    """Refuse an output path that cannot be written, before any work is done (nothing is created here).

    ``field`` names the option or configuration key in the message. With ``create_parents`` (a writer that makes
    its folders) missing folders are fine when the nearest existing one is writable; otherwise the folder must
    exist.
    """
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{field} {p}: is a directory, expected a file name")
    if p.exists():
        if not os.access(p, os.W_OK):
            raise InputError(f"{field} {p}: the file is not writable")
        return p
    parent = p.parent
    while create_parents and not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.exists():
        raise InputError(f"{field} {p}: no such directory {parent}")
    if not parent.is_dir():
        raise InputError(f"{field} {p}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{field} {p}: cannot create files in {parent}")
    return p
