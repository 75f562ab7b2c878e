"""One guard for every PX4 parameter the service changes: the old value is recorded before the write, every
change is undone on every way out, and "restored" means a read-back confirmed it.

PX4 does not range-check parameters set over MAVLink, so values are validated before they are sent
(:func:`companion.control.yaw.validate_param`). A write that fails half-way still counts as a change to undo:
the autopilot may have applied it without the acknowledgement reaching us.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping

from companion.errors import LinkError
from companion.service.link import Link
from companion.service.record import FlightRecord

log = logging.getLogger(__name__)

READBACK_TOLERANCE = 1e-6  # PX4 stores float32; compare relative to the value


def same_value(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=READBACK_TOLERANCE, abs_tol=READBACK_TOLERANCE)


class ParamGuard:
    """Applies parameter changes through a link and undoes them all, confirmed by read-back."""

    def __init__(self, link: Link, record: FlightRecord, now: Callable[[], float]) -> None:
        self._link = link
        self._record = record
        self._now = now
        self._original: dict[str, float] = {}  # name -> value before the service touched it
        self.restore_failures: list[str] = []

    @property
    def changed(self) -> bool:
        """Whether any parameter may differ from its original value."""
        return bool(self._original)

    async def apply(self, changes: Mapping[str, float]) -> None:
        """Set each parameter not already at its target; raises LinkError (the change is still undone later)."""
        for name, value in changes.items():
            current = await self._link.get_param(name)
            if same_value(current, value):
                continue
            self._original.setdefault(name, current)
            self._record.write("param", self._now(), name=name, old=current, new=value)
            try:
                await self._link.set_param(name, value)
            finally:
                # logged either way: a write whose ACK was lost may still have been applied
                log.info("set %s: %g -> %g", name, current, value)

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
        return not self._original
