"""A scripted :class:`~companion.service.link.Link` for tests: every call recorded, any call made to fail.

Standalone, it plays a minimal PX4: the telemetry a test sets (:meth:`ScriptedLink.airborne`,
:meth:`ScriptedLink.set_mode`, :meth:`ScriptedLink.outputs`) is republished at a steady rate, OFFBOARD is reported
after :meth:`~ScriptedLink.start_offboard` and the vehicle disarms some seconds after LAND.

Wrapping another link (``inner``, e.g. the in-process fake autopilot), it forwards every call and lets the real
autopilot answer and publish, and only records the calls and injects the scripted failures: a failure can then be
forced at an exact call of a real flight.

    link = ScriptedLink(loop.time, inner=inprocess_connector(fake, loop.time))
    link.fail("set_param", "MC_YAWRATE_P", LinkError("no ACK"))
    service = CompanionService(cfg, vehicle, connect=scripted_connector(link), ...)
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import types
from collections.abc import Callable, Coroutine, Mapping
from contextlib import AbstractAsyncContextManager, AsyncExitStack
from dataclasses import dataclass
from typing import Any

from companion.control.setpoint import AttitudeSetpoint
from companion.errors import LinkError
from companion.service.hub import TelemetryHub
from companion.service.link import AutopilotIdentity, Connector, Link
from companion.service.telemetry import ActuatorOutputs, AttitudeState, FlightStatus, Kinematics

log = logging.getLogger(__name__)

# What the standalone link answers for the parameters the service reads or changes (PX4's defaults, with the
# offboard-loss action a companion without RC needs).
DEFAULT_PARAMS: Mapping[str, float] = types.MappingProxyType({
    "MPC_THR_HOVER": 0.5, "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 4.0, "COM_ACT_FAIL_ACT": 0.0,
    "MC_YAWRATE_P": 0.2, "MC_YAWRATE_I": 0.1, "MC_YAWRATE_D": 0.0, "MC_YAW_P": 2.8, "MC_YR_INT_LIM": 0.3,
    "MC_YAWRATE_FF": 0.0,
})
DEFAULT_RATE_HZ = 50.0  # the standalone telemetry rate until the service asks for one
DEFAULT_DISARM_AFTER_LAND_S = 2.0
STANDALONE_IDENTITY = AutopilotIdentity(1, 1)


@dataclass(frozen=True)
class Call:
    """One call the service made: when (link clock), which method, its arguments and what it raised."""

    t_s: float
    method: str
    args: tuple[Any, ...]
    error: str | None = None


@dataclass
class _Failure:
    method: str
    key: object | None  # the first argument to match (a parameter name), None for any call of ``method``
    error: BaseException
    skip: int  # matching calls let through before the first failure
    times: int | None  # failures left (None: every matching call from then on)

    def matches(self, method: str, args: tuple[Any, ...]) -> bool:
        return method == self.method and (self.key is None or (bool(args) and args[0] == self.key))


class ScriptedLink:
    """A :class:`~companion.service.link.Link` whose replies the test scripts; see the module docstring."""

    def __init__(
        self, clock: Callable[[], float], *, inner: Connector | None = None,
        params: Mapping[str, float] | None = None, disarm_after_land_s: float | None = DEFAULT_DISARM_AFTER_LAND_S,
        offboard_switches_mode: bool = True,
    ) -> None:
        self._clock = clock
        self._inner_connector = inner
        self._inner: Link | None = None
        self._exit = AsyncExitStack()
        self.hub = TelemetryHub.create(clock)  # replaced by the service's hub on connect
        self.identity = STANDALONE_IDENTITY
        self.params: dict[str, float] = dict(DEFAULT_PARAMS if params is None else params)
        self.disarm_after_land_s = disarm_after_land_s
        self.offboard_switches_mode = offboard_switches_mode
        self.calls: list[Call] = []
        self.setpoints: list[tuple[float, AttitudeSetpoint]] = []
        self.silent = False  # standalone: stop publishing (a stalled link)
        self._failures: list[_Failure] = []
        self._kept: dict[str, float] = {}
        self._rate_hz = DEFAULT_RATE_HZ
        self._kinematics: Kinematics | None = None
        self._attitude: AttitudeState | None = None
        self._outputs: ActuatorOutputs | None = None
        self._status = FlightStatus(armed=False, in_air=False, landed_state="ON_GROUND", flight_mode="POSCTL")
        self._timers: list[asyncio.TimerHandle] = []

    # -- the script -----------------------------------------------------------------------------------------

    def fail(
        self, method: str, key: object | None = None, error: BaseException | None = None, *, skip: int = 0,
        times: int | None = None,
    ) -> None:
        """Make calls of ``method`` (with first argument ``key``, if given) raise ``error`` (a LinkError by
        default): after ``skip`` matching calls went through, ``times`` times (None: from then on, always)."""
        exc = error if error is not None else LinkError(f"scripted failure of {method}")
        self._failures.append(_Failure(method, key, exc, skip, times))

    def keep(self, name: str, value: float) -> None:
        """Standalone: acknowledge every later write of ``name`` but keep ``value`` (a read-back shows it)."""
        self._kept[name] = value

    def calls_of(self, method: str) -> list[Call]:
        return [c for c in self.calls if c.method == method]

    def airborne(self, altitude_m: float, north_m: float = 0.0, east_m: float = 0.0, mode: str = "POSCTL") -> None:
        """Standalone: armed and hovering at ``altitude_m`` above the origin."""
        self._kinematics = Kinematics((north_m, east_m, -altitude_m), (0.0, 0.0, 0.0))
        self._attitude = AttitudeState((0.0, 0.0, 0.0))
        self._set_status(armed=True, in_air=True, landed_state="IN_AIR", flight_mode=mode)
        self._publish_motion()

    def on_ground(self) -> None:
        """Standalone: landed and disarmed (PX4's land detector)."""
        self._set_status(armed=False, in_air=False, landed_state="ON_GROUND")

    def set_mode(self, mode: str) -> None:
        """Standalone or wrapped: PX4 reports ``mode`` (a MAVSDK FlightMode name) from now on."""
        self._set_status(flight_mode=mode)

    def outputs(self, pwm_us: tuple[float, ...]) -> None:
        """Standalone: the actuator outputs (PWM, PX4's ACTUATOR_OUTPUT_STATUS) republished from now on."""
        self._outputs = ActuatorOutputs(len(pwm_us), tuple(pwm_us))
        self.hub.actuators.publish(self._outputs)

    def _set_status(self, **change: Any) -> None:
        self._status = dataclasses.replace(self._status, **change)
        self.hub.status.publish(self._status)

    def _publish_motion(self) -> None:
        if self._kinematics is not None:
            self.hub.kinematics.publish(self._kinematics)
        if self._attitude is not None:
            self.hub.attitude.publish(self._attitude)

    async def _pump(self) -> None:
        """Standalone telemetry: the scripted state at the requested rate (nothing while :attr:`silent`)."""
        while True:
            await asyncio.sleep(1.0 / self._rate_hz)
            if self.silent:
                continue
            self._publish_motion()
            if self._outputs is not None:
                self.hub.actuators.publish(self._outputs)
            self.hub.status.publish(self._status)

    def _later(self, delay_s: float, action: Callable[[], None]) -> None:
        self._timers.append(asyncio.get_running_loop().call_later(delay_s, action))

    # -- connecting ------------------------------------------------------------------------------------------

    async def connect(self, hub: TelemetryHub) -> ScriptedLink:
        self.hub = hub
        if self._inner_connector is not None:
            self._inner = await self._exit.enter_async_context(self._inner_connector(hub))
            self.identity = self._inner.identity
        else:
            self._publish_motion()
            hub.status.publish(self._status)
        return self

    async def close(self) -> None:
        for timer in self._timers:
            timer.cancel()
        self._timers.clear()
        await self._exit.aclose()
        self._inner = None

    # -- the Link protocol ----------------------------------------------------------------------------------

    def _enter(self, method: str, *args: Any) -> None:
        """Record the call; raise its scripted failure, if one is due."""
        for f in self._failures:
            if not f.matches(method, args):
                continue
            if f.skip > 0:
                f.skip -= 1
                continue
            if f.times is not None:
                if f.times <= 0:
                    continue
                f.times -= 1
            self.calls.append(Call(self._clock(), method, args, repr(f.error)))
            log.info("scripted failure: %s%r -> %r", method, args, f.error)
            raise f.error
        self.calls.append(Call(self._clock(), method, args))

    def stream_coroutines(self) -> list[Coroutine[Any, Any, None]]:
        return self._inner.stream_coroutines() if self._inner is not None else [self._pump()]

    async def request_rates(self, rate_hz: float, esc_rate_hz: float) -> None:
        self._enter("request_rates", rate_hz, esc_rate_hz)
        if self._inner is not None:
            await self._inner.request_rates(rate_hz, esc_rate_hz)
        else:
            self._rate_hz = rate_hz

    async def watch_contact(self) -> None:
        self._enter("watch_contact")
        if self._inner is not None:
            await self._inner.watch_contact()

    def pace_evidence(self, frames: Callable[[], int]) -> None:
        if self._inner is not None:
            self._inner.pace_evidence(frames)

    async def get_param(self, name: str) -> float:
        self._enter("get_param", name)
        if self._inner is not None:
            return await self._inner.get_param(name)
        if name not in self.params:
            raise LinkError(f"parameter {name}: no such parameter")
        return self.params[name]

    async def set_param(self, name: str, value: float) -> None:
        self._enter("set_param", name, value)
        if self._inner is not None:
            await self._inner.set_param(name, value)
        else:
            self.params[name] = self._kept.get(name, value)

    async def land(self) -> None:
        self._enter("land")
        if self._inner is not None:
            await self._inner.land()
            return
        self.set_mode("LAND")
        if self.disarm_after_land_s is not None:
            self._later(self.disarm_after_land_s, self.on_ground)

    async def hold(self) -> None:
        self._enter("hold")
        if self._inner is not None:
            await self._inner.hold()
        else:
            self.set_mode("HOLD")

    async def start_offboard(self) -> None:
        self._enter("start_offboard")
        if self._inner is not None:
            await self._inner.start_offboard()
        elif self.offboard_switches_mode:
            self.set_mode("OFFBOARD")

    async def send_setpoint(self, sp: AttitudeSetpoint) -> None:
        self._enter("send_setpoint", sp)
        if self._inner is not None:
            await self._inner.send_setpoint(sp)
        self.setpoints.append((self._clock(), sp))


class _Connection:
    def __init__(self, link: ScriptedLink, hub: TelemetryHub) -> None:
        self._link = link
        self._hub = hub

    async def __aenter__(self) -> Link:
        return await self._link.connect(self._hub)

    async def __aexit__(self, *exc: object) -> None:
        await self._link.close()


def scripted_connector(link: ScriptedLink) -> Connector:
    """A :data:`~companion.service.link.Connector` for ``CompanionService(connect=...)`` that yields ``link``."""

    def connect(hub: TelemetryHub) -> AbstractAsyncContextManager[Link]:
        return _Connection(link, hub)

    return connect
