"""``companion plan``: a dry-run landing plan from the command line (JSON, CSV, plot, summary table).

Exit status: 0 feasible, 1 infeasible (the outputs are still written, with the violations), 2 bad input.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, cast

import typer

from companion.cli.options import fail, parse_motor_limits, parse_vector3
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
) -> None:
    """Plan an emergency landing (dry run): exit 0 feasible, 1 infeasible, 2 bad input."""
    try:
        if plot_out is not None and importlib.util.find_spec("matplotlib") is None:
            raise InputError("--plot needs matplotlib: pip install 'companion[plot]' (or pip install matplotlib)")
        vehicle = load_profile(profile)
        request = PlanRequest(
            start_m=parse_vector3(start, "--start"),
            target_m=parse_vector3(target, "--target"),
            start_velocity_mps=parse_vector3(start_velocity, "--start-velocity"),
            cost=cast(CostKind, _choice("--cost", cost, COSTS)),
            algorithm=cast(Algorithm, _choice("--algorithm", algorithm, ALGORITHMS)),
            strategy=cast(Strategy, _choice("--strategy", strategy, STRATEGIES)),
            motor_limits=cast(tuple[float, float, float, float], parse_motor_limits(motor_limit)),
            yaw_mode=cast(YawMode, _choice("--yaw-mode", yaw_mode, YAW_MODES)),
            seed=seed,
            deadline_s=deadline,
        )
        request.validate()
        with _progress_bar(sys.stderr.isatty()) as progress:
            result = plan_landing(vehicle, request, progress=progress)
        if json_out == "-":
            sys.stdout.write(plan_to_json(result) + "\n")
        elif json_out is not None:
            Path(json_out).write_text(plan_to_json(result, indent=1) + "\n", encoding="utf-8")
        if csv_out is not None:
            with csv_out.open("w", encoding="utf-8", newline="") as f:
                write_csv(result, f)
        if plot_out is not None:
            plot_plan(result, plot_out)
    except CompanionError as err:
        raise fail(err) from None
    except OSError as err:
        typer.echo(f"error: cannot write output: {err}", err=True)
        raise typer.Exit(2) from None
    typer.echo("\n".join(summary_rows(result)), err=json_out == "-")
    raise typer.Exit(0 if result.feasible else 1)
