"""Vehicles that differ from their profile: the service is given the nominal S500, the fake flies it heavier
and/or with weaker propellers (mass x1.0 / x1.15, thrust coefficient x1.0 / x0.85), motor 2 capped at 0.6 or 0.5
after 10 s of Hold at (100, 100, 20) m, landing site at home; each case also flown by PX4 alone.

Prints, per case: the true thrust-to-weight, what the service measured before the fault, the balanced envelope's
best thrust over weight with the cap (below 1: nobody can hover it), the outcome and touchdown speeds, where it
ended, and PX4 alone's touchdown. Simulated time (the fake autopilot in-process, the real service code), on the
fake autopilot, not SITL.

Usage: ``python benchmarks/calibration.py [--telemetry esc|outputs] [--seed N]``. ~2-3 min of CPU.
"""

from __future__ import annotations

import argparse
import itertools
import logging

from companion.campaign.flight import Case, fly
from companion.envelope import compute_envelope
from companion.profile import load_profile, scaled_vehicle

MASS_SCALES = (1.0, 1.15)
THRUST_SCALES = (1.0, 0.85)
CAPS = (0.6, 0.5)
ONSET_S = 10.0  # a healthy hover long enough to calibrate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--telemetry", choices=["esc", "outputs"], default="esc")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    profile = load_profile("s500")
    print(f"S500 profile T/W {profile.max_thrust_n / profile.weight_n:.2f}; telemetry {args.telemetry}, "
          f"seed {args.seed}; fake autopilot, simulated time")
    print("| mass | thrust | cap | true T/W | measured T/W | envelope T/W with cap | companion | touchdown m/s "
          "(vert / horiz) | from site m | PX4 alone m/s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for mass, thrust, cap in itertools.product(MASS_SCALES, THRUST_SCALES, CAPS):
        true = scaled_vehicle(profile, mass, thrust)
        case = Case(profile="s500", motor=2, law="cap", fraction=cap, altitude_m=20.0, telemetry=args.telemetry,
                    seed=args.seed, onset_s=ONSET_S)
        ours = fly(case, "companion", profile, flown=true)
        alone = fly(case, "px4", profile, flown=true)
        envelope = compute_envelope(true, tuple(cap if i == 1 else 1.0 for i in range(4)), "relaxed")
        measured = ours["calibrated_thrust_to_weight"]

        def speed(row: dict[str, object], key: str) -> str:
            v = row[key]
            return "-" if not isinstance(v, float) else f"{v:.2f}"

        print(f"| x{mass:g} | x{thrust:g} | {cap} | {true.max_thrust_n / true.weight_n:.2f} | "
              f"{'-' if measured is None else f'{measured:.2f}'} | {envelope.thrust_margin:.2f} | "
              f"{ours['outcome']} | {speed(ours, 'impact_vertical_mps')} / {speed(ours, 'impact_horizontal_mps')} | "
              f"{ours['distance_from_site_m']:.1f} | {alone['outcome']} {speed(alone, 'impact_vertical_mps')} |")


if __name__ == "__main__":
    main()
