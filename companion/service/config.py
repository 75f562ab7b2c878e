"""Service configuration: a TOML file validated by pydantic, overridable from the CLI, frozen for the run."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from companion.errors import ConfigError
from companion.fileformats import parse_toml_model, read_text, validation_problems
from companion.planner.zones import KeepOutSpec

Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
MIN_TRUE_APPROACH_HEIGHT_M = 2.0  # the straight-down descent starts at least this high, whatever the estimate
Fraction = Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# MAVSDK connection URLs: network ones with a host and a port, serial ones with a device path and a baud rate.
_NETWORK_URL = re.compile(r"(udpin|udpout|tcpin|tcpout)://(?P<host>[A-Za-z0-9.\-]+|\[[0-9A-Fa-f:.]+\]):(?P<port>\d{1,5})")
_SERIAL_URL = re.compile(r"(serial|serial_flowcontrol)://(?P<device>/[^:\s]+):(?P<baud>\d{3,8})")
URL_FORMS = "udpin://HOST:PORT, udpout://HOST:PORT, tcpin://HOST:PORT, tcpout://HOST:PORT or serial:///dev/DEVICE:BAUD"
MAX_PORT = 65535


def check_url(url: str) -> str:
    """A MAVSDK connection URL in one of :data:`URL_FORMS`; anything else is a ValueError saying which."""
    network = _NETWORK_URL.fullmatch(url)
    if network is not None:
        if not 1 <= int(network["port"]) <= MAX_PORT:
            raise ValueError(f"{url!r}: port must be 1..{MAX_PORT}")
        return url
    if _SERIAL_URL.fullmatch(url) is not None:
        return url
    raise ValueError(f"{url!r} is not a MAVSDK URL; expected {URL_FORMS}")


class ConnectionConfig(_Strict):
    url: str = "udpin://0.0.0.0:14540"  # MAVSDK connection URL
    autopilot_timeout_s: Positive = 10.0
    link_lost_s: Positive = 1.5  # no telemetry for this long while flying = link lost
    ride_out_s: Positive = 10.0  # a lost link is ridden out this long (streaming on) before the fallback
    # after its own link-loss fallback, take the vehicle back when the link returns and it is still airborne in
    # the fallback's (or PX4's failsafe's) mode, not in one a pilot or GCS chose
    resume_after_link_loss: bool = True
    # nobody else reads this PX4 MAVLink instance (no GCS through a router): the streams the service never reads
    # are turned off while it runs (and restored when it stops), which saves the parsing of ~90 messages a second
    exclusive: bool = False

    _url = field_validator("url")(check_url)


class PlannerConfig(_Strict):
    cost: Literal["min-time", "min-distance"] = "min-time"
    algorithm: Literal["mga", "mpso"] = "mga"
    deadline_s: Positive = 0.5
    seed: int = 1
    thrust_fraction: Annotated[float, Field(ge=0.5, le=1.0, allow_inf_nan=False)] = 0.88  # of the envelope's


class DetectionConfig(_Strict):
    act_below_e: Fraction = 0.9  # act when a motor's estimated limit falls below this
    min_confidence: Fraction = 0.6
    # outputs-only evidence (no ESC rpm) acts at this lower confidence when the vehicle's own motion corroborates
    # it: an unexplained sink that is growing (PX4 alone loses height within a second of a weak motor)
    corroborated_confidence: Fraction = 0.35
    corroborating_sink_mps: Positive = 0.6
    corroborating_accel_mps2: Positive = 1.0
    settle_s: Annotated[float, Field(ge=0.0, le=2.0, allow_inf_nan=False)] = 0.4  # max wait for a sharp estimate
    # ... and while the hold setpoints keep the vehicle (sinking slower than 0.5 m/s), up to this long
    settle_held_s: Annotated[float, Field(ge=0.0, le=5.0, allow_inf_nan=False)] = 1.5
    max_interval: Fraction = 0.08  # an estimate interval narrower than this is sharp enough to plan with


# The stall watchdog must allow a few setpoint periods, or one late tick would trigger the fallback.
MIN_WATCHDOG_PERIODS = 3


class SetpointConfig(_Strict):
    rate_hz: Annotated[float, Field(ge=10.0, le=200.0, allow_inf_nan=False)] = 50.0
    max_age_s: Positive = 0.5  # own watchdog: a gap this long means the loop stalled (PX4's COM_OF_LOSS_T is 1 s)

    @model_validator(mode="after")
    def _watchdog_after_periods(self) -> SetpointConfig:
        if self.max_age_s < MIN_WATCHDOG_PERIODS / self.rate_hz:
            raise ValueError(
                f"max_age_s ({self.max_age_s}) must be at least {MIN_WATCHDOG_PERIODS} setpoint periods "
                f"({MIN_WATCHDOG_PERIODS / self.rate_hz:g} s at rate_hz = {self.rate_hz:g})"
            )
        return self


class TrackingConfig(_Strict):
    replan_error_m: Positive = 4.0
    abort_error_m: Positive = 12.0
    final_descent_height_m: Positive = 3.0  # plans end this high above the site, then straight down ...
    # ... this fast (PX4 SITL: its vertical-speed estimate read 0.3 m/s where the truth was 0.6 near the ground)
    final_descent_speed_mps: Annotated[float, Field(gt=0.0, le=0.5, allow_inf_nan=False)] = 0.2
    final_horizontal_speed_mps: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 0.3
    altitude_error_m: Annotated[float, Field(ge=0.0, le=5.0, allow_inf_nan=False)] = 1.0  # PX4's estimate near ground

    @model_validator(mode="after")
    def _approach_clears_the_error(self) -> TrackingConfig:
        if self.final_descent_height_m < self.altitude_error_m + MIN_TRUE_APPROACH_HEIGHT_M:
            raise ValueError(
                f"final_descent_height_m must be at least altitude_error_m + {MIN_TRUE_APPROACH_HEIGHT_M} m"
            )
        return self

    @model_validator(mode="after")
    def _replan_before_abort(self) -> TrackingConfig:
        if self.replan_error_m >= self.abort_error_m:
            raise ValueError(
                f"replan_error_m ({self.replan_error_m}) must be below abort_error_m ({self.abort_error_m}): "
                "a replan is the first answer to a tracking error, the abort the last"
            )
        return self


class YawRelaxationConfig(_Strict):
    enabled: bool = True
    min_margin: Annotated[float, Field(ge=1.0, le=2.0, allow_inf_nan=False)] = 1.15


class CalibrationSettings(_Strict):
    """The in-flight calibration (:mod:`companion.calibration`): the vehicle's strength learned before a fault."""

    enabled: bool = True  # off: plan with the raw profile
    warn_margin: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 0.10  # vehicle vs profile
    plan_sigmas: Annotated[float, Field(ge=0.0, le=5.0, allow_inf_nan=False)] = 2.0  # margin below the estimate
    min_altitude_m: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = 3.0  # out of ground effect


