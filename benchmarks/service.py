"""Service timing and cost: `companion run` as its own process against the fake PX4, measured from outside.

For each scenario (the paper's start point, landing site at home) it prints
- fault onset -> detection latency, the first plan's computing time, onset -> TRACK (from the service's flight
  record and the fake's ground truth, on one clock: the fake runs in this process, the service records its
  clock offset),
- setpoint interval median / p99 over the whole landing and while a replan was computing,
- the service process's CPU (share of one core) while monitoring and while landing, its main thread's wakeups
  per second (voluntary context switches: each is one return from the event loop's epoll wait), the CPU per
  telemetry sample of the streams it subscribes to (ATTITUDE, LOCAL_POSITION_NED, HIGHRES_IMU,
  ACTUATOR_OUTPUT_STATUS, ESC_STATUS, ESC_INFO at the rates it asked the fake for) and its RSS (/proc).

``--soak-s S`` instead runs the service on a healthy vehicle for S seconds (monitoring only) and prints RSS
every minute, its growth after the first minute, CPU, wakeups and the CPU of each of the process's busy threads.
``--exclusive`` runs the service with ``connection.exclusive = true`` (the streams it never reads turned off);
``--record`` gives the soak a flight record too, as a board would run it (the scenario runs always record).

Usage: ``python benchmarks/service.py [--runs N] [--scenario NAME] [--soak-s 600 [--record]] [--exclusive]``. Real time:
about 30 s per run.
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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.profile import bundled_profile_path, load_profile
from companion.sim import FakeAutopilot, FakeConfig
from companion.sim.config import ScheduledFault

FAULT_AT_S = 12.0  # sim time: the service starts (~2 s) and then monitors for ~8 s, long enough to measure
MONITOR_SETTLE_S = 1.5  # after the service's start: connected, parameters read, rates requested
SCENARIOS: dict[str, tuple[ScheduledFault, ...]] = {
    "cap 0.6": (ScheduledFault(FAULT_AT_S, 2, 0.6, "cap"),),
    "cap 0.4": (ScheduledFault(FAULT_AT_S, 2, 0.4, "cap"),),
    "scale 0.8": (ScheduledFault(FAULT_AT_S, 3, 0.8, "scale"),),
    "2nd motor": (ScheduledFault(FAULT_AT_S, 2, 0.6, "cap"), ScheduledFault(FAULT_AT_S + 6.0, 1, 0.75, "scale")),
}
TICK = os.sysconf("SC_CLK_TCK")
# the MAVLink messages behind the streams the MAVSDK link subscribes to (MAVSDK derives the rest from these)
SUBSCRIBED_MSG_IDS = {"ATTITUDE": 30, "LOCAL_POSITION_NED": 32, "HIGHRES_IMU": 105, "ACTUATOR_OUTPUT_STATUS": 375,
                      "ESC_STATUS": 291, "ESC_INFO": 290}
SOAK_WARM_UP_S = 60.0  # RSS growth is counted from here (imports, MAVSDK buffers and pools settle first)
SOAK_PRINT_EVERY_S = 60.0


@dataclass(frozen=True)
class ProcSample:
    t_s: float  # the fake's sim clock
    cpu_s: float  # user + system, all threads
    rss_mib: float
    wakeups: int  # the main thread's voluntary context switches
    samples: float  # subscribed-stream samples the fake has scheduled so far (integral of its rates)


def _cpu_s(stat_path: Path) -> float:
    fields = stat_path.read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def _status_field(status_path: Path, key: str) -> int:
    return next(int(line.split()[1]) for line in status_path.read_text().splitlines() if line.startswith(key))


def _proc(pid: int) -> tuple[float, float, int]:
    """(CPU seconds of all threads, RSS MiB, main-thread voluntary context switches) of a process."""
    status = Path(f"/proc/{pid}/status")
    return (_cpu_s(Path(f"/proc/{pid}/stat")), _status_field(status, "VmRSS:") / 1024.0,
            _status_field(status, "voluntary_ctxt_switches:"))


def _threads(pid: int) -> dict[int, float]:
    """CPU seconds per thread id."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            out[int(task.name)] = _cpu_s(task / "stat")
    return out


def _subscribed_rate_hz(fa: FakeAutopilot) -> float:
    """Samples per second of the subscribed streams, at the intervals the fake is sending them now."""
    total = 0.0
    for msg_id in SUBSCRIBED_MSG_IDS.values():
        interval_us = fa.telemetry.interval_us(msg_id)
        total += 1e6 / interval_us if interval_us > 0 else 0.0
    return total


