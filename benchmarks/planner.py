"""Planner benchmark: speed and quality on the headline scenario, healthy and with one weak motor.

    python benchmarks/planner.py [--seeds 7] [--quick]

Scenario: start (100, 100, 20) m, target (0, 0, 0), minimum time, yaw relaxed, for the S500 and the X500 with
all motors healthy, motor 2 at 0.8 and motor 2 at 0.6 of its speed. Rows:

- ``horizon mga`` / ``horizon mpso``: the product planner, median over seeds;
- ``stepwise mga`` / ``stepwise mpso``: the paper's algorithms (fewer seeds; they are slow and land hard);
- ``pygad`` / ``pyswarms``: the same encoding, initial population and evaluation budget (the median number of
  evaluations M-GA used) through the libraries a user would otherwise pick.

Columns: planning time (median wall time of the optimisation alone, one core), total time of the call
(optimisation + resampling + rotor speeds), landing time, the true optimum of the same model and constraints
from a direct optimal-control solve (CasADi + IPOPT; skipped if casadi is missing), their ratio, touchdown speed
and how many runs were feasible. Machines are shared and noisy: compare within one run.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core, before numpy loads
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, replace  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.planner_libraries import LibraryResult, run_pygad, run_pyswarms  # noqa: E402
from companion.planner import PlannerTuning, PlanRequest, plan_landing  # noqa: E402
from companion.profile import Vehicle, bundled_profile_path, load_profile  # noqa: E402

LIMITS = {"healthy": (1.0, 1.0, 1.0, 1.0), "m2 0.8": (1.0, 0.8, 1.0, 1.0), "m2 0.6": (1.0, 0.6, 1.0, 1.0)}
HEADLINE = PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0), cost="min-time")


@dataclass(frozen=True)
class Row:
    profile: str
    limits: str
    method: str
    plan_ms: float
    total_ms: float
    landing_s: float
    touchdown_mps: float
    feasible: int
    runs: int
    evaluations: float


def _median(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return statistics.median(finite) if finite else math.nan


def _planner_row(vehicle: Vehicle, label: str, request: PlanRequest, method: str, seeds: int) -> Row:
    plan_s, total_s, landing, touchdown, evals, ok = [], [], [], [], [], 0
    for seed in range(seeds):
        start = time.perf_counter()
        plan = plan_landing(vehicle, replace(request, seed=seed))
        total_s.append(time.perf_counter() - start)
        plan_s.append(plan.stats.planning_time_s)
        landing.append(plan.landing_time_s or math.nan)
        touchdown.append(plan.touchdown_speed_mps or math.nan)
        evals.append(float(plan.stats.evaluations))
        ok += plan.feasible
    return Row(
        vehicle.name, label, method, 1e3 * _median(plan_s), 1e3 * _median(total_s), _median(landing),
        _median(touchdown), ok, seeds, _median(evals),
    )  # fmt: skip


def _library_row(vehicle: Vehicle, label: str, request: PlanRequest, method: str, seeds: int, budget: int) -> Row | str:
    module = "pygad" if method == "pygad" else "pyswarms"
    if importlib.util.find_spec(module) is None:
        return f"{method}: skipped ({module} is not installed: pip install {module})"
    run = run_pygad if method == "pygad" else run_pyswarms
    tuning = PlannerTuning()
    results: list[LibraryResult] = []
    for seed in range(seeds):
        results.append(run(vehicle, replace(request, seed=seed), tuning, budget, tuning.horizon.population))
    return Row(
        vehicle.name, label, method, 1e3 * _median([r.planning_time_s for r in results]), math.nan,
        _median([r.landing_time_s for r in results]), _median([r.touchdown_speed_mps for r in results]),
        sum(r.feasible for r in results), seeds, _median([float(r.evaluations) for r in results]),
    )  # fmt: skip


def _optimum(vehicle: Vehicle, request: PlanRequest, guess_s: float, margin: float | None = None) -> float:
    from benchmarks.planner_ocp import solve_min_time

    tuning = PlannerTuning() if margin is None else replace(PlannerTuning(), thrust_margin=margin)
    result = solve_min_time(vehicle, request, tuning, guess_s)
    return result.landing_time_s if result.status == "optimal" else math.nan


def _num(value: float, width: int, digits: int) -> str:
    return f"{value:>{width}.{digits}f}" if math.isfinite(value) else f"{'-':>{width}}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=7, help="seeds per horizon row (median)")
    parser.add_argument("--stepwise-seeds", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="S500 healthy only")
    args = parser.parse_args()
    logging.getLogger("companion").setLevel(logging.WARNING)  # pyswarms turns the root logger up to INFO

    have_casadi = importlib.util.find_spec("casadi") is not None
    notes: list[str] = []
    if not have_casadi:
        notes.append("optimum: skipped (casadi is not installed: pip install casadi)")
    head = (
        f"{'profile':<7} {'motors':<8} {'method':<14} {'plan ms':>8} {'total ms':>8} {'landing s':>9} "
        f"{'optimum s':>9} {'ratio':>6} {'touchdown':>9} {'feasible':>8} {'evals':>6}"
    )
    print(head)
    print("-" * len(head))
    profiles = ("s500",) if args.quick else ("s500", "x500")
    cases = {"healthy": LIMITS["healthy"]} if args.quick else LIMITS
    for name in profiles:
        vehicle = load_profile(bundled_profile_path(name))
        for label, limits in cases.items():
            request = replace(HEADLINE, motor_limits=limits)
            rows: list[Row | str] = []
            mga = _planner_row(vehicle, label, request, "horizon mga", args.seeds)
            rows.append(mga)
            rows.append(_planner_row(vehicle, label, replace(request, algorithm="mpso"), "horizon mpso", args.seeds))
            for alg in ("mga", "mpso"):
                stepwise = replace(request, strategy="stepwise", algorithm=alg)
                rows.append(_planner_row(vehicle, label, stepwise, f"stepwise {alg}", args.stepwise_seeds))
            budget = int(mga.evaluations)
            for lib in ("pygad", "pyswarms"):
                rows.append(_library_row(vehicle, label, request, lib, args.seeds, budget))
            optimum = _optimum(vehicle, request, mga.landing_s) if have_casadi else math.nan
            full = _optimum(vehicle, request, mga.landing_s, margin=1.0) if have_casadi else math.nan
            for row in rows:
                if isinstance(row, str):
                    if row not in notes:
                        notes.append(row)
                    continue
                # a ratio only means something for a plan that lands softly
                ratio = row.landing_s / optimum if row.feasible and math.isfinite(optimum) else math.nan
                print(
                    f"{row.profile:<7} {row.limits:<8} {row.method:<14} {_num(row.plan_ms, 8, 1)} "
                    f"{_num(row.total_ms, 8, 1)} {_num(row.landing_s, 9, 2)} {_num(optimum, 9, 2)} "
                    f"{_num(ratio, 6, 3)} {_num(row.touchdown_mps, 9, 2)} {row.feasible:>4}/{row.runs:<3} "
                    f"{row.evaluations:>6.0f}"
                )
            if math.isfinite(full):
                print(f"{'':<16} optimum at 100 % of the envelope's thrust (no control headroom): {full:.2f} s")
    for note in notes:
        print(note)


if __name__ == "__main__":
    main()
