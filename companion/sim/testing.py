"""Pytest fixtures and helpers for tests that fly against the fake autopilot (any test folder can use them).

In a ``conftest.py``::

    from companion.sim.testing import connect, fake, fake_factory, quiet_mavsdk, s500  # noqa: F401

Every fake binds port 0 (a fresh free port, never PX4's 14540/14550/14580) and every MAVSDK client made by
``connect`` is destroyed before the fakes stop (pytest finalizes fixtures in reverse order of setup).
Importing this module needs pytest and mavsdk.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from typing import Any

import mavsdk
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

from companion.profile import Vehicle, bundled_profile_path, load_profile
from companion.sim.autopilot import FakeAutopilot
from companion.sim.config import FakeConfig
from companion.sim.estimator import EstimatorConfig
from companion.sim.vehicle import hover_command

log = logging.getLogger(__name__)

FakeFactory = Callable[..., Awaitable[FakeAutopilot]]
Connector = Callable[[FakeAutopilot], Awaitable[Any]]


def _mavsdk_log(level: Any, message: str, file: str | None, line: int) -> bool:
    log.debug("mavsdk %s: %s", getattr(level, "name", level), message)
    return True  # keep MAVSDK's coloured stdout quiet; the messages go to logging


@pytest.fixture(scope="session", autouse=True)
def quiet_mavsdk() -> Iterator[None]:
    """Route MAVSDK's own log lines into ``logging`` (DEBUG) for the whole session."""
    mavsdk.log_subscribe(_mavsdk_log)
    yield
    mavsdk.log_unsubscribe()


@pytest.fixture(scope="session")
def s500() -> Vehicle:
    return load_profile(bundled_profile_path("s500"))


@pytest.fixture
async def fake_factory(s500: Vehicle) -> AsyncIterator[FakeFactory]:
    """``await make(**FakeConfig fields)`` -> a started fake on a free port; all are stopped at teardown."""
    started: list[FakeAutopilot] = []

    async def make(vehicle: Vehicle | None = None, **config: Any) -> FakeAutopilot:
        # the fake's own behaviour is tested on a perfect estimate unless a test asks for PX4's errors
        config.setdefault("estimator", EstimatorConfig.off())
        fa = FakeAutopilot(vehicle or s500, FakeConfig(**config))
        await fa.start()
        started.append(fa)
        return fa

    yield make
    for fa in started:
        await fa.stop()
    for fa in started:
        assert fa.endpoint.handler_errors == 0, "a MAVLink handler of the fake raised (see the log)"


@pytest.fixture
async def fake(fake_factory: FakeFactory) -> FakeAutopilot:
    """A fake on the ground at home, disarmed, default configuration."""
    return await fake_factory()


@pytest.fixture
async def connect() -> AsyncIterator[Connector]:
    """``system = await connect(fake)``: a MAVSDK 4 client (companion component) that discovered the fake."""
    stack = contextlib.AsyncExitStack()

    async def _connect(fa: FakeAutopilot) -> Any:
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        m = await stack.enter_async_context(Mavsdk(cfg))
        await m.add_any_connection(fa.url)
        system = await m.first_autopilot(timeout_s=5.0)
        assert system is not None, f"MAVSDK did not discover the fake at {fa.url}"
        return system

    yield _connect
    await stack.aclose()


async def wait_until(
    cond: Callable[[], bool], timeout_s: float, what: str = "condition", poll_s: float = 0.02
) -> float:
    """Poll ``cond`` until true; returns the time it took, fails the test on timeout."""
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout_s:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(poll_s)
    return time.monotonic() - t0


async def first(agen: Any, cond: Callable[[Any], bool], timeout_s: float, what: str = "sample") -> Any:
    """First item of an async generator (a MAVSDK subscription) that satisfies ``cond``, with a timeout."""

    async def run() -> Any:
        async for item in agen:
            if cond(item):
                return item
        raise AssertionError(f"subscription ended before {what}")

    try:
        return await asyncio.wait_for(run(), timeout_s)
    except TimeoutError:
        pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


def angle_diff_deg(a: float, b: float) -> float:
    return (a - b + 180.0) % 360.0 - 180.0


class Helpers:
    """The helpers above as one fixture (importing a ``conftest`` module by name is fragile)."""

    wait_until = staticmethod(wait_until)
    first = staticmethod(first)
    angle_diff_deg = staticmethod(angle_diff_deg)
    hover_command = staticmethod(hover_command)


@pytest.fixture
def helpers() -> type[Helpers]:
    return Helpers