class _Sampler:
    """Samples the service process from outside, on the fake's clock."""

    def __init__(self, fa: FakeAutopilot, pid: int) -> None:
        self._fa = fa
        self.pid = pid
        self.samples: list[ProcSample] = []
        self._streamed = 0.0
        self._last_t: float | None = None

    def take(self) -> None:
        t = self._fa.sim_time_s
        if self._last_t is not None:
            self._streamed += _subscribed_rate_hz(self._fa) * (t - self._last_t)
        self._last_t = t
        with contextlib.suppress(FileNotFoundError, ProcessLookupError, StopIteration):
            cpu, rss, wakeups = _proc(self.pid)
            self.samples.append(ProcSample(t, cpu, rss, wakeups, self._streamed))


def _connection(url: str, exclusive: bool) -> str:
    """The service configuration's [connection] table."""
    return f'[connection]\nurl = "{url}"\n' + ("exclusive = true\n" if exclusive else "")


async def run_one(faults: tuple[ScheduledFault, ...], workdir: Path, exclusive: bool = False) -> dict[str, Any]:
    vehicle = load_profile(bundled_profile_path("s500"))
    record = workdir / "flight.jsonl"
    record.unlink(missing_ok=True)
    cfg = FakeConfig(spawn_enu_m=(100.0, 100.0, 20.0), faults=faults, params={"COM_OBL_RC_ACT": 4.0})
    async with FakeAutopilot(vehicle, cfg) as fa:
        conf = workdir / "companion.toml"
        conf.write_text(_connection(fa.url, exclusive) + f'[record]\npath = "{record}"\n'
                        '[[landing_sites]]\nnorth_m = 0.0\neast_m = 0.0\n')
        sim_at_launch = fa.sim_time_s
        wall_at_sim0 = time.time() - fa.sim_time_s
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "companion", "run", "--config", str(conf),
            stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL,
        )
        sampler = _Sampler(fa, proc.pid)
        while proc.returncode is None:
            sampler.take()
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
        "plan_s": plans[0]["plan"]["planning_time_s"] if plans else None,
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
    out.update(_phase("mon", sampler.samples, offset + MONITOR_SETTLE_S, FAULT_AT_S - 0.1))
    track_lo, track_hi = states.get("TRACK"), states.get("TOUCHDOWN")
    out.update(_phase("land", sampler.samples, None if track_lo is None else track_lo + offset + 0.5,
                      None if track_hi is None else track_hi + offset))
    return out


def _phase(name: str, samples: list[ProcSample], lo: float | None, hi: float | None) -> dict[str, float | None]:
    """CPU share, main-thread wakeups/s, CPU per subscribed sample (us) and peak RSS between ``lo`` and ``hi``."""
    win = [] if lo is None or hi is None else [s for s in samples if lo <= s.t_s <= hi]
    keys = (f"cpu_{name}", f"wake_{name}", f"us_per_sample_{name}", f"rss_{name}_mib")
    if len(win) < 2 or win[-1].t_s <= win[0].t_s:
        return dict.fromkeys(keys)
    a, b = win[0], win[-1]
    dt = b.t_s - a.t_s
    streamed = b.samples - a.samples
    return dict(zip(keys, (
        (b.cpu_s - a.cpu_s) / dt, (b.wakeups - a.wakeups) / dt,
        (b.cpu_s - a.cpu_s) / streamed * 1e6 if streamed > 0 else None, max(s.rss_mib for s in win),
    ), strict=True))


def _fmt(v: Any, spec: str) -> str:
    return "-" if v is None else format(v, spec)


