"""The fake's shortcuts for simulated time give the very flight the plain way gives: noise drawn in blocks, streams
nobody reads left unbuilt, steps run back to back while nothing else is due, timers for one time in order."""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np

from companion.campaign.flight import Case, fake_config
from companion.profile import Vehicle
from companion.sim import FakeAutopilot
from companion.sim.draws import NormalDraws
from companion.sim.telemetry import Snapshot
from companion.sim.virtual_time import VirtualTimeLoop, run_virtual


def test_block_draws_are_the_one_by_one_draws_in_order() -> None:
    draws = NormalDraws(np.random.default_rng(11), block=5)
    got = [draws.one(), *draws.take(3), *draws.take(7), draws.one(), *draws.take(5)]
    single = np.random.default_rng(11)
    assert got == [float(single.standard_normal()) for _ in range(17)]


def test_timers_for_the_same_time_fire_in_the_order_they_were_made() -> None:
    fired: list[int] = []

    async def main() -> None:
        loop = asyncio.get_running_loop()
        for i in range(40):  # a heap of ties and near-ties: heapq alone would not keep this order
            loop.call_at(1.0 + (i % 3) * 1e-3, fired.append, i)
        await asyncio.sleep(2.0)

    run_virtual(main())
    assert fired == sorted(range(40), key=lambda i: (i % 3, i))


def test_skip_idle_only_when_nothing_else_is_due() -> None:
    async def main() -> list[tuple[bool, float]]:
        loop = asyncio.get_running_loop()
        assert isinstance(loop, VirtualTimeLoop)
        out = [(loop.skip_idle(0.5), loop.time())]  # nothing scheduled: the clock jumps
        handle = loop.call_at(1.0, lambda: None)
        out.append((loop.skip_idle(0.5), loop.time()))  # a timer at exactly that time: sleep instead
        handle.cancel()
        loop.call_soon(lambda: None)
        out.append((loop.skip_idle(0.1), loop.time()))  # a ready callback: sleep instead
        return out

    assert run_virtual(main()) == [(True, 0.5), (False, 0.5), (False, 0.5)]


def _flight(vehicle: Vehicle, skip_unread: bool) -> list[str]:
    """Every message the in-process peer reads of a 3 s flight through a motor fault (repr, all digits)."""
    case = Case("s500", 2, "cap", 0.6, 20.0, "esc", 4, onset_s=1.0, gust_mps2=0.5)
    reads = frozenset({"ATTITUDE", "LOCAL_POSITION_NED", "HIGHRES_IMU", "ESC_STATUS", "ESC_INFO"})
    seen: list[str] = []

    def sink(msg: Any) -> None:
        if msg.get_type() in reads:
            seen.append(repr(msg.to_dict()))

    async def fly() -> None:
        fake = FakeAutopilot(vehicle, fake_config(case))
        fake.endpoint.local_sink = sink
        fake.endpoint.local_reads = reads if skip_unread else None
        for msg_id in (31, 32, 105, 290, 291):  # ATTITUDE_QUATERNION and the read ones at 50 Hz, as the service asks
            fake.telemetry.set_interval(msg_id, 20_000, 0.0)
        await fake.start(udp=False)
        await asyncio.sleep(3.0)
        await fake.stop()

    run_virtual(fly())
    return seen


def test_unread_streams_are_skipped_without_changing_the_others(s500: Vehicle) -> None:
    plain = _flight(s500, skip_unread=False)
    assert len(plain) > 500
    assert _flight(s500, skip_unread=True) == plain


def test_a_fake_nobody_listens_to_builds_no_message_and_flies_the_same(s500: Vehicle) -> None:
    case = Case("s500", 2, "cap", 0.6, 20.0, "esc", 4, onset_s=1.0, gust_mps2=0.5)

    def fly(sink: bool) -> tuple[list[float], list[tuple[float, str]], list[str]]:
        built: list[str] = []

        async def main() -> tuple[list[float], list[tuple[float, str]]]:
            fake = FakeAutopilot(s500, fake_config(case))
            if sink:  # an in-process peer that reads everything
                fake.endpoint.local_sink = lambda msg: None
            build = fake.telemetry.build_due

            def counted(name: str, snap: Snapshot) -> Any | None:
                built.append(name)
                return build(name, snap)

            fake.telemetry.build_due = counted  # type: ignore[method-assign]
            await fake.start(udp=False)
            await asyncio.sleep(3.0)
            await fake.stop()
            return fake.state_enu.tolist(), [(e.t_s, e.kind) for e in fake.events]

        state, events = run_virtual(main())
        return state, events, built

    alone, listened = fly(sink=False), fly(sink=True)
    assert alone[2] == [] and len(listened[2]) > 500
    assert alone[:2] == listened[:2]  # the same draws for gusts and estimator: the same flight
