"""PX4 SITL tests: opt-in (``pytest -m sitl``); they need a PX4 SITL build named by COMPANION_PX4_BIN.

Without it every ``sitl`` test is skipped with that reason; the default run deselects them anyway
(``-m 'not sitl'`` in pyproject). COMPANION_SITL_INSTANCE (default 1) picks the PX4 instance the tests start;
the other-instance test uses the next one. COMPANION_SITL_KEEP=DIR keeps each case's PX4 log, service log and
flight record there.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from companion.sitl.process import ENV_PX4_BIN, Px4Build

ENV_INSTANCE = "COMPANION_SITL_INSTANCE"
ENV_KEEP = "COMPANION_SITL_KEEP"
DEFAULT_INSTANCE = 1


@pytest.fixture(scope="session")
def px4_build() -> Px4Build:
    build = Px4Build.from_env()
    if build is None:
        pytest.skip(f"no PX4 SITL binary: set {ENV_PX4_BIN}=<PX4-Autopilot>/build/px4_sitl_default/bin/px4")
    return build


@pytest.fixture(scope="session")
def sitl_instance() -> int:
    return int(os.environ.get(ENV_INSTANCE, DEFAULT_INSTANCE))


@pytest.fixture(scope="session")
def keep_dir() -> Path | None:
    raw = os.environ.get(ENV_KEEP)
    return Path(raw) if raw else None