async def soak(seconds: float, exclusive: bool = False, record: bool = False) -> None:
    """A healthy vehicle for ``seconds``: the service only monitors; RSS, CPU and wakeups over the whole run."""
    vehicle = load_profile(bundled_profile_path("s500"))
    cfg = FakeConfig(spawn_enu_m=(100.0, 100.0, 20.0), params={"COM_OBL_RC_ACT": 4.0})
    with tempfile.TemporaryDirectory() as tmp:
        conf = Path(tmp) / "companion.toml"
        async with FakeAutopilot(vehicle, cfg) as fa:
            recording = f'[record]\npath = "{Path(tmp) / "flight.jsonl"}"\n' if record else ""
            conf.write_text(_connection(fa.url, exclusive) + recording
                            + '[[landing_sites]]\nnorth_m = 0.0\neast_m = 0.0\n')
            proc = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "companion", "run", "--config", str(conf),
                stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL,
            )
            sampler = _Sampler(fa, proc.pid)
            start = fa.sim_time_s
            await asyncio.sleep(MONITOR_SETTLE_S)
            threads_at_warm_up: dict[int, float] = {}
            next_print = start + SOAK_WARM_UP_S
            print(f"{'t s':>6} {'rss MiB':>8} {'cpu':>6} {'wakeups/s':>9} {'us/sample':>9}", flush=True)
            while fa.sim_time_s - start < seconds and proc.returncode is None:
                sampler.take()
                if not threads_at_warm_up and fa.sim_time_s - start >= SOAK_WARM_UP_S:
                    threads_at_warm_up = _threads(proc.pid)
                if fa.sim_time_s >= next_print and len(sampler.samples) >= 2:
                    next_print += SOAK_PRINT_EVERY_S
                    ph = _phase("x", sampler.samples, fa.sim_time_s - SOAK_PRINT_EVERY_S, fa.sim_time_s)
                    print(f"{fa.sim_time_s - start:6.0f} {sampler.samples[-1].rss_mib:8.1f} "
                          f"{_fmt(ph['cpu_x'], '6.1%')} {_fmt(ph['wake_x'], '9.0f')} "
                          f"{_fmt(ph['us_per_sample_x'], '9.0f')}", flush=True)
                await asyncio.sleep(1.0)
            threads_end = _threads(proc.pid) if proc.returncode is None else {}
            proc.terminate()
            await proc.wait()
    warm = [s for s in sampler.samples if s.t_s - start >= SOAK_WARM_UP_S]
    if len(warm) < 2:
        print("soak: too short (or the service stopped) to measure")
        return
    a, b = warm[0], warm[-1]
    minutes = (b.t_s - a.t_s) / 60.0
    ph = _phase("all", warm, a.t_s, b.t_s)
    print(f"soak {b.t_s - start:.0f} s: RSS {a.rss_mib:.1f} -> {b.rss_mib:.1f} MiB after the first minute "
          f"({(b.rss_mib - a.rss_mib) / minutes:+.2f} MiB/min, peak {max(s.rss_mib for s in warm):.1f}); "
          f"CPU {_fmt(ph['cpu_all'], '.1%')}, main-thread wakeups {_fmt(ph['wake_all'], '.0f')}/s, "
          f"{_fmt(ph['us_per_sample_all'], '.0f')} us CPU per subscribed sample")
    dt = b.t_s - a.t_s
    busy = sorted(((threads_end[t] - threads_at_warm_up.get(t, 0.0)) / dt, t) for t in threads_end)[::-1]
    print("threads: " + ", ".join(f"{'main' if t == proc.pid else t} {c:.1%}" for c, t in busy if c >= 0.001))


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1, help="runs per scenario")
    parser.add_argument("--scenario", choices=sorted(SCENARIOS), action="append", help="only these (repeatable)")
    parser.add_argument("--soak-s", type=float, default=None, help="monitoring soak of this many seconds instead")
    parser.add_argument("--exclusive", action="store_true", help="connection.exclusive = true for the service")
    parser.add_argument("--record", action="store_true", help="the soak with a flight record")
    args = parser.parse_args()
    if args.soak_s is not None:
        await soak(args.soak_s, args.exclusive, args.record)
        return
    head = (f"{'scenario':<10} {'detect s':>8} {'plan s':>7} {'engaged s':>9} {'landed':>6} {'td m/s':>6} "
            f"{'sp p50 ms':>9} {'sp p99 ms':>9} {'replan max':>10} {'cpu mon':>7} {'cpu land':>8} "
            f"{'wake/s mon':>10} {'wake/s land':>11} {'us/sample mon':>13} {'rss MiB':>7}")
    print(head)
    print("-" * len(head))
    with tempfile.TemporaryDirectory() as tmp:
        for name, faults in SCENARIOS.items():
            if args.scenario and name not in args.scenario:
                continue
            for _ in range(args.runs):
                r = await run_one(faults, Path(tmp), args.exclusive)
                print(
                    f"{name:<10} {_fmt(r['detect_s'], '8.3f')} {_fmt(r['plan_s'], '7.3f')} "
                    f"{_fmt(r['engaged_s'], '9.3f')} {('yes' if r['landed'] else 'NO'):>6} "
                    f"{_fmt(r['touchdown_mps'], '6.2f')} {_fmt(r['sp_p50_ms'], '9.1f')} {_fmt(r['sp_p99_ms'], '9.1f')} "
                    f"{_fmt(r['sp_replan_max_ms'], '10.1f')} {_fmt(r['cpu_mon'], '7.1%')} "
                    f"{_fmt(r['cpu_land'], '8.1%')} {_fmt(r['wake_mon'], '10.0f')} {_fmt(r['wake_land'], '11.0f')} "
                    f"{_fmt(r['us_per_sample_mon'], '13.0f')} {_fmt(r['rss_land_mib'], '7.0f')}",
                    flush=True,
                )


if __name__ == "__main__":
    asyncio.run(main())
