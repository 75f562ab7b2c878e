"""The service on real PX4 SITL (SIH with per-motor degradation), judged on SIH's ground truth.

Each case starts its own PX4 instance, sets SIH to the profile, takes off to 20 m, flies to (100 N, 100 E)
(141 m from home), holds 10 s, starts ``companion run`` (landing site at home), weakens a motor through SIH's
parameters and follows the truth until PX4 disarms. Times are seconds after the fault; "contact" is the truth
height reaching 0, "stopped" is SIH's ground holding the vehicle (later where it reached 0 at hover thrust:
SIH's ground only pushes back while the net force points down). Needs a PX4 SITL build
with the SIH degradation parameters: ``COMPANION_PX4_BIN=/path/to/build/px4_sitl_default/bin/px4``.

Usage: ``python benchmarks/sitl_cases.py [--case NAME ...] [--instance 1] [--json] [--keep DIR] [--param N=V ...]``.
About 1.5 min of real time per case.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from companion.sitl.bench import add_profile_option, open_lab, profile_path
from companion.sitl.cases import CASES, CaseResult, run_case

COLUMNS = ("case", "inst/sys", "detect s", "engaged s", "contact s", "stopped s", "svc touchdown s", "h at svc td m",
           "PX4 alt err m", "v m/s", "h m/s", "site m", "max tilt deg", "max spin deg/s", "disarm s", "outcome",
           "yaw restored")


def _f(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def row(r: CaseResult) -> list[str]:
    if r.skipped or r.error:
        first_line = (r.skipped or r.error or "").splitlines()[0]
        return [r.name, f"{r.instance}/{r.system_id or '-'}", *(["-"] * (len(COLUMNS) - 3)), first_line]
    outcome = r.service_outcome or ("no service" if r.service_exit is None else f"exit {r.service_exit}")
    if r.false_alarm:
        outcome += " FALSE ALARM"
    restored = "-" if not r.yaw_params_changed else str(r.yaw_params_restored)
    return [r.name, f"{r.instance}/{r.system_id}", _f(r.detected_s), _f(r.engaged_s), _f(r.contact_s),
            _f(r.stopped_s), _f(r.service_touchdown_s), _f(r.truth_height_at_service_touchdown_m),
            _f(r.px4_altitude_error_at_contact_m), _f(r.vertical_mps), _f(r.horizontal_mps), _f(r.site_distance_m, 1),
            _f(r.max_tilt_deg, 0), _f(r.max_spin_dps, 0), _f(r.disarmed_s, 1), outcome, restored]


def parse_params(items: list[str]) -> dict[str, float]:
    """``NAME=VALUE`` items as PX4 parameters; ValueError naming the bad item."""
    params: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not sep or not name.strip() or not math.isfinite(number):
            raise ValueError(f"expected NAME=VALUE with a finite number, got {item!r}")
        params[name.strip()] = number
    return params


def table(results: list[CaseResult]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(row(r)) + " |" for r in results]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", action="append", choices=[c.name for c in CASES], help="run only this case")
    parser.add_argument("--instance", type=int, default=1, help="PX4 instance for the cases (default 1)")
    add_profile_option(parser)
    parser.add_argument("--json", action="store_true", help="print the results as JSON instead of the table")
    parser.add_argument("--keep", type=Path, help="keep each case's run folder (PX4 log, service log, record) here")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="a PX4 parameter set after the vehicle's, repeatable (e.g. EKF2_ACC_NOISE=1.0)")
    args = parser.parse_args()
    try:
        px4_params = parse_params(args.param)
    except ValueError as e:
        print(f"error: --param: {e}", file=sys.stderr)
        return 2
    lab = open_lab(args)
    if lab is None:
        return 2
    build, vehicle = lab
    chosen = [c for c in CASES if not args.case or c.name in args.case]
    results: list[CaseResult] = []
    for case in chosen:
        print(f"{case.name} ...", file=sys.stderr, flush=True)
        results.append(run_case(case, build, vehicle, profile_path(args), args.instance, args.keep, px4_params))
        print(table(results[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps([r.to_dict() for r in results], indent=1))
    else:
        print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
