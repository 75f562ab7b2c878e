from __future__ import annotations

import asyncio
import math

import pytest

from companion.control.setpoint import AttitudeSetpoint
from companion.errors import LinkError
from companion.service.streamer import SetpointStallError, SetpointStreamer

GOOD = AttitudeSetpoint(0.1, -0.1, 0.5, 0.5)


async def test_fixed_rate_without_drift() -> None:
    """Each send takes 8 ms: a sleep(period) loop would manage 1 / 28 ms = 36 per second, a fixed schedule 50.

    The bound leaves room for a few event-loop stalls on a loaded machine (a stall skips slots, never bursts).
    """
    sent: list[AttitudeSetpoint] = []

    async def send(sp: AttitudeSetpoint) -> None:
        await asyncio.sleep(0.008)
        sent.append(sp)

    streamer = SetpointStreamer(send, rate_hz=50.0, max_age_s=0.25)
    stop = asyncio.Event()
    asyncio.get_running_loop().call_later(1.0, stop.set)
    await streamer.run(lambda t: GOOD, stop)
    assert 42 <= streamer.stats.sent <= 51
    assert streamer.stats.percentile(50) == pytest.approx(0.02, abs=0.004)


async def test_nan_never_goes_out() -> None:
    sent: list[AttitudeSetpoint] = []

    async def send(sp: AttitudeSetpoint) -> None:
        sent.append(sp)

    streamer = SetpointStreamer(send, 50.0, 0.25)
    await streamer.send_once(GOOD)
    await streamer.send_once(AttitudeSetpoint(math.nan, 0.0, 0.0, 0.5))
    await streamer.send_once(AttitudeSetpoint(0.0, 0.0, 0.0, 1.7))
    assert sent == [GOOD, GOOD, GOOD]
    assert streamer.stats.rejected == 2
    fresh = SetpointStreamer(send, 50.0, 0.25)
    with pytest.raises(LinkError, match="first setpoint invalid"):
        await fresh.send_once(AttitudeSetpoint(0.0, 0.0, 0.0, math.inf))


async def test_stall_is_detected() -> None:
    async def send(sp: AttitudeSetpoint) -> None:
        return None

    now = [0.0]
    streamer = SetpointStreamer(send, 50.0, 0.25, clock=lambda: now[0])
    await streamer.send_once(GOOD)
    now[0] = 0.1
    await streamer.send_once(GOOD)
    now[0] = 0.5
    with pytest.raises(SetpointStallError, match="400 ms"):
        await streamer.send_once(GOOD)
