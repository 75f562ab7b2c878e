"""PX4 SITL sessions: opt-in (``pytest -m sitl``), skipped unless COMPANION_SITL_URL names a running SITL."""

from __future__ import annotations

import os

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if os.environ.get("COMPANION_SITL_URL"):
        return
    skip = pytest.mark.skip(reason="no PX4 SITL: set COMPANION_SITL_URL (e.g. udpin://0.0.0.0:14540), see README")
    for item in items:
        if "sitl" in item.keywords:
            item.add_marker(skip)
