"""Option parsing shared by every CLI command (``--motor-limit``, coordinates), with clear errors."""

from __future__ import annotations

import math
from collections.abc import Sequence

import typer

from companion.errors import InputError
from companion.model.motor import DegradationLaw

N_MOTORS = 4


def fail(err: Exception, code: int = 2) -> typer.Exit:
    """Print a clean one-line error (no traceback) and return the Exit to raise: ``raise fail(e) from None``."""
    typer.echo(f"error: {err}", err=True)
    return typer.Exit(code)


def parse_motor_limits(specs: Sequence[str] | None, n_motors: int = N_MOTORS) -> tuple[float, ...]:
    """``["2:0.6", "all:0.9"]`` -> per-motor speed limits in PX4 order (1-based motor numbers).

    Later entries override earlier ones, so ``--motor-limit all:0.9 --motor-limit 2:0.6`` works as read.
    """
    limits = [1.0] * n_motors
    for spec in specs or ():
        motor, sep, value = spec.partition(":")
        if not sep:
            raise InputError(f"--motor-limit {spec!r}: expected MOTOR:FRACTION, e.g. 2:0.6 or all:0.8")
        try:
            e = float(value)
        except ValueError:
            raise InputError(f"--motor-limit {spec!r}: {value!r} is not a number") from None
        if not math.isfinite(e) or not 0.0 <= e <= 1.0:
            raise InputError(f"--motor-limit {spec!r}: the fraction must be in [0, 1], got {value}")
        if motor.strip().lower() == "all":
            limits = [e] * n_motors
            continue
        try:
            idx = int(motor)
        except ValueError:
            raise InputError(f"--motor-limit {spec!r}: motor must be 1..{n_motors} or 'all'") from None
        if not 1 <= idx <= n_motors:
            raise InputError(f"--motor-limit {spec!r}: motor must be 1..{n_motors} (PX4 numbering), got {idx}")
        limits[idx - 1] = e
    return tuple(limits)


def parse_law(text: str) -> DegradationLaw:
    """``--law cap|scale`` -> the motor degradation law."""
    t = text.strip().lower()
    if t == "cap":
        return "cap"
    if t == "scale":
        return "scale"
    raise InputError(f"--law {text!r}: expected 'cap' or 'scale'")


def parse_vector3(text: str, name: str) -> tuple[float, float, float]:
    """``"100,100,20"`` -> (100.0, 100.0, 20.0); finite numbers only."""
    parts = text.split(",")
    if len(parts) != 3:
        raise InputError(f"{name} {text!r}: expected three comma-separated numbers, e.g. 100,100,20")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise InputError(f"{name} {text!r}: not numbers") from None
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{name} {text!r}: values must be finite")
    return values[0], values[1], values[2]
