"""Service timing and cost: `companion run` as its own process against the fake PX4, measured from outside.

For each scenario (the paper's start point, landing site at home) it prints
- fault onset -> detection -> plan -> offboard engaged latencies (from the service's flight record and the
  fake's ground truth, on one clock: the fake runs in this process, the service records its clock offset),
- setpoint interval median / p99 over the whole landing and while a replan was computing,
- the service process's CPU (share of one core) and RSS while monitoring and while landing (/proc).

Usage: ``python benchmarks/service.py [--runs N]``. Real time: about 30 s per run.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.profile import bundled_profile_path, load_profile
from companion.sim import FakeAutopilot, FakeConfig
from companion.sim.config import ScheduledFault

FAULT_AT_S = 4.0
SCENARIOS: dict[str, tuple[ScheduledFault, ...]] = {
    "cap 0.6": (ScheduledFault(FAULT_AT_S, 2, 0.6, "cap"),),
    "cap 0.4": (ScheduledFault(FAULT_AT_S, 2, 0.4, "cap"),),
    "scale 0.8": (ScheduledFault(FAULT_AT_S, 3, 0.8, "scale"),),
    "2nd motor": (ScheduledFault(FAULT_AT_S, 2, 0.6, "cap"), ScheduledFault(FAULT_AT_S + 6.0, 1, 0.75, "scale")),
}
TICK = os.sysconf("SC_CLK_TCK")


def _proc(pid: int) -> tuple[float, float]:
    """(CPU seconds, RSS MiB) of a process."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / TICK
    rss_kb = next(int(line.split()[1]) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                  if line.startswith("VmRSS:"))
    return cpu, rss_kb / 1024.0


async def run_one(faults: tuple[ScheduledFault, ...], workdir: Path) -> dict[str, Any]:
    vehicle = load_profile(bundled_profile_path("s500"))
    record = workdir / "flight.jsonl"
    record.unlink(missing_ok=True)
    cfg = FakeConfig(spawn_enu_m=(100.0, 100.0, 20.0), faults=faults, params={"COM_OBL_RC_ACT": 4.0})
    samples: list[tuple[float, float, float]] = []  # (sim time, cpu s, rss MiB)
    async with FakeAutopilot(vehicle, cfg) as fa:
        conf = workdir / "companion.toml"
        conf.write_text(f'[connection]\nurl = "{fa.url}"\n[record]\npath = "{record}"\n'
                        '[[landing_sites]]\nnorth_m = 0.0\neast_m = 0.0\n')
        sim_at_launch = fa.sim_time_s
        wall_at_sim0 = time.time() - fa.sim_time_s
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "companion", "run", "--config", str(conf),
            stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL,
        )
        while proc.returncode is None:
            try:
                cpu, rss = _proc(proc.pid)
                samples.append((fa.sim_time_s, cpu, rss))
            except (FileNotFoundError, ProcessLookupError, StopIteration):
                pass
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(proc.wait(), 0.25)
            if fa.sim_time_s - sim_at_launch > 80.0:
                proc.terminate()
        touchdown = fa.events_of("touchdown")
        crash = bool(fa.events_of("crash"))
    recs = [json.loads(line) for line in record.read_text().splitlines()]
    start = next(r for r in recs if r["type"] == "event" and r.get("what") == "start")
    offset = start["wall_time_s"] - wall_at_sim0  # service clock + offset = fake's sim clock
    states = {r["new"]: r["t_s"] for r in recs if r["type"] == "state"}
    reports = [r["t_s"] for r in recs if r["type"] == "report"]
    plans = [r for r in recs if r["type"] == "plan"]
    sps = np.array([r["t_s"] for r in recs if r["type"] == "setpoint"])
    onset = FAULT_AT_S - offset  # ground-truth fault onset on the service's clock
    first = min(reports) if reports else None
    out: dict[str, Any] = {
        "detect_s": None if first is None else first - onset,
        "plan_s": None if "PLAN" not in states or "ENGAGE" not in states else states["ENGAGE"] - states["PLAN"],
        "engaged_s": None if "TRACK" not in states else states["TRACK"] - onset,
        "landed": bool(touchdown) and not crash and "DONE" in states and "FALLBACK" not in states,
        "touchdown_mps": touchdown[0].data["speed_mps"] if touchdown else None,
    }
    intervals = np.diff(sps)
    out["sp_p50_ms"] = float(np.percentile(intervals, 50) * 1e3) if intervals.size else None
    out["sp_p99_ms"] = float(np.percentile(intervals, 99) * 1e3) if intervals.size else None
    replan_windows = [(p["t_s"] - p["plan"]["planning_time_s"], p["t_s"]) for p in plans[1:]]
    during = [b - a for a, b in itertools.pairwise(sps)
              if any(lo - 0.05 <= a <= hi + 0.05 for lo, hi in replan_windows)]
    out["sp_replan_max_ms"] = float(max(during) * 1e3) if during else None
    out.update(_cpu_phases(samples, FAULT_AT_S, states, offset))
    return out


def _cpu_phases(
    samples: list[tuple[float, float, float]], fault_s: float, states: dict[str, float], offset: float
) -> dict[str, float | None]:
    def share(lo: float, hi: float) -> tuple[float | None, float | None]:
        win = [s for s in samples if lo <= s[0] <= hi]
        if len(win) < 2 or win[-1][0] <= win[0][0]:
            return None, None
        return (win[-1][1] - win[0][1]) / (win[-1][0] - win[0][0]), max(s[2] for s in win)

    mon_cpu, mon_rss = share(offset + 1.5, fault_s - 0.1)
    track_lo = states.get("TRACK")
    track_hi = states.get("TOUCHDOWN")
    land_cpu, land_rss = (None, None) if track_lo is None or track_hi is None else share(
        track_lo + offset + 0.5, track_hi + offset
    )
    return {"cpu_monitor": mon_cpu, "rss_monitor_mib": mon_rss, "cpu_landing": land_cpu, "rss_landing_mib": land_rss}


def _fmt(v: Any, spec: str) -> str:
    return "-" if v is None else format(v, spec)


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1, help="runs per scenario")
    args = parser.parse_args()
    head = (f"{'scenario':<10} {'detect s':>8} {'plan s':>7} {'engaged s':>9} {'landed':>6} {'td m/s':>6} "
            f"{'sp p50 ms':>9} {'sp p99 ms':>9} {'replan max':>10} {'cpu mon':>7} {'cpu land':>8} {'rss MiB':>7}")
    print(head)
    print("-" * len(head))
    with tempfile.TemporaryDirectory() as tmp:
        for name, faults in SCENARIOS.items():
            for _ in range(args.runs):
                r = await run_one(faults, Path(tmp))
                print(
                    f"{name:<10} {_fmt(r['detect_s'], '8.3f')} {_fmt(r['plan_s'], '7.3f')} "
                    f"{_fmt(r['engaged_s'], '9.3f')} {('yes' if r['landed'] else 'NO'):>6} "
                    f"{_fmt(r['touchdown_mps'], '6.2f')} {_fmt(r['sp_p50_ms'], '9.1f')} {_fmt(r['sp_p99_ms'], '9.1f')} "
                    f"{_fmt(r['sp_replan_max_ms'], '10.1f')} {_fmt(r['cpu_monitor'], '7.1%')} "
                    f"{_fmt(r['cpu_landing'], '8.1%')} {_fmt(r['rss_landing_mib'], '7.0f')}",
                    flush=True,
                )


if __name__ == "__main__":
    asyncio.run(main())
