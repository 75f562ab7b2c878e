"""PX4 flight modes as the fake flies them, and their HEARTBEAT ``custom_mode`` encoding.

PX4 packs ``custom_mode = main_mode << 16 | sub_mode << 24``; MAVSDK decodes the flight mode from it.
"""

from __future__ import annotations

from collections.abc import Mapping
from enum import Enum
from types import MappingProxyType

# PX4 main modes and AUTO sub modes (px4_custom_mode.h)
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6


class FlightMode(Enum):
    """Modes the fake implements; value = (main mode, sub mode)."""

    POSITION = (MAIN_POSCTL, 0)
    ALTITUDE = (MAIN_ALTCTL, 0)  # no RC: flown like Position (sticks centred)
    HOLD = (MAIN_AUTO, SUB_AUTO_LOITER)
    TAKEOFF = (MAIN_AUTO, SUB_AUTO_TAKEOFF)
    LAND = (MAIN_AUTO, SUB_AUTO_LAND)
    RTL = (MAIN_AUTO, SUB_AUTO_RTL)
    OFFBOARD = (MAIN_OFFBOARD, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> FlightMode | None:
        """The mode a DO_SET_MODE / SET_MODE request names, or None if the fake does not fly it."""
        if main == MAIN_AUTO:
            for m in cls:
                if m.value == (main, sub):
                    return m
            return None
        for m in cls:
            if m.value[0] == main and main != MAIN_AUTO:
                return m
        return None


# COM_OBL_RC_ACT -> what the fake does (no RC link: Manual falls through to Land, as PX4 does without RC)
OFFBOARD_LOSS_ACTIONS: Mapping[int, str] = MappingProxyType(
    {
        0: "position",
        1: "altitude",
        2: "land",
        3: "rtl",
        4: "land",
        5: "hold",
        6: "terminate",
        7: "disarm",
    }
)
