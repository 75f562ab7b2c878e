"""Worker processes (the service's planner, a campaign's flights) that end with the process that started them.

A parent killed outright (SIGKILL, the OOM killer, systemd's last resort) cannot shut its process pool down, and
its spawned workers, blocked on a task or on a queue nobody writes to any more, are left running on their own
(measured: a campaign killed with SIGKILL left both flight workers running). On Linux the kernel kills them with
their parent instead (``prctl(PR_SET_PDEATHSIG)``); elsewhere this is a no-op. Call it first in a pool's
initializer; the pool must be created by a thread that lives as long as the pool (the kernel's signal follows
the creating thread).
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import os
import signal
import sys

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent() -> bool:
    """Have the kernel kill this process when its parent dies; True where that is in place.

    A parent that died before the request was made (nothing would then be sent) ends this process at once."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return False
    if prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        log.debug("prctl(PR_SET_PDEATHSIG) failed: errno %d", ctypes.get_errno())
        return False
    parent = multiprocessing.parent_process()
    if parent is not None and os.getppid() != parent.pid:
        os._exit(1)  # orphaned already
    return True
