"""``companion profile show|validate|px4-params``: print a profile and its degraded-rotor envelope, check files,
or print the PX4 SIH parameters that fly it in SITL."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import typer

from companion.cli.options import fail, flag, parse_motor_limits
from companion.envelope import YAW_MODES, Envelope, compute_envelope, steady_spin_rate_radps
from companion.errors import CompanionError
from companion.profile import Vehicle, load_profile
from companion.sitl.params import PARAM_FORMATS, parse_format, render_params, sitl_params

app = typer.Typer(help="Inspect and validate vehicle profiles.", no_args_is_help=True)

MotorLimitOption = Annotated[
    list[str] | None,
    typer.Option(
        "--motor-limit",
        help="MOTOR:FRACTION of max rotor speed (PX4 numbering 1-4, or 'all'); repeatable.",
    ),
]


def envelope_dict(vehicle: Vehicle, env: Envelope) -> dict[str, object]:
    spin = steady_spin_rate_radps(vehicle, env.hover_yaw_moment_nm)
    return {
        "motor_limits": list(env.motor_limits),
        "yaw_mode": env.yaw_mode,
        "max_thrust_n": env.max_thrust_n,
        "max_thrust_held_n": env.max_thrust_held_n,
        "max_thrust_relaxed_n": env.max_thrust_relaxed_n,
        "min_thrust_n": env.min_thrust_n,
        "weight_n": env.weight_n,
        "can_hover": env.can_hover,
        "thrust_margin": env.thrust_margin,
        "max_tilt_rad": env.max_tilt_rad,
        "max_vertical_decel_mps2": env.max_vertical_decel_mps2,
        "u_min": env.u_min.tolist(),
        "u_max": env.u_max.tolist(),
        "hover_yaw_moment_nm": env.hover_yaw_moment_nm,
        "hover_spin_rate_radps": spin,
    }


def _envelope_rows(vehicle: Vehicle, cases: list[tuple[float, ...]]) -> list[str]:
    head = (
        f"{'motor limits':<22} {'yaw':<8} {'max thrust N':>12} {'T/W':>5} {'hover':>5} "
        f"{'tilt deg':>8} {'decel m/s2':>10} {'spin deg/s':>10}"
    )
    rows = [head, "-" * len(head)]
    for limits in cases:
        for mode in YAW_MODES:
            env = compute_envelope(vehicle, limits, mode)
            spin = math.degrees(steady_spin_rate_radps(vehicle, env.hover_yaw_moment_nm))
            lim = ",".join(f"{e:.2f}" for e in limits)
            rows.append(
                f"{lim:<22} {mode:<8} {env.max_thrust_n:>12.2f} {env.thrust_margin:>5.2f} "
                f"{'yes' if env.can_hover else 'NO':>5} {math.degrees(env.max_tilt_rad):>8.1f} "
                f"{env.max_vertical_decel_mps2:>10.2f} {abs(spin):>10.0f}"
            )
    return rows


def _parameter_rows(v: Vehicle) -> list[str]:
    m = v.model
    rows = [f"profile: {v.name} ({v.source})", f"  {m.vehicle.description}"]
    for section in ("vehicle", "inertia", "aero", "rotor", "actuator", "limits"):
        rows.append(f"[{section}]")
        for key, value in getattr(m, section).model_dump().items():
            if key not in ("name", "description"):
                rows.append(f"  {key:<32} {value}")
    rows.append("[motors]  (PX4 order, body FRD)")
    for i, mot in enumerate(m.motors, start=1):
        rows.append(f"  {i}: x_m={mot.x_m:+.4f} y_m={mot.y_m:+.4f} spin={mot.spin}")
    rows.append(f"derived: healthy max thrust {v.max_thrust_n:.2f} N, weight {v.weight_n:.2f} N")
    return rows


@app.command("show")
def show(
    path: Annotated[Path, typer.Argument(help="Profile: a bundled name (s500, x500) or a TOML file.")],
    motor_limit: MotorLimitOption = None,
    json_out: Annotated[bool, flag("--json", help="Print JSON instead of tables.")] = False,
) -> None:
    """Print a profile's parameters and its envelope, healthy and with the given motor limits."""
    try:
        vehicle = load_profile(path)
        degraded = parse_motor_limits(motor_limit) if motor_limit else None
        cases: list[tuple[float, ...]] = [(1.0, 1.0, 1.0, 1.0)]
        if degraded is not None and degraded != cases[0]:
            cases.append(degraded)
        if json_out:
            doc = {
                "profile": vehicle.name,
                "source": vehicle.source,
                "parameters": vehicle.model.model_dump(),
                "envelopes": [
                    envelope_dict(vehicle, compute_envelope(vehicle, c, mode)) for c in cases for mode in YAW_MODES
                ],
            }
            typer.echo(json.dumps(doc, indent=2))
            return
        rows = [*_parameter_rows(vehicle), "", "envelope:", *_envelope_rows(vehicle, cases)]
    except CompanionError as err:
        raise fail(err) from None
    typer.echo("\n".join(rows))


@app.command("px4-params")
def px4_params_command(
    profile: Annotated[str, typer.Argument(metavar="PROFILE", help="Profile: a TOML file or a bundled name.")],
    fmt: Annotated[
        str, typer.Option("--format", help=f"{' | '.join(PARAM_FORMATS)}: pxh 'param set' lines, QGC file, JSON.")
    ] = "shell",
    session: Annotated[
        bool, typer.Option("--session", help="Add the SITL session settings (COM_OBL_RC_ACT, ...).")
    ] = False,
) -> None:
    """Print the PX4 SIH and MPC parameters that make PX4's SIH simulator fly this profile."""
    try:
        form = parse_format(fmt)
        vehicle = load_profile(profile)
        text = render_params(sitl_params(vehicle, session=session), form, vehicle.name)
    except CompanionError as err:
        raise fail(err) from None
    typer.echo(text)


@app.command("validate")
def validate(paths: Annotated[list[Path], typer.Argument(help="Profile TOML files (or bundled names).")]) -> None:
    """Check profile files; exit 2 if any is invalid."""
    bad = 0
    for p in paths:
        try:
            v = load_profile(p)
        except CompanionError as err:
            typer.echo(f"error: {err}", err=True)
            bad += 1
            continue
        typer.echo(f"ok: {p} ({v.name})")
    if bad:
        raise typer.Exit(2)
