"""Running a campaign: the cases still to fly, on a local process pool or on Ray, results streamed to parquet.

One task is one case (the companion's flight and PX4 alone's); tasks are independent and deterministic (the
planner's latency is fixed in simulated time), so the same grid gives the same rows on any engine. No scheduler
of our own: :class:`concurrent.futures.ProcessPoolExecutor` locally, Ray's tasks on a cluster.
"""

from __future__ import annotations

import concurrent.futures
import logging
import multiprocessing
import os
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.campaign.flight import Case, fly_case
from companion.campaign.grid import Grid
from companion.campaign.results import RESULTS_NAME, finished_cases, read_rows, write_rows
from companion.errors import InputError
from companion.workers import die_with_parent

log = logging.getLogger(__name__)

SAVE_EVERY_S = 5.0  # a killed campaign loses at most this much work (plus the flights in progress)
RAY_LOCAL = "local"  # --ray local: start a Ray instance on this machine (any other value: ray.init's address)

Rows = list[dict[str, Any]]
ProgressFn = Callable[[int, int, float], None]  # done, total, elapsed wall seconds


def _quiet_fly_case(case: Case) -> Rows:
    """The task: one case, the service's per-flight log lines (faults, failed replans) silenced: rows say it."""
    logging.getLogger("companion").setLevel(logging.CRITICAL)
    return fly_case(case)


def _init_worker() -> None:
    """Workers leave Ctrl-C to the campaign: it stops handing out cases and lets the flights in progress end; a
    campaign killed outright takes them with it."""
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _pool_results(cases: list[Case], workers: int) -> Iterator[Rows]:
    ctx = multiprocessing.get_context("spawn")  # no inherited event loop, threads or MAVSDK state
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                                initializer=_init_worker) as pool:
        futures = [pool.submit(_quiet_fly_case, c) for c in cases]
        try:
            for fut in concurrent.futures.as_completed(futures):
                yield fut.result()
        finally:
            for fut in futures:
                fut.cancel()


def _connect_ray(address: str) -> Any:
    """``ray``, initialised: a local instance (``local``) or the cluster at ``address``; errors name ``--ray``."""
    try:
        import ray
    except ImportError:
        raise InputError("--ray: Ray is not installed (pip install 'companion[cluster]')") from None
    local = address == RAY_LOCAL
    try:
        ray.init(address=None if local else address, logging_level=logging.WARNING, log_to_driver=False,
                 include_dashboard=False if local else None)
    except (ConnectionError, ValueError, RuntimeError) as e:
        raise InputError(f"--ray {address}: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    return ray


def _ray_results(ray: Any, cases: list[Case]) -> Iterator[Rows]:
    try:
        task = ray.remote(num_cpus=1)(_quiet_fly_case)
        pending = [task.remote(c) for c in cases]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        ray.shutdown()


@dataclass(frozen=True)
class CampaignRun:
    """What one invocation did."""

    rows: Rows  # every row in the results file afterwards
    flown_cases: int
    skipped_cases: int
    wall_s: float
    workers: int
    engine: str


def default_workers() -> int:
    return len(os.sched_getaffinity(0))


def run_campaign(grid: Grid, out: Path, workers: int | None = None, ray_address: str | None = None,
                 progress: ProgressFn | None = None) -> CampaignRun:
    """Fly every case of ``grid`` not yet in ``out/results.parquet``; the file is rewritten every few seconds."""
    ray = _connect_ray(ray_address) if ray_address is not None else None  # before anything is written
    out.mkdir(parents=True, exist_ok=True)
    path = out / RESULTS_NAME
    previous = read_rows(path)
    finished = finished_cases(previous)
    rows = [r for r in previous if r["case_id"] in finished]  # a half-flown case is flown again, whole
    todo = [c for c in grid.cases() if c.case_id not in finished]
    skipped = len(grid.cases()) - len(todo)
    n_workers = workers if workers is not None else default_workers()
    engine = f"ray:{ray_address}" if ray_address is not None else "pool"
    log.info("%d cases to fly, %d already in %s (%s)", len(todo), skipped, path, engine)
    results = _ray_results(ray, todo) if ray is not None else _pool_results(todo, n_workers)
    t0 = time.perf_counter()
    last_save = t0
    done = 0
    try:
        if progress is not None:
            progress(0, len(todo), 0.0)
        for case_rows in results:
            rows.extend(case_rows)
            done += 1
            now = time.perf_counter()
            if progress is not None:
                progress(done, len(todo), now - t0)
            if now - last_save >= SAVE_EVERY_S:
                write_rows(path, rows)
                last_save = now
    finally:
        write_rows(path, rows)
    return CampaignRun(rows, done, skipped, time.perf_counter() - t0, n_workers, engine)
