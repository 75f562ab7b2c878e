"""A fake PX4 autopilot on MAVLink/UDP for tests and demos: the project's model flown by a PX4-like cascade.

Start it with :class:`FakeAutopilot` (an async context manager) or ``companion sim``; connect MAVSDK to
``FakeAutopilot.url``. See ``companion.sim.autopilot`` for the design.
"""

from companion.sim.autopilot import FakeAutopilot
from companion.sim.config import DEFAULT_STREAM_RATES_HZ, FakeConfig, NoiseConfig, ScheduledFault
from companion.sim.modes import FlightMode
from companion.sim.record import Event, read_record
from companion.sim.vehicle import GustConfig

__all__ = [
    "DEFAULT_STREAM_RATES_HZ",
    "Event",
    "FakeAutopilot",
    "FakeConfig",
    "FlightMode",
    "GustConfig",
    "NoiseConfig",
    "ScheduledFault",
    "read_record",
]
