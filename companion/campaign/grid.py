"""A campaign's grid file (TOML), validated, and its expansion into cases.

```toml
profile = "s500"                     # a bundled profile or a profile file (relative to the grid file)

[grid]                               # every key a list; one case per combination
motors = [1, 2, 3, 4]
laws = ["cap"]                       # cap | scale
fractions = [0.3, 0.5, 0.7, 0.9]
altitudes_m = [10.0, 20.0, 40.0]
telemetry = ["esc", "outputs"]       # ESC rpm telemetry, or actuator outputs only (like PX4 SIH)
seeds = [1, 2]
onsets_s = [2.0]                     # optional: fault onset after the start (default [2.0])
gusts_mps2 = [0.0]                   # optional: gust level, 1 sigma (default [0.0])

[flight]                             # optional, defaults shown
start_east_m = 100.0                 # the start about the landing site at home
start_north_m = 100.0
planner_latency_s = 0.1              # simulated time from a planning request to its result
observe_s = 15.0                     # a vehicle nobody acted on is "flying" this long after the onset
max_flight_s = 150.0
```
"""

from __future__ import annotations

import itertools
import logging
import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from companion.campaign.flight import Case
from companion.errors import ConfigError
from companion.profile import load_profile

log = logging.getLogger(__name__)

N_MOTORS = 4
Fraction = Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
MIN_ALTITUDE_M = 2.0  # the service acts above 1.5 m
MAX_ALTITUDE_M = 500.0


def _nonempty_unique(values: list[object]) -> list[object]:
    if not values:
        raise ValueError("must list at least one value")
    if len(set(values)) != len(values):
        raise ValueError("lists a value twice")
    return values


class GridAxes(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    motors: list[Annotated[int, Field(ge=1, le=N_MOTORS)]]
    laws: list[Literal["cap", "scale"]]
    fractions: list[Fraction]
    altitudes_m: list[Annotated[float, Field(ge=MIN_ALTITUDE_M, le=MAX_ALTITUDE_M, allow_inf_nan=False)]]
    telemetry: list[Literal["esc", "outputs"]]
    seeds: list[Annotated[int, Field(ge=0)]]
    onsets_s: list[Annotated[float, Field(ge=0.5, le=60.0, allow_inf_nan=False)]] = [2.0]
    gusts_mps2: list[Annotated[float, Field(ge=0.0, le=5.0, allow_inf_nan=False)]] = [0.0]

    _unique = field_validator("*")(_nonempty_unique)


class FlightSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    start_east_m: float = Field(default=100.0, allow_inf_nan=False)
    start_north_m: float = Field(default=100.0, allow_inf_nan=False)
    planner_latency_s: NonNegative = 0.1
    observe_s: Positive = 15.0
    max_flight_s: Positive = 150.0


class GridFile(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    profile: str
    grid: GridAxes
    flight: FlightSettings = FlightSettings()


class Grid:
    """A validated grid: the profile (resolved to a path or bundled name) and its cases in a fixed order."""

    def __init__(self, spec: GridFile, profile: str, source: str) -> None:
        self.spec = spec
        self.profile = profile
        self.source = source

    def cases(self) -> list[Case]:
        g, f = self.spec.grid, self.spec.flight
        return [
            Case(self.profile, motor, law, fraction, altitude, telemetry, seed, onset, gust,
                 f.start_east_m, f.start_north_m, f.planner_latency_s, f.observe_s, f.max_flight_s)
            for motor, law, fraction, altitude, telemetry, seed, onset, gust in itertools.product(
                g.motors, g.laws, g.fractions, g.altitudes_m, g.telemetry, g.seeds, g.onsets_s, g.gusts_mps2)
        ]


def _field(loc: tuple[int | str, ...]) -> str:
    return ".".join(str(p) for p in loc if not isinstance(p, int)) or "(top level)"


def load_grid(path: str | Path) -> Grid:
    """Read and validate a grid file; any problem is a :class:`ConfigError` naming ``FILE: field``."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(str(p), [f"cannot read: {e.strerror}"]) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(p), [f"not valid TOML: {e}"]) from None
    try:
        spec = GridFile.model_validate(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise ConfigError(str(p), [f"{_field(first['loc'])}: {first['msg']}"]) from None
    profile = spec.profile
    beside = p.parent / profile
    if beside.is_file():  # a profile file next to the grid file wins, as a file of that name does elsewhere
        profile = str(beside.resolve())
    try:
        load_profile(profile)
    except ConfigError as e:
        raise ConfigError(str(p), [f"profile: {e}"]) from None
    return Grid(spec, profile, str(p))
