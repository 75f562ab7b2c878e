"""The fake autopilot (``companion.sim``) against real PX4 SITL: the same PX4-alone scenarios, side by side.

The SITL figures come from ``benchmarks/data/sitl_figures.json`` (``benchmarks/sitl_figures.py``). The fake
runs in this process (``FakeAutopilot``), spawned at 20 m in Hold over home; after a settle time the weak motor
is set through its Python API (``set_motor_limit``), with PX4's yaw feedback zeroed 1 s before where the
scenario says so, and the true state is sampled every 10 ms on the fake's clock; the healthy hover compares
the IMU noise of HIGHRES_IMU and the true tilt. Printed: metric, SITL, fake,
ratio, and whether the fake is within the target (20 %, or 0.2 s / 0.2 m/s / 0.2 m absolute for small values),
and if not, why (``companion.sitl.fidelity.GAPS``; "unexplained" is a new drift).
The scenarios live in :mod:`companion.sitl.fidelity` and run in simulated time.

Usage: ``python benchmarks/fake_vs_sitl.py [--figures FILE] [--only NAME ...] [--json]``. About 30 s.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from companion.profile import load_profile
from companion.sim.virtual_time import run_virtual
from companion.sitl.fidelity import compare_all

HERE = Path(__file__).resolve().parent


def _fmt(x: Any) -> str:
    return "-" if x is None else (f"{x:.2f}" if isinstance(x, float) else str(x))


def report(args: argparse.Namespace) -> int:
    doc = json.loads(args.figures.read_text())
    vehicle = load_profile(HERE.parent / "profiles" / "s500.toml")
    rows = run_virtual(compare_all(vehicle, doc, args.only))  # simulated time: the fake's clock, no waiting
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"SITL: PX4 {doc.get('px4_version', '?')}; " + "; ".join(doc.get("commands", [])))
    print("| scenario | metric | SITL | fake | ratio | within target |\n|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scenario']} | {r['metric']} | {_fmt(r['sitl'])} | {_fmt(r['fake'])} | {_fmt(r['ratio'])} | "
              f"{'yes' if r['within'] else 'NO: ' + r['why_not']} |")
    ok = sum(r["within"] for r in rows)
    print(f"\n{ok} of {len(rows)} metrics within target (20 %, or 0.2 s / 0.2 m/s / 0.2 m / 2 deg / 10 deg/s / "
          "20 us / 50 rpm / 0.1 m/s^2 / 0.01 rad/s)")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--figures", type=Path, default=HERE / "data" / "sitl_figures.json")
    parser.add_argument("--only", action="append", help="run only this scenario (a key of the figures)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if not args.figures.exists():
        print(f"error: {args.figures} not found (run benchmarks/sitl_figures.py)", file=sys.stderr)
        return 2
    return report(args)


if __name__ == "__main__":
    sys.exit(main())
