"""Shared file-format helpers: validated TOML documents and JSON that never carries NaN."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from companion.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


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
        problems.append(f"{_format_loc(tuple(e['loc']))}: {msg}")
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


def json_safe(value: Any) -> Any:
    """JSON has no NaN or Inf: replace them by null, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value
