"""``companion plan``: a dry-run landing plan from the command line (JSON, CSV, plot, summary table).

Exit status: 0 feasible, 1 infeasible (the outputs are still written, with the violations), 2 bad input. Every
input and output path is checked before planning starts, so bad input writes nothing.
"""

from __future__ import annotations

import logging
import math
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, cast

import typer

from companion.cli.options import check_output, check_plot, check_seed, fail, parse_motor_limits, parse_vector3
from companion.envelope import YAW_MODES, YawMode
from companion.errors import CompanionError, InputError
from companion.planner import (
    ALGORITHMS,
    COSTS,
    STRATEGIES,
    Algorithm,
    CostKind,
    Plan,
    PlanRequest,
    Strategy,
    plan_landing,
    plan_to_json,
    plot_plan,
    write_csv,
)
from companion.planner.memory import keep_freed_memory
from companion.planner.request import MAX_COORDINATE_M, MAX_SPEED_MPS, check_vector
from companion.planner.zones import DEFAULT_MARGIN_M, CylinderZone, KeepOutZone, zones_from_geojson
from companion.profile import load_profile

log = logging.getLogger(__name__)


def _choice(name: str, value: str, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise InputError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")
    return value


@contextmanager
def _progress_bar(enabled: bool) -> Iterator[Callable[[float], None] | None]:
    """A transient progress bar on stderr when it is a terminal (never on stdout, which may carry JSON)."""
    if not enabled:
        yield None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("planning"), BarColumn(), TimeElapsedColumn(), console=Console(stderr=True), transient=True
    ) as bar:
        task = bar.add_task("plan", total=1.0)
        yield lambda fraction: bar.update(task, completed=fraction)


def _number_list(text: str, name: str, count: int, example: str) -> list[float]:
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{name} {text!r}: not numbers (expected {example})") from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise InputError(f"{name} {text!r}: expected {count} finite comma-separated numbers, e.g. {example}")
    return values


def parse_cylinder(text: str, index: int, ground_z_m: float, margin_m: float) -> CylinderZone:
    """``--keep-out-cylinder X,Y,RADIUS,TOP``: metres in the plan's frame, TOP above the target's ground."""
    x, y, radius, top = _number_list(text, "--keep-out-cylinder", 4, "40,60,8,30")
    if radius <= 0.0 or top <= 0.0:
        raise InputError(f"--keep-out-cylinder {text!r}: RADIUS and TOP must be positive metres")
    zone = CylinderZone(f"cylinder {index}", (x, y), radius, ground_z_m, ground_z_m + top, margin_m)
    try:
        zone.validate()
    except InputError as e:
        raise InputError(f"--keep-out-cylinder {text!r}: {e}") from None
    return zone


def keep_out_zones(
    geojson: Path | None, home: str | None, cylinders: list[str] | None, ground_z_m: float, margin_m: float
) -> tuple[KeepOutZone, ...]:
    """The zones of ``--keep-out FILE`` (about ``--home LAT,LON``) and of every ``--keep-out-cylinder``."""
    if not (math.isfinite(margin_m) and 0.0 <= margin_m <= 1000.0):
        raise InputError(f"--keep-out-margin {margin_m}: must be a finite number of metres in [0, 1000]")
    zones: tuple[KeepOutZone, ...] = ()
    if geojson is not None:
        if home is None:
            raise InputError("--keep-out needs --home LAT,LON: GeoJSON zones are latitude/longitude")
        lat, lon = _number_list(home, "--home", 2, "47.3977,8.5456")
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise InputError(f"--home {home!r}: not a latitude, longitude in degrees")
        zones = zones_from_geojson(geojson, (lat, lon), margin_m)
    elif home is not None:
        raise InputError("--home is only used with --keep-out FILE")
    return zones + tuple(parse_cylinder(c, i, ground_z_m, margin_m) for i, c in enumerate(cylinders or (), start=1))


