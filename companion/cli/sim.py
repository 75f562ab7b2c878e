"""``companion sim``: run the fake PX4 autopilot until interrupted (or for ``--duration`` seconds)."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from pathlib import Path
from typing import Annotated

import typer

from companion.cli.options import (
    DEFAULT_PROFILE,
    MassScaleOption,
    ProfileOption,
    PropScaleOption,
    ThrustScaleOption,
    check_number,
    check_output,
    check_seed,
    fail,
    flag,
    parse_law,
    parse_motor_limits,
    parse_prop_scales,
    parse_vector3,
    true_vehicle,
)
from companion.errors import CompanionError, InputError
from companion.profile import Vehicle, load_profile
from companion.sim import FakeAutopilot, FakeConfig
from companion.sim.config import ScheduledFault, faults_from_limits

log = logging.getLogger(__name__)


async def _serve(fa_config: FakeConfig, vehicle: Vehicle, duration: float | None) -> None:
    async with FakeAutopilot(vehicle, fa_config) as fa:
        typer.echo(
            f"fake PX4 ({vehicle.name}) on udp {fa_config.host}:{fa.port}; connect MAVSDK with {fa.url}"
            + (f"; also sending to {fa_config.remote}" if fa_config.remote else ""),
            err=True,
        )
        if duration is None:
            await fa.run_forever()
        else:
            await asyncio.sleep(duration)
        typer.echo(f"stopped at t={fa.sim_time_s:.1f} s; cpu {100 * fa.cpu_share:.1f} % of a core", err=True)


def sim(
    profile: ProfileOption = DEFAULT_PROFILE,
    mass_scale: MassScaleOption = 1.0,
    thrust_scale: ThrustScaleOption = 1.0,
    motor_thrust_scale: PropScaleOption = None,
    port: Annotated[int, typer.Option(help="UDP port to listen on (0 = any free port)")] = 14600,
    host: Annotated[str, typer.Option(help="address to bind")] = "127.0.0.1",
    remote: Annotated[
        str | None, typer.Option(help="also send to HOST:PORT, like PX4's API link (e.g. 127.0.0.1:14540)")
    ] = None,
    spawn: Annotated[
        str | None,
        typer.Option(help="start airborne in Hold at E,N,U metres about home (paper frame), e.g. 100,100,20"),
    ] = None,
    motor_limit: Annotated[
        list[str] | None, typer.Option("--motor-limit", help="MOTOR:FRACTION of max rotor speed, repeatable (2:0.6)")
    ] = None,
    fault_at: Annotated[
        float | None,
        typer.Option(metavar="SECONDS", help="apply --motor-limit at this sim time instead of from the start"),
    ] = None,
    law: Annotated[str, typer.Option(help="degradation law of --motor-limit: cap | scale")] = "cap",
    no_esc: Annotated[bool, flag("--no-esc", help="no ESC telemetry (like PX4 SIH: outputs only)")] = False,
    record: Annotated[Path | None, typer.Option(help="write the ground-truth scenario record (JSONL) here")] = None,
    rate: Annotated[float, typer.Option(metavar="HZ", help="physics rate in Hz")] = 250.0,
    duration: Annotated[float | None, typer.Option(metavar="SECONDS", help="stop after this many seconds")] = None,
    seed: Annotated[int, typer.Option(help="seed (>= 0) of the telemetry noise")] = 0,
    verbose: Annotated[bool, flag("--verbose", "-v", help="debug log output (the default shows INFO)")] = False,
) -> None:
    """Run a fake PX4 autopilot (MAVLink over UDP) flying the profile's model, optionally with a weak motor."""
    if verbose:
        logging.getLogger().setLevel(logging.DEBUG)
    try:
        vehicle = true_vehicle(load_profile(profile), mass_scale, thrust_scale)
        limits = parse_motor_limits(motor_limit)
        props = parse_prop_scales(motor_thrust_scale)
        the_law = parse_law(law)
        spawn_enu = parse_vector3(spawn, "--spawn") if spawn is not None else None
        if fault_at is not None:
            check_number(fault_at, "--fault-at", "s")
        if fault_at is not None and not motor_limit:
            raise InputError("--fault-at needs at least one --motor-limit")
        if duration is not None:
            check_number(duration, "--duration", "s", positive=True)
        check_number(rate, "--rate", "Hz", positive=True)
        check_seed(seed)
        check_output(record, "--record", create_parents=True)
        faults: tuple[ScheduledFault, ...] = ()
        if fault_at is None:
            motor_limits = limits
        else:
            motor_limits = (1.0,) * len(limits)
            faults = faults_from_limits(fault_at, limits, the_law)
        config = FakeConfig(
            host=host,
            port=port,
            remote=remote,
            physics_rate_hz=rate,
            spawn_enu_m=spawn_enu,
            motor_limits=motor_limits,
            motor_laws=(the_law,) * len(limits),
            prop_thrust_scales=props,
            faults=faults,
            esc_telemetry=not no_esc,
            record_path=record,
            seed=seed,
        )
        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(_serve(config, vehicle, duration))
    except CompanionError as e:
        raise fail(e) from None
    except OSError as e:  # e.g. the port is taken
        typer.echo(f"error: cannot open udp {host}:{port}: {e.strerror or e}", err=True)
        raise typer.Exit(2) from None
