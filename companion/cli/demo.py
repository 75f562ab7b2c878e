"""``companion demo``: the fake PX4 and the real service on one machine, a motor failing on the way."""

from __future__ import annotations

import asyncio
import json
import logging
import sys
import tempfile
from pathlib import Path
from typing import Annotated, Any

import typer

from companion.cli.options import (
    DEFAULT_PROFILE,
    MassScaleOption,
    ProfileOption,
    PropScaleOption,
    ThrustScaleOption,
    check_number,
    check_output,
    check_plot,
    check_seed,
    fail,
    flag,
    parse_law,
    parse_motor_limits,
    parse_prop_scales,
    true_vehicle,
)
from companion.errors import CompanionError, InputError
from companion.profile import load_profile

log = logging.getLogger(__name__)


def _calibration_row(s: dict[str, Any]) -> str:
    """The vehicle's true thrust-to-weight and what the service measured in flight before the fault."""
    c = s["calibration"]
    measured = "not measured before the fault" if c is None else (
        f"measured {c['thrust_to_weight']:.2f} +- {c['thrust_to_weight_sigma']:.2f} (profile "
        f"{c['profile_thrust_to_weight']:.2f}, from {c['source']})")
    return f"{s['true_thrust_to_weight']:.2f} true, {measured}"


def _table(s: dict[str, Any]) -> str:
    def f(v: object, unit: str = "") -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.3f}{unit}"
        return f"{v}{unit}"

    rows = [
        ("outcome", f(s["outcome"]) + (f" ({s['reason']})" if s["reason"] else "")),
        ("motor limits (truth)", f(s["motor_limits"]) + f" {s['law']}"),
        ("thrust-to-weight", _calibration_row(s)),
        ("fault onset", f(s["fault_onset_s"], " s")),
        ("detected", f(s["detected_s"], " s") + f"  (latency {f(s['detection_latency_s'], ' s')})"),
        ("estimated limits", f(s["estimated_motor_limits"])),
        ("yaw relaxation", f(s["yaw_level"])),
        ("planning time", f(s["planning_time_s"], " s")),
        ("offboard engaged", f(s["engaged_s"], " s")),
        ("touchdown", f(s["touchdown_s"], " s") + f"  (landing {f(s['landing_time_s'], ' s')})"),
        ("touchdown speed", f(s["touchdown_speed_mps"], " m/s")),
        ("landing error", f(s["landing_error_m"], " m")),
        ("max tilt", f(s["max_tilt_rad"], " rad")),
        ("setpoint interval p99", f(s["setpoint_interval_p99_s"], " s")),
        ("parameters restored", f(s["params_restored"])),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def _live_status(line: str) -> None:
    sys.stderr.write("\r" + line)
    sys.stderr.flush()


def demo(
    profile: ProfileOption = DEFAULT_PROFILE,
    mass_scale: MassScaleOption = 1.0,
    thrust_scale: ThrustScaleOption = 1.0,
    motor_thrust_scale: PropScaleOption = None,
    motor_limit: Annotated[
        list[str] | None, typer.Option("--motor-limit", help="MOTOR:FRACTION, repeatable (default 2:0.6).")
    ] = None,
    law: Annotated[str, typer.Option("--law", help="cap (speed ceiling) or scale (weak motor).")] = "cap",
    fault_at: Annotated[
        float, typer.Option("--fault-at", metavar="SECONDS", help="Fault onset, seconds after start.")
    ] = 5.0,
    cost: Annotated[str, typer.Option("--cost", help="min-time or min-distance.")] = "min-time",
    seed: Annotated[
        int, typer.Option("--seed", help="Seed (>= 0) of the simulator's noise and gusts and of the planner.")
    ] = 1,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Write a figure of the flight (format by suffix: png, svg, pdf).")
    ] = None,
    json_out: Annotated[str | None, typer.Option("--json", help="Write the summary JSON here ('-' = stdout).")] = None,
    record: Annotated[Path | None, typer.Option("--record", help="Write the service's flight record (JSONL).")] = None,
    no_esc: Annotated[bool, flag("--no-esc", help="No ESC telemetry (like PX4 SIH: outputs only).")] = False,
) -> None:
    """Fly the paper's scenario: airborne at (100, 100, 20), a motor degrades, the service lands it at home."""
    from companion.demo import DemoSpec, landed_safely, plot_demo, run_demo
    from companion.report import read_flight_log

    try:  # every input and output is checked before the fake takes off
        vehicle = load_profile(profile)
        flown = true_vehicle(vehicle, mass_scale, thrust_scale)  # the service is given the profile, not this
        limits = parse_motor_limits(motor_limit or ["2:0.6"])
        props = parse_prop_scales(motor_thrust_scale)
        if cost not in ("min-time", "min-distance"):
            raise InputError(f"--cost must be min-time or min-distance, got {cost!r}")
        check_number(fault_at, "--fault-at", "s")
        if fault_at >= DemoSpec.timeout_s:
            raise InputError(f"--fault-at {fault_at}: must be below {DemoSpec.timeout_s:g} s (when the demo stops)")
        check_seed(seed)
        check_plot(plot)
        check_output(json_out, "--json")
        check_output(record, "--record", create_parents=True)
        with tempfile.TemporaryDirectory(prefix="companion-demo-") as tmp:
            # the plot shows the flown setpoints, which only the flight record has
            record_path = record if record is not None or plot is None else Path(tmp) / "flight.jsonl"
            spec = DemoSpec(
                motor_limits=limits, law=parse_law(law), fault_at_s=fault_at, cost=cost, seed=seed,
                record_path=record_path, esc_telemetry=not no_esc, true_vehicle=flown,
                prop_thrust_scales=props,
            )
            # a live status line on a terminal (overwritten in place); nothing when the output is read by a program
            live = sys.stderr.isatty() and json_out != "-"
            outcome = asyncio.run(run_demo(vehicle, spec, _live_status if live else None))
            if live:
                sys.stderr.write("\n")
            s = outcome.summary
            if json_out == "-":
                typer.echo(json.dumps(s, indent=2))
            else:
                if json_out is not None:
                    Path(json_out).write_text(json.dumps(s, indent=2) + "\n")
                typer.echo(
                    f"companion demo: {vehicle.name}, start {list(spec.start_enu_m)} m, landing site home\n{_table(s)}"
                )
            if plot is not None and record_path is not None:
                plot_demo(outcome, plot, read_flight_log(record_path))
    except CompanionError as e:
        raise fail(e) from None
    except OSError as e:
        raise fail(CompanionError(f"cannot write an output: {e.strerror or e} ({e.filename})")) from None
    if not landed_safely(s, vehicle.limits.touchdown_speed_mps):
        raise typer.Exit(1)
