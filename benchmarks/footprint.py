"""Where the monitoring CPU goes: `companion run` on a healthy hovering S500, per thread, next to the link alone.

For each round, in turn (interleaved, so a change of the machine's load hits every mode alike):
- ``service``: `companion run` monitoring (no fault);
- ``service excl``: the same with ``connection.exclusive = true`` (the streams nobody reads turned off);
- ``link only``: ``benchmarks/link_only.py``, the service's MAVSDK link with its subscriptions and requested
  rates and nothing reading them: MAVSDK's threads and the link's batching, the floor any service built on this
  link pays before it does any work.

Each row: the process's CPU (share of one core, from the scheduler's per-thread run time), the main thread's
share and wakeups per second (voluntary context switches), the two busiest other threads (MAVSDK's receive and
callback threads) and the rest.

``--autopilot fake`` (default) uses the project's fake PX4; ``--autopilot sitl`` starts PX4 SITL
(``COMPANION_PX4_BIN=<build>/bin/px4``, SIH with the S500), takes off to 20 m and measures against PX4's own
onboard MAVLink instance, which sends about 440 messages a second by default.

Usage: ``python benchmarks/footprint.py [--autopilot fake|sitl] [--seconds 30] [--rounds 2] [--instance 1]``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from companion.errors import CompanionError
from companion.profile import bundled_profile_path, load_profile
from companion.sim import FakeAutopilot, FakeConfig
from companion.sitl.cases import START_ALTITUDE_M, START_EAST_M, START_NORTH_M
from companion.sitl.process import Px4Build, onboard_remote_port
from companion.sitl.session import SitlSession

MODES = ("service", "service excl", "link only")
SETTLE_S = 8.0  # after the start: connected, parameters read, rates requested, calibration settled
HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class ThreadTimes:
    run_ns: int  # time on a CPU (/proc/.../schedstat: the scheduler's own clock, not tick sampling)
    wakeups: int  # voluntary context switches


def _threads(pid: int) -> dict[int, ThreadTimes]:
    out: dict[int, ThreadTimes] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError, StopIteration, ValueError):
            run_ns = int((task / "schedstat").read_text().split()[0])
            status = (task / "status").read_text().splitlines()
            wakeups = next(int(line.split()[1]) for line in status if line.startswith("voluntary_ctxt_switches:"))
            out[int(task.name)] = ThreadTimes(run_ns, wakeups)
    return out


def _commands(url: str, config: Path) -> dict[str, list[str]]:
    service = [sys.executable, "-m", "companion", "run", "--config"]
    link = [sys.executable, str(HERE / "link_only.py"), url]
    return {"service": [*service, str(config)], "service excl": [*service, str(config.with_suffix(".excl.toml"))],
            "link only": link}


async def _measure(cmd: list[str], seconds: float) -> str:
    proc = await asyncio.create_subprocess_exec(*cmd, stdin=asyncio.subprocess.DEVNULL,
                                                stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL)
    try:
        await asyncio.sleep(SETTLE_S)
        if proc.returncode is not None:
            return f"exited ({proc.returncode}) before the measurement"
        a, t0 = _threads(proc.pid), time.monotonic()
        await asyncio.sleep(seconds)
        b, dt = _threads(proc.pid), time.monotonic() - t0
    finally:
        with contextlib.suppress(ProcessLookupError):
            proc.terminate()
        await proc.wait()
    zero = ThreadTimes(0, 0)
    share = {tid: (t.run_ns - a.get(tid, zero).run_ns) / dt / 1e9 for tid, t in b.items()}
    wakes = {tid: (t.wakeups - a.get(tid, zero).wakeups) / dt for tid, t in b.items()}
    others = sorted((tid for tid in b if tid != proc.pid), key=lambda tid: -share[tid])
    busy = " ".join(f"{share[tid]:6.2%} {wakes[tid]:5.0f}/s" for tid in others[:2])
    rest = sum(share[tid] for tid in others[2:])
    return (f"{sum(share.values()):7.2%} {share.get(proc.pid, 0.0):7.2%} {wakes.get(proc.pid, 0.0):6.0f}/s "
            f"{busy:<28} {rest:6.2%}")


def _configs(workdir: Path, url: str, profile: Path) -> Path:
    base = (f'profile = "{profile}"\n[connection]\nurl = "{url}"\n'
            '[[landing_sites]]\nnorth_m = 0.0\neast_m = 0.0\n')
    config = workdir / "companion.toml"
    config.write_text(base)
    config.with_suffix(".excl.toml").write_text(base.replace("[connection]\n", "[connection]\nexclusive = true\n"))
    return config


async def _rounds(label: str, url: str, config: Path, seconds: float, rounds: int) -> None:
    print(f"{'autopilot':<9} {'mode':<13} {'cpu':>7} {'main':>7} {'main wk':>8} "
          f"{'busiest others (cpu, wakeups)':<28} {'rest':>6}", flush=True)
    commands = _commands(url, config)
    for _ in range(rounds):
        for mode in MODES:
            print(f"{label:<9} {mode:<13} {await _measure(commands[mode], seconds)}", flush=True)


async def on_fake(seconds: float, rounds: int) -> None:
    vehicle = load_profile(bundled_profile_path("s500"))
    cfg = FakeConfig(spawn_enu_m=(100.0, 100.0, 20.0), params={"COM_OBL_RC_ACT": 4.0})
    with tempfile.TemporaryDirectory() as tmp:
        async with FakeAutopilot(vehicle, cfg) as fa:
            config = _configs(Path(tmp), fa.url, bundled_profile_path("s500"))
            await _rounds("fake", fa.url, config, seconds, rounds)


def on_sitl(seconds: float, rounds: int, instance: int) -> int:
    try:
        build = Px4Build.required()
    except CompanionError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    profile = bundled_profile_path("s500")
    url = f"udpin://0.0.0.0:{onboard_remote_port(instance)}"
    with tempfile.TemporaryDirectory() as tmp, SitlSession(build, instance, Path(tmp) / "px4") as session:
        session.configure(load_profile(profile))
        session.flying(START_ALTITUDE_M, START_NORTH_M, START_EAST_M)
        asyncio.run(_rounds("sitl", url, _configs(Path(tmp), url, profile), seconds, rounds))
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--autopilot", choices=("fake", "sitl"), default="fake")
    parser.add_argument("--seconds", type=float, default=30.0, help="measured seconds per mode and round")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--instance", type=int, default=1, help="PX4 SITL instance (--autopilot sitl)")
    args = parser.parse_args()
    if args.autopilot == "sitl":
        return on_sitl(args.seconds, args.rounds, args.instance)
    asyncio.run(on_fake(args.seconds, args.rounds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
