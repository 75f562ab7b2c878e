"""Planner benchmark: speed and quality against the true optimum, healthy and with one weak motor, with zones.

    python benchmarks/planner.py [--seeds 7] [--stepwise-seeds 3] [--held-out 12] [--quick]

Run it on one core (``taskset -c 0 python benchmarks/planner.py``). Sections:

1. The paper's scenario: start (100, 100, 20) m, target (0, 0, 0), minimum time, yaw relaxed, for the S500 (and
   the X500) with all motors healthy, motor 2 at 0.8 and at 0.6 of its speed. Rows: ``horizon mga`` /
   ``horizon mpso`` (the product planner, median over seeds); ``pygad`` / ``pyswarms`` (the same encoding,
   initial population and evaluation budget, the median number of evaluations M-GA used, through the
   libraries a user would otherwise pick); ``stepwise`` (the paper's algorithms, min-time and min-distance, with
   the paper's own planning times alongside; they land hard, so no ratio).
2. The same scenario with a building (a cylinder, 10 m radius, 40 m tall) between the vehicle and the site.
3. Held-out cases nobody tuned to: random starts, targets, weak motor and fraction (fixed generator seed), a
   second, independent set from another seed (``--check-cases``), to see that changes made while looking at the
   first set did not overfit it, and a third, fresh set (``--fresh-cases``) that no change was looked at on.
   Planner changes are developed on sets from other generator seeds (``held_out_cases(count, seed)``).

Columns: planning time (median wall time of the optimisation alone), CPU time of the whole call (what one core
spends, robust to a shared machine), wall time of the whole call (optimisation + resampling + rotor speeds),
landing time, the optimum of the same model and constraints from a direct optimal-control solve (CasADi +
IPOPT; skipped if casadi is missing), their ratio, touchdown speed, feasible runs and evaluations. Machines are
shared and noisy: compare within one run.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core, before numpy loads
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
import random  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, replace  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.planner_libraries import LibraryResult, run_pygad, run_pyswarms  # noqa: E402
from companion.planner import PlannerTuning, PlanRequest, plan_landing  # noqa: E402
from companion.planner.memory import keep_freed_memory  # noqa: E402
from companion.planner.zones import CylinderZone  # noqa: E402
from companion.profile import Vehicle, bundled_profile_path, load_profile  # noqa: E402

LIMITS = {"healthy": (1.0, 1.0, 1.0, 1.0), "m2 0.8": (1.0, 0.8, 1.0, 1.0), "m2 0.6": (1.0, 0.6, 1.0, 1.0)}
HEADLINE = PlanRequest(start_m=(100.0, 100.0, 20.0), target_m=(0.0, 0.0, 0.0), cost="min-time")
BUILDING = CylinderZone("building", (50.0, 50.0), 10.0, 0.0, 40.0)
# the paper's planning times (s) of its scenario, per cost and algorithm
PAPER_PLAN_S = {("min-time", "mga"): 4.57, ("min-time", "mpso"): 5.42, ("min-distance", "mga"): 4.55,
                ("min-distance", "mpso"): 5.71}  # fmt: skip
HELD_OUT_SEED = 2026  # the held-out cases' generator: fixed, and never used to tune the planner
CHECK_SEED = 777  # a second, independent set of the same generator: the check against overfitting the first
FRESH_SEED = 5150  # a third set, first run after the changes it judges: no planner change was ever looked at on it


@dataclass(frozen=True)
class Row:
    profile: str
    limits: str
    method: str
    plan_ms: float
    cpu_ms: float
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
    plan_s, cpu_s, total_s, landing, touchdown, evals, ok = [], [], [], [], [], [], 0
    for seed in range(seeds):
        start, cpu = time.perf_counter(), time.process_time()
        plan = plan_landing(vehicle, replace(request, seed=seed))
        total_s.append(time.perf_counter() - start)
        cpu_s.append(time.process_time() - cpu)
        plan_s.append(plan.stats.planning_time_s)
        landing.append(plan.landing_time_s or math.nan)
        touchdown.append(plan.touchdown_speed_mps or math.nan)
        evals.append(float(plan.stats.evaluations))
        ok += plan.feasible
    return Row(
        vehicle.name, label, method, 1e3 * _median(plan_s), 1e3 * _median(cpu_s), 1e3 * _median(total_s),
        _median(landing), _median(touchdown), ok, seeds, _median(evals),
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
        vehicle.name, label, method, 1e3 * _median([r.planning_time_s for r in results]), math.nan, math.nan,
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


HEAD = (
    f"{'profile':<7} {'motors':<8} {'method':<22} {'plan ms':>8} {'cpu ms':>7} {'total ms':>8} {'landing s':>9} "
    f"{'optimum s':>9} {'ratio':>6} {'touchdown':>9} {'feasible':>8} {'evals':>6}"
)


def _print_row(row: Row, optimum: float, note: str = "") -> float:
    """One table line; returns the ratio (a ratio only means something for a plan that lands softly)."""
    ratio = row.landing_s / optimum if row.feasible == row.runs and math.isfinite(optimum) else math.nan
    print(
        f"{row.profile:<7} {row.limits:<8} {row.method:<22} {_num(row.plan_ms, 8, 1)} {_num(row.cpu_ms, 7, 1)} "
        f"{_num(row.total_ms, 8, 1)} {_num(row.landing_s, 9, 2)} {_num(optimum, 9, 2)} {_num(ratio, 6, 3)} "
        f"{_num(row.touchdown_mps, 9, 2)} {row.feasible:>4}/{row.runs:<3} {row.evaluations:>6.0f}{note}"
    )
    return ratio


def _headline(args: argparse.Namespace, have_casadi: bool, notes: list[str]) -> None:
    profiles = ("s500",) if args.quick else ("s500", "x500")
    for name in profiles:
        vehicle = load_profile(bundled_profile_path(name))
        for label, limits in LIMITS.items():
            request = replace(HEADLINE, motor_limits=limits)
            mga = _planner_row(vehicle, label, request, "horizon mga", args.seeds)
            rows: list[Row | str] = [mga]
            rows.append(_planner_row(vehicle, label, replace(request, algorithm="mpso"), "horizon mpso", args.seeds))
            budget = int(mga.evaluations)
            for lib in ("pygad", "pyswarms"):
                rows.append(_library_row(vehicle, label, request, lib, args.seeds, budget))
            optimum = _optimum(vehicle, request, mga.landing_s) if have_casadi else math.nan
            for row in rows:
                if isinstance(row, str):
                    if row not in notes:
                        notes.append(row)
                    continue
                _print_row(row, optimum)
            if name == "s500" and not args.quick:
                for cost in ("min-time", "min-distance"):
                    for alg in ("mga", "mpso"):
                        stepwise = replace(request, strategy="stepwise", algorithm=alg, cost=cost)
                        row = _planner_row(vehicle, label, stepwise, f"stepwise {alg} {cost}", args.stepwise_seeds)
                        paper = PAPER_PLAN_S[(cost, alg)] if label == "healthy" else math.nan
                        _print_row(row, math.nan, f"   paper: {paper:.2f} s" if math.isfinite(paper) else "")
            full = _optimum(vehicle, request, mga.landing_s, margin=1.0) if have_casadi else math.nan
            if math.isfinite(full):
                print(f"{'':<16} optimum at 100 % of the envelope's thrust (no control headroom): {full:.2f} s")


def _zones(args: argparse.Namespace, have_casadi: bool) -> None:
    vehicle = load_profile(bundled_profile_path("s500"))
    print(f"\nwith a building between the vehicle and the site: cylinder at {BUILDING.center_m}, "
          f"radius {BUILDING.radius_m:g} m, {BUILDING.top_z_m:g} m tall, margin {BUILDING.margin_m:g} m")  # fmt: skip
    for label, limits in LIMITS.items():
        request = replace(HEADLINE, motor_limits=limits, keep_out=(BUILDING,))
        mga = _planner_row(vehicle, label, request, "horizon mga + zone", args.seeds)
        mpso = _planner_row(vehicle, label, replace(request, algorithm="mpso"), "horizon mpso + zone", args.seeds)
        optimum = _optimum(vehicle, request, mga.landing_s) if have_casadi else math.nan
        for row in (mga, mpso):
            _print_row(row, optimum)


def held_out_cases(count: int, seed: int = HELD_OUT_SEED) -> list[tuple[str, PlanRequest]]:
    """Random cases from a fixed generator: start, target, weak motor and its fraction, vehicle."""
    rng = random.Random(seed)
    cases = []
    for _ in range(count):
        limits = [1.0, 1.0, 1.0, 1.0]
        limits[rng.randrange(4)] = round(rng.uniform(0.6, 1.0), 2)
        start = (round(rng.uniform(-150, 150), 1), round(rng.uniform(-150, 150), 1), round(rng.uniform(8, 40), 1))
        target = (round(rng.uniform(-20, 20), 1), round(rng.uniform(-20, 20), 1), 0.0)
        request = PlanRequest(start_m=start, target_m=target, motor_limits=(limits[0], limits[1], limits[2], limits[3]))
        cases.append((rng.choice(("s500", "x500")), request))
    return cases


def _held_out(args: argparse.Namespace, have_casadi: bool, seed: int, count: int, title: str) -> None:
    if not have_casadi or count <= 0:
        return
    print(f"\n{title} (random.Random({seed}), {count} cases, horizon mga, median of {args.seeds} seeds):")
    ratios, plan_ms, cpu_ms = [], [], []
    for name, request in held_out_cases(count, seed):
        vehicle = load_profile(bundled_profile_path(name))
        weak = next((f"m{i + 1} {e:.2f}" for i, e in enumerate(request.motor_limits) if e < 1.0), "healthy")
        row = _planner_row(vehicle, weak, request, f"{request.start_m}->{request.target_m[:2]}", args.seeds)
        optimum = _optimum(vehicle, request, row.landing_s)
        ratio = _print_row(row, optimum)
        ratios.append(ratio)
        plan_ms.append(row.plan_ms)
        cpu_ms.append(row.cpu_ms)
    finite = [r for r in ratios if math.isfinite(r)]
    if finite:
        print(f"{title}: ratio median {statistics.median(finite):.3f}, max {max(finite):.3f} "
              f"({len(finite)}/{len(ratios)} with an optimum and all runs feasible); plan ms median "
              f"{statistics.median(plan_ms):.1f}, cpu ms median {statistics.median(cpu_ms):.1f}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=7, help="seeds per horizon row (median)")
    parser.add_argument("--stepwise-seeds", type=int, default=3)
    parser.add_argument("--held-out", type=int, default=12, help="held-out random cases")
    parser.add_argument("--check-cases", type=int, default=16, help="cases of the second, independent held-out set")
    parser.add_argument("--fresh-cases", type=int, default=16, help="cases of the third, fresh held-out set")
    parser.add_argument("--quick", action="store_true", help="S500 only, no stepwise, no held-out cases")
    args = parser.parse_args()
    logging.getLogger("companion").setLevel(logging.WARNING)  # pyswarms turns the root logger up to INFO
    keep_freed_memory()  # as the service's planning worker does

    have_casadi = importlib.util.find_spec("casadi") is not None
    notes: list[str] = []
    if not have_casadi:
        notes.append("optimum: skipped (casadi is not installed: pip install casadi)")
    print(HEAD)
    print("-" * len(HEAD))
    _headline(args, have_casadi, notes)
    _zones(args, have_casadi)
    if not args.quick:
        _held_out(args, have_casadi, HELD_OUT_SEED, args.held_out, "held-out cases")
        _held_out(args, have_casadi, CHECK_SEED, args.check_cases, "second held-out set")
        _held_out(args, have_casadi, FRESH_SEED, args.fresh_cases, "third held-out set")
    for note in notes:
        print(note)


if __name__ == "__main__":
    main()