def _parent_made(path: Path) -> Path:
    """The output path, its missing folders created (the up-front check found the nearest one writable)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _fmt(value: float | None, unit: str, digits: int = 2) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f} {unit}"


def summary_rows(plan: Plan) -> list[str]:
    """The compact summary table printed at the end."""
    rows = [
        ("feasible", "yes" if plan.feasible else "NO"),
        ("landing time", _fmt(plan.landing_time_s, "s")),
        ("touchdown speed", _fmt(plan.touchdown_speed_mps, "m/s")),
        ("final error", _fmt(plan.final_error_m, "m")),
        ("max tilt", _fmt(math.degrees(plan.max_tilt_rad), "deg", 1)),
        ("planning time", _fmt(plan.stats.planning_time_s * 1000.0, "ms", 1)),
        ("evaluations", str(plan.stats.evaluations)),
    ]
    r = plan.request
    head = f"{plan.profile} {r.strategy}/{r.algorithm} {r.cost}, yaw {r.yaw_mode}, motor limits {list(r.motor_limits)}"
    out = [head, *(f"  {k:<16} {v}" for k, v in rows)]
    for zone, clearance in zip(r.keep_out, plan.keep_out_clearance_m, strict=True):
        out.append(f"  keep-out {zone.name:<7} {clearance:.2f} m closest (margin {zone.margin_m:g} m)")
    out += [f"  violation: {v}" for v in plan.report.violations]
    if plan.report.active:
        out.append(f"  active: {', '.join(plan.report.active)}")
    return out


def plan(
    profile: Annotated[Path, typer.Option("--profile", help="Vehicle profile TOML, e.g. profiles/s500.toml.")],
    start: Annotated[str, typer.Option("--start", help="Start position x,y,z [m] (x, y horizontal, z up).")],
    target: Annotated[str, typer.Option("--target", help="Landing point x,y,z [m]; its z is the ground.")] = "0,0,0",
    start_velocity: Annotated[
        str, typer.Option("--start-velocity", help="Start velocity vx,vy,vz [m/s] (a replan in flight).")
    ] = "0,0,0",
    cost: Annotated[str, typer.Option("--cost", help="min-time | min-distance")] = "min-time",
    algorithm: Annotated[str, typer.Option("--algorithm", help="mga | mpso")] = "mga",
    strategy: Annotated[
        str, typer.Option("--strategy", help="horizon (whole descent) | stepwise (the paper's algorithms)")
    ] = "horizon",
    motor_limit: Annotated[
        list[str] | None,
        typer.Option(
            "--motor-limit", help="MOTOR:FRACTION of max rotor speed (PX4 numbering 1-4, or 'all'); repeatable."
        ),
    ] = None,
    yaw_mode: Annotated[str, typer.Option("--yaw-mode", help="relaxed (yaw may spin) | held")] = "relaxed",
    seed: Annotated[int, typer.Option("--seed", help="Random seed; a seed reproduces the plan exactly.")] = 1,
    deadline: Annotated[
        float | None, typer.Option("--deadline", help="Optimisation budget [s]; best feasible plan so far.")
    ] = None,
    json_out: Annotated[
        str | None, typer.Option("--json", help="Write the plan as JSON to FILE, or '-' for stdout.")
    ] = None,
    csv_out: Annotated[Path | None, typer.Option("--csv", help="Write the trajectory as CSV.")] = None,
    plot_out: Annotated[Path | None, typer.Option("--plot", help="Write the paper's figures (PNG, SVG, PDF).")] = None,
    keep_out: Annotated[
        Path | None, typer.Option("--keep-out", help="GeoJSON keep-out zones (Polygon, or Point with radius_m).")
    ] = None,
    home: Annotated[
        str | None, typer.Option("--home", help="LAT,LON [deg] of the plan's origin (for --keep-out).")
    ] = None,
    keep_out_cylinder: Annotated[
        list[str] | None,
        typer.Option(
            "--keep-out-cylinder",
            help="X,Y,RADIUS,TOP [m]: a zone in the plan's frame, TOP above the target's ground; repeatable.",
        ),
    ] = None,
    keep_out_margin: Annotated[
        float, typer.Option("--keep-out-margin", help="Clearance [m] from every zone (vehicle + tracking error).")
    ] = DEFAULT_MARGIN_M,
) -> None:
    """Plan an emergency landing (dry run): exit 0 feasible, 1 infeasible, 2 bad input."""
    try:
        # every check before any work: bad input plans nothing and writes nothing
        check_seed(seed)
        check_output(json_out, "--json")
        check_output(csv_out, "--csv")
        check_plot(plot_out)
        start_m = parse_vector3(start, "--start")
        target_m = parse_vector3(target, "--target")
        velocity_mps = parse_vector3(start_velocity, "--start-velocity")
        check_vector("--start", start_m, MAX_COORDINATE_M, "m")
        check_vector("--target", target_m, MAX_COORDINATE_M, "m")
        check_vector("--start-velocity", velocity_mps, MAX_SPEED_MPS, "m/s")
        zones = keep_out_zones(keep_out, home, keep_out_cylinder, target_m[2], keep_out_margin)
        vehicle = load_profile(profile)
        request = PlanRequest(
            start_m=start_m,
            target_m=target_m,
            start_velocity_mps=velocity_mps,
            cost=cast(CostKind, _choice("--cost", cost, COSTS)),
            algorithm=cast(Algorithm, _choice("--algorithm", algorithm, ALGORITHMS)),
            strategy=cast(Strategy, _choice("--strategy", strategy, STRATEGIES)),
            motor_limits=cast(tuple[float, float, float, float], parse_motor_limits(motor_limit)),
            yaw_mode=cast(YawMode, _choice("--yaw-mode", yaw_mode, YAW_MODES)),
            seed=seed,
            deadline_s=deadline,
            keep_out=zones,
        )
        request.validate()
        keep_freed_memory()
        with _progress_bar(sys.stderr.isatty()) as progress:
            result = plan_landing(vehicle, request, progress=progress)
        if json_out == "-":
            sys.stdout.write(plan_to_json(result) + "\n")
        elif json_out is not None:
            _parent_made(Path(json_out)).write_text(plan_to_json(result, indent=1) + "\n", encoding="utf-8")
        if csv_out is not None:
            with _parent_made(csv_out).open("w", encoding="utf-8", newline="") as f:
                write_csv(result, f)
        if plot_out is not None:
            plot_plan(result, _parent_made(plot_out))
    except CompanionError as err:
        raise fail(err) from None
    except OSError as err:
        typer.echo(f"error: cannot write output: {err}", err=True)
        raise typer.Exit(2) from None
    typer.echo("\n".join(summary_rows(result)), err=json_out == "-")
    raise typer.Exit(0 if result.feasible else 1)
