"""What the SITL benchmark scripts share: the ``--profile`` option, their logging, and the PX4 build and vehicle
they cannot run without."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from companion.errors import CompanionError
from companion.profile import Vehicle, load_profile, resolve_profile
from companion.sitl.process import Px4Build

DEFAULT_BENCH_PROFILE = "s500"


def add_profile_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--profile", default=DEFAULT_BENCH_PROFILE,
                        help=f"vehicle profile, a bundled name or a path (default {DEFAULT_BENCH_PROFILE})")


def open_lab(args: argparse.Namespace) -> tuple[Px4Build, Vehicle] | None:
    """Configure logging, find the PX4 build ($COMPANION_PX4_BIN) and load ``args.profile``; None (after a one-line
    error on stderr) when either is missing or invalid."""
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return Px4Build.required(), load_profile(args.profile)
    except CompanionError as e:
        print(f"error: {e}", file=sys.stderr)
        return None


def profile_path(args: argparse.Namespace) -> Path:
    """The profile's file, absolute (handed to a service started in another working directory)."""
    return resolve_profile(args.profile).resolve()
