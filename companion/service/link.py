"""The seam between the service and an autopilot: a small protocol, so any link can drive the service.

Implementations: :class:`companion.service.mavsdk_link.MavsdkLink` (PX4 through MAVSDK, the only module that
imports ``mavsdk``), :class:`companion.service.scripted_link.ScriptedLink` (tests script every reply) and
:class:`companion.sim.inprocess.InProcessLink` (the fake autopilot in the same process, for simulated time).

A link publishes telemetry into a :class:`~companion.service.hub.TelemetryHub` (through its plausibility
gates) and turns every failure of the transport into :class:`~companion.errors.LinkError`: the service never
sees a transport's own exception types.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass
from typing import Any, Protocol

from companion.control.setpoint import AttitudeSetpoint
from companion.service.hub import TelemetryHub

# PX4 parameters stored as INT32; everything else the service touches is FLOAT.
INT_PARAMS = frozenset({"COM_OBL_RC_ACT", "SYS_FAILURE_EN", "COM_ACT_FAIL_ACT", "MAV_1_CONFIG"})
# ESC_INFO (online and failure flags, error counts, temperatures) changes far more slowly than the rotor speed in
# ESC_STATUS: PX4's own onboard rate (10 Hz) is enough, and every message costs the link its parse and hand-over
ESC_INFO_MAX_RATE_HZ = 10.0
# Near the ground the accelerometer comes at up to PX4's IMU rate (250 Hz on SIH and most flight controllers): a
# touchdown's jolt is over within a sample or two (SIH stops a vehicle in one 4 ms step: 25-55 m/s^2 in one sample
# of its logs), which 50 Hz sampling misses four times in five. PX4 sends at most what it has.
CONTACT_IMU_RATE_HZ = 250.0


def esc_info_rate_hz(esc_rate_hz: float) -> float:
    """The ESC_INFO rate a link asks for when the service wants ESC telemetry at ``esc_rate_hz``."""
    return min(esc_rate_hz, ESC_INFO_MAX_RATE_HZ)


@dataclass(frozen=True)
class AutopilotIdentity:
    """Who the link talks to, from discovery: every raw message and command targets these ids."""

    system_id: int
    component_id: int


class Link(Protocol):
    """What the service needs from an autopilot link."""

    hub: TelemetryHub
    identity: AutopilotIdentity

    def stream_coroutines(self) -> list[Coroutine[Any, Any, None]]:
        """Telemetry consumers (they publish into :attr:`hub`); the service runs them in its TaskGroup."""
        ...

    async def request_rates(self, rate_hz: float, esc_rate_hz: float) -> None:
        """Telemetry at ``rate_hz``, ESC_STATUS at ``esc_rate_hz`` and ESC_INFO at :func:`esc_info_rate_hz`."""
        ...

    async def watch_contact(self) -> None:
        """The touchdown is near: the accelerometer at up to ``CONTACT_IMU_RATE_HZ`` from now on (a jolt lasts a
        sample or two). Never raises for a refused rate (logged: contact then comes from the estimate's cues)."""
        ...

    def pace_evidence(self, frames: Callable[[], int]) -> None:
        """While monitoring, the link may hand ESC frames over ``frames()`` at a time instead of one by one (it
        asks after every hand-over, on the event loop; 1: each as it comes). The service answers more than one
        only while its detector cannot trip within that many samples, so a detection is never delayed. A link
        that delivers each sample as it comes may ignore it."""
        ...

    async def get_param(self, name: str) -> float: ...

    async def set_param(self, name: str, value: float) -> None: ...

    async def land(self) -> None: ...

    async def hold(self) -> None: ...

    async def start_offboard(self) -> None:
        """Request OFFBOARD (setpoints must already be streaming); raises LinkError when refused."""
        ...

    async def send_setpoint(self, sp: AttitudeSetpoint) -> None:
        """One attitude setpoint; raises LinkError when it could not be sent."""
        ...


# Opens a link for a hub: ``async with connect(hub) as link: ...``; raises LinkError when nothing answers.
Connector = Callable[[TelemetryHub], AbstractAsyncContextManager[Link]]
