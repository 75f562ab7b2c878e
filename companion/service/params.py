"""One guard for every PX4 parameter the service changes: the old value is recorded before the write, every
change is undone on every way out, and "restored" means a read-back confirmed it.

PX4 does not range-check parameters set over MAVLink, so values are validated before they are sent
(:func:`companion.control.yaw.validate_param`). A write that fails half-way still counts as a change to undo:
the autopilot may have applied it without the acknowledgement reaching us.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable, Iterable, Mapping

from companion.errors import LinkError
from companion.service.link import Link
from companion.service.record import FlightRecord

log = logging.getLogger(__name__)

READBACK_TOLERANCE = 1e-6  # PX4 stores float32; compare relative to the value
PREFETCH_FRESH_S = 60.0  # a value read this recently is taken as the one to restore, without reading it again


def same_value(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=READBACK_TOLERANCE, abs_tol=READBACK_TOLERANCE)


class ParamGuard:
    """Applies parameter changes through a link and undoes them all, confirmed by read-back."""

    def __init__(self, link: Link, record: FlightRecord, now: Callable[[], float]) -> None:
        self._link = link
        self._record = record
        self._now = now
        self._original: dict[str, float] = {}  # name -> value before the service touched it
        self._known: dict[str, tuple[float, float]] = {}  # name -> (value, when read), before any change
        self._written: dict[str, float] = {}  # name -> what the service last wrote
        self.restore_failures: list[str] = []

    @property
    def changed(self) -> bool:
        """Whether any parameter may differ from its original value."""
        return bool(self._original)

    async def prefetch(self, names: Iterable[str]) -> None:
        """Read parameters the service may change, so that changing them later costs one write, not a read too
        (every round trip delays relieving a weak motor). Values already changed by the service are kept."""
        for name in names:
            if name not in self._original:
                self._known[name] = (await self._link.get_param(name), self._now())

    async def _current(self, name: str) -> float:
        known = self._known.get(name)
        if known is not None and self._now() - known[1] <= PREFETCH_FRESH_S:
            return known[0]
        return await self._link.get_param(name)

    async def _apply_one(self, name: str, value: float) -> None:
        if name in self._written and same_value(self._written[name], value):
            return
        current = self._written[name] if name in self._written else await self._current(name)
        if name not in self._original and same_value(current, value):
            return
        self._original.setdefault(name, current)
        self._record.write("param", self._now(), name=name, old=current, new=value)
        self._written[name] = value
        try:
            await self._link.set_param(name, value)
        finally:
            # logged either way: a write whose ACK was lost may still have been applied
            log.info("set %s: %g -> %g", name, current, value)

    async def apply(self, changes: Mapping[str, float]) -> None:
        """Set each parameter not already at its target, all at once; raises LinkError (every change that may
        have reached the autopilot is still undone by :meth:`restore`)."""
        results = await asyncio.gather(*(self._apply_one(n, v) for n, v in changes.items()), return_exceptions=True)
        for r in results:
            if isinstance(r, BaseException):
                raise r

    async def revert(self, names: Iterable[str]) -> None:
        """Write back the original value of the named parameters the service changed (a lower yaw level)."""
        for name in [n for n in names if n in self._original]:
            old = self._original[name]
            await self._link.set_param(name, old)
            self._record.write("param", self._now(), name=name, old=self._written.get(name), new=old, reverted=True)
            log.info("reverted %s to %g", name, old)
            del self._original[name]
            self._written.pop(name, None)
            self._known[name] = (old, self._now())

    @property
    def changed_names(self) -> frozenset[str]:
        return frozenset(self._original)

    async def restore(self) -> bool:
        """Write back every original value and confirm it by reading it; True when all are confirmed."""
        self.restore_failures = []
        for name, old in list(self._original.items()):
            try:
                await self._link.set_param(name, old)
                readback = await self._link.get_param(name)
            except LinkError as e:
                log.error("could not restore %s to %g: %s", name, old, e)
                self.restore_failures.append(name)
                continue
            if not same_value(readback, old):
                log.error("restoring %s: wrote %g, autopilot reports %g", name, old, readback)
                self.restore_failures.append(name)
                continue
            log.info("restored %s to %g", name, old)
            self._record.write("param", self._now(), name=name, old=None, new=old, restored=True)
            del self._original[name]
            self._written.pop(name, None)
            self._known[name] = (old, self._now())
        return not self._original