class SafetyConfig(_Strict):
    fallback: Literal["land", "hold"] = "land"
    min_altitude_to_act_m: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = 1.5
    # below this thrust/weight (degraded envelope) the vehicle lands below instead of flying to a site
    min_transit_margin: Annotated[float, Field(ge=1.0, le=2.0, allow_inf_nan=False)] = 1.15
    # below this thrust/weight (and PX4's LAND could not hold it) no plan is flown: the vehicle goes straight down
    # on all the thrust there is (SITL cap 0.4, T/W 1.05: a plan keeping its reserves hit at 4.8-6.6 m/s, the
    # straight descent at 0.8 m/s)
    no_plan_below_margin: Annotated[float, Field(ge=1.0, le=2.0, allow_inf_nan=False)] = 1.10
    # SIGTERM while flying: finish the landing when it fits in this budget and PX4's LAND could not hold the
    # vehicle; the whole stop (landing or LAND, disarm, parameters) stays within it. Below TimeoutStopSec.
    stop_timeout_s: Annotated[float, Field(ge=10.0, le=600.0, allow_inf_nan=False)] = 100.0


class LandingSite(_Strict):
    name: str = "site"
    north_m: float | None = None  # local NED about home
    east_m: float | None = None
    down_m: float = 0.0
    lat_deg: Annotated[float, Field(ge=-90.0, le=90.0, allow_inf_nan=False)] | None = None
    lon_deg: Annotated[float, Field(ge=-180.0, le=180.0, allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> LandingSite:
        local = self.north_m is not None and self.east_m is not None
        global_ = self.lat_deg is not None and self.lon_deg is not None
        if local == global_:
            raise ValueError("give either north_m and east_m, or lat_deg and lon_deg")
        return self


class RecordConfig(_Strict):
    path: str | None = None  # JSONL flight record; None = no record


class ServiceConfig(_Strict):
    profile: str = "s500"  # a bundled profile's name (s500, x500) or a TOML file
    connection: ConnectionConfig = ConnectionConfig()
    planner: PlannerConfig = PlannerConfig()
    detection: DetectionConfig = DetectionConfig()
    setpoints: SetpointConfig = SetpointConfig()
    tracking: TrackingConfig = TrackingConfig()
    yaw_relaxation: YawRelaxationConfig = YawRelaxationConfig()
    safety: SafetyConfig = SafetyConfig()
    calibration: CalibrationSettings = CalibrationSettings()
    landing_sites: list[LandingSite] = []
    keep_out: list[KeepOutSpec] = []  # [[keep_out]] zones the landing path and site must stay clear of
    record: RecordConfig = RecordConfig()
    dry_run: bool = False


def parse_config(text: str, source: str = "<string>") -> ServiceConfig:
    return parse_toml_model(text, source, ServiceConfig)


def load_config(path: str | Path | None) -> ServiceConfig:
    """Load a config file (None = all defaults); errors name the file and the field."""
    return ServiceConfig() if path is None else parse_config(*read_text(path))


def with_overrides(cfg: ServiceConfig, overrides: dict[str, object]) -> ServiceConfig:
    """Apply CLI overrides given as dotted keys (``{"planner.cost": "min-distance"}``), re-validated."""
    data = cfg.model_dump()
    for dotted, value in overrides.items():
        if value is None:
            continue
        node = data
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node[key]
        node[leaf] = value
    try:
        return ServiceConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError("command line", validation_problems(e)) from None
