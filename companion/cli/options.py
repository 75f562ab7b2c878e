"""Option parsing shared by every CLI command (``--motor-limit``, coordinates, output paths), with clear errors.

Every check here runs before a command does any work, so bad input exits 2 with one line naming the option
and nothing is flown, planned or written.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer

from companion.errors import InputError
from companion.fileformats import check_writable
from companion.model.motor import DegradationLaw
from companion.profile import BUNDLED_PROFILES, Vehicle, scaled_vehicle
from companion.sim.config import MAX_PROP_SCALE, MIN_PROP_SCALE

N_MOTORS = 4
DEFAULT_PROFILE = "s500"

ProfileOption = Annotated[
    str,
    typer.Option(
        "--profile",
        metavar="NAME|PATH",
        help=f"Vehicle profile: a bundled name ({', '.join(BUNDLED_PROFILES)}) or a TOML file.",
    ),
]


# a vehicle differing from its profile by more than this factor is another vehicle, not a mismatch to test
MAX_VEHICLE_SCALE = 2.0
MassScaleOption = Annotated[
    float,
    typer.Option("--mass-scale", metavar="FACTOR",
                 help="Fly a vehicle this much heavier than its profile (mass and inertia; 1.15 = 15 % heavier)."),
]
PropScaleOption = Annotated[
    list[str] | None,
    typer.Option("--motor-thrust-scale", metavar="MOTOR:FACTOR",
                 help="One propeller's thrust over the profile's, repeatable (2:0.9 = motor 2's prop 10 % weaker)."),
]
ThrustScaleOption = Annotated[
    float,
    typer.Option("--thrust-scale", metavar="FACTOR",
                 help="Fly propellers giving this fraction of the profile's thrust (0.85 = 15 % weaker)."),
]


def check_scale(value: float, name: str) -> float:
    """A vehicle-vs-profile factor in (1/MAX_VEHICLE_SCALE, MAX_VEHICLE_SCALE)."""
    if not (math.isfinite(value) and 1.0 / MAX_VEHICLE_SCALE <= value <= MAX_VEHICLE_SCALE):
        raise InputError(f"{name} {value}: must be a factor between {1.0 / MAX_VEHICLE_SCALE:g} and "
                         f"{MAX_VEHICLE_SCALE:g}")
    return value


def true_vehicle(vehicle: Vehicle, mass_scale: float, thrust_scale: float) -> Vehicle:
    """The vehicle to simulate: the profile, heavier or with weaker propellers as asked (options checked)."""
    check_scale(mass_scale, "--mass-scale")
    check_scale(thrust_scale, "--thrust-scale")
    if mass_scale == 1.0 and thrust_scale == 1.0:
        return vehicle
    return scaled_vehicle(vehicle, mass_scale, thrust_scale)


def flag(*names: str, help: str) -> Any:
    """A boolean on/off flag (``--dry-run``), shown in ``--help`` without a value placeholder."""
    return typer.Option(*names, help=help, metavar="")


def fail(err: Exception, code: int = 2) -> typer.Exit:
    """Print a clean one-line error (no traceback) and return the Exit to raise: ``raise fail(e) from None``."""
    typer.echo(f"error: {err}", err=True)
    return typer.Exit(code)


def parse_motor_limits(specs: Sequence[str] | None, n_motors: int = N_MOTORS) -> tuple[float, ...]:
    """``["2:0.6", "all:0.9"]`` -> per-motor speed limits in PX4 order (1-based motor numbers).

    ``all:E`` first, then single motors, so ``--motor-limit all:0.9 --motor-limit 2:0.6`` works as read; a motor
    given twice, ``all`` given twice or after a single motor (which it would silently override) is an error.
    """
    return _per_motor(specs, "--motor-limit", "FRACTION", (0.0, 1.0), n_motors)


def parse_prop_scales(specs: Sequence[str] | None, n_motors: int = N_MOTORS) -> tuple[float, ...]:
    """``["2:0.9"]`` -> each propeller's thrust over the profile's (``--motor-thrust-scale``), as
    :func:`parse_motor_limits` reads its specs."""
    return _per_motor(specs, "--motor-thrust-scale", "FACTOR", (MIN_PROP_SCALE, MAX_PROP_SCALE), n_motors)


def _per_motor(
    specs: Sequence[str] | None, option: str, what: str, bounds: tuple[float, float], n_motors: int
) -> tuple[float, ...]:
    lo, hi = bounds
    values = [1.0] * n_motors
    given: set[int] = set()
    seen_all = False
    for spec in specs or ():
        motor, sep, value = spec.partition(":")
        if not sep:
            raise InputError(f"{option} {spec!r}: expected MOTOR:{what}, e.g. 2:0.6 or all:0.8")
        try:
            e = float(value)
        except ValueError:
            raise InputError(f"{option} {spec!r}: {value!r} is not a number") from None
        if not math.isfinite(e) or not lo <= e <= hi:
            raise InputError(f"{option} {spec!r}: the {what.lower()} must be in [{lo:g}, {hi:g}], got {value}")
        if motor.strip().lower() == "all":
            if seen_all or given:
                raise InputError(f"{option} {spec!r}: 'all' must come first and only once")
            seen_all = True
            values = [e] * n_motors
            continue
        try:
            idx = int(motor)
        except ValueError:
            raise InputError(f"{option} {spec!r}: motor must be 1..{n_motors} or 'all'") from None
        if not 1 <= idx <= n_motors:
            raise InputError(f"{option} {spec!r}: motor must be 1..{n_motors} (PX4 numbering), got {idx}")
        if idx in given:
            raise InputError(f"{option} {spec!r}: motor {idx} is given more than once")
        given.add(idx)
        values[idx - 1] = e
    return tuple(values)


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


def check_seed(seed: int, name: str = "--seed") -> int:
    """Random seeds are non-negative integers (numpy's generators reject anything else)."""
    if seed < 0:
        raise InputError(f"{name} {seed}: must be a non-negative integer")
    return seed


def check_number(value: float, name: str, unit: str, *, minimum: float = 0.0, positive: bool = False) -> float:
    """A finite number at or above ``minimum`` (strictly above when ``positive``), named with its unit."""
    if not math.isfinite(value) or value < minimum or (positive and value <= minimum):
        bound = f"> {minimum:g}" if positive else f">= {minimum:g}"
        raise InputError(f"{name} {value}: must be a finite number {bound} {unit}")
    return value


def check_output(path: str | Path | None, name: str, create_parents: bool = False) -> Path | None:
    """An output file's path (``--json FILE``) is writable; ``-`` and None pass. ``create_parents``: the writer
    makes missing folders (the flight record does)."""
    if path is None or str(path) == "-":
        return None
    return check_writable(path, name, create_parents)


def check_plot(path: Path | None, name: str = "--plot") -> Path | None:
    """A plot's path: matplotlib installed, a format it writes (by the suffix), a writable place."""
    if path is None:
        return None
    if importlib.util.find_spec("matplotlib") is None:
        raise InputError(f"{name} needs matplotlib: pip install 'companion[plot]' (or pip install matplotlib)")
    from matplotlib.backend_bases import FigureCanvasBase

    formats = FigureCanvasBase.get_supported_filetypes()
    suffix = path.suffix.lower().lstrip(".")
    if suffix not in formats:
        raise InputError(f"{name} {path}: unknown image format {suffix!r}; use one of {', '.join(sorted(formats))}")
    return check_writable(path, name)
