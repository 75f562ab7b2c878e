"""Worker processes end with the process that started them, even when it is killed outright (SIGKILL)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

PARENT = """
import concurrent.futures, multiprocessing, os, signal, sys, time
from companion.campaign import runner
from companion.service.landing import process_pool

if sys.argv[1] == "planner":
    pool = process_pool()
else:
    pool = concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                                  initializer=runner._init_worker)
print(pool.submit(os.getpid).result(), flush=True)
pool.submit(time.sleep, 20)  # the worker busy when its parent goes
time.sleep(0.3)
os.kill(os.getpid(), signal.SIGKILL)
"""
GONE_WITHIN_S = 5.0


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")  # a zombie has ended (a container's init may never reap it)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
@pytest.mark.parametrize("pool", ["planner", "campaign"])
def test_a_killed_parent_takes_its_workers_with_it(pool: str) -> None:
    proc = subprocess.run([sys.executable, "-c", PARENT, pool], capture_output=True, text=True, timeout=60,
                          check=False)
    assert proc.returncode == -9, proc.stderr[-2000:]
    worker = int(proc.stdout.split()[0])
    assert worker != os.getpid()
    deadline = time.monotonic() + GONE_WITHIN_S
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(worker), f"worker {worker} outlived its killed parent"
