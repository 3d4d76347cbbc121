"""PX4 flight modes and their HEARTBEAT encoding.

Why its own module: the encoding (``custom_mode = main << 16 | sub << 24``,
``src/modules/commander/px4_custom_mode.h``) is used by the mock autopilot
to send HEARTBEAT/CURRENT_MODE, to decode DO_SET_MODE, and by tests that
check the wire; one table keeps them consistent.
"""

from __future__ import annotations

import enum


class MainMode(enum.IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class AutoSubMode(enum.IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9
    VTOL_TAKEOFF = 10


class Px4Mode(enum.Enum):
    """The modes the mock flies, with (main, sub) as PX4 encodes them."""

    MANUAL = (MainMode.MANUAL, 0)
    ALTCTL = (MainMode.ALTCTL, 0)
    POSCTL = (MainMode.POSCTL, 0)
    STABILIZED = (MainMode.STABILIZED, 0)
    ACRO = (MainMode.ACRO, 0)
    OFFBOARD = (MainMode.OFFBOARD, 0)
    TAKEOFF = (MainMode.AUTO, AutoSubMode.TAKEOFF)
    LOITER = (MainMode.AUTO, AutoSubMode.LOITER)
    MISSION = (MainMode.AUTO, AutoSubMode.MISSION)
    RTL = (MainMode.AUTO, AutoSubMode.RTL)
    LAND = (MainMode.AUTO, AutoSubMode.LAND)
    FOLLOW_TARGET = (MainMode.AUTO, AutoSubMode.FOLLOW_TARGET)
    PRECLAND = (MainMode.AUTO, AutoSubMode.PRECLAND)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (int(main) << 16) | (int(sub) << 24)

    @property
    def px4_name(self) -> str:
        """Name as PX4/QGC show it, e.g. ``AUTO.LOITER``."""
        main, sub = self.value
        if main == MainMode.AUTO:
            return f"AUTO.{AutoSubMode(sub).name}"
        return MainMode(main).name

    @property
    def is_auto(self) -> bool:
        return self.value[0] == MainMode.AUTO

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> Px4Mode | None:
        """Decode DO_SET_MODE's param2/param3; ``None`` for a mode PX4 would not know."""
        main, sub = int(main), int(sub)
        if main == MainMode.AUTO and sub == 0:
            sub = AutoSubMode.LOITER  # PX4 treats bare AUTO as AUTO.LOITER
        for mode in cls:
            m, s = mode.value
            if int(m) == main and (int(s) == sub or (main != MainMode.AUTO)):
                return mode
        return None

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode | None:
        return cls.from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


# MAV_MODE_FLAG bits as PX4 fills base_mode (commander's mavlink heartbeat): pymavlink's.
from pymavlink.dialects.v20.common import (  # noqa: E402  (beside the function that uses them)
    MAV_MODE_FLAG_AUTO_ENABLED,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_GUIDED_ENABLED,
    MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_MODE_FLAG_STABILIZE_ENABLED,
)


def base_mode_for(mode: Px4Mode, armed: bool) -> int:
    """base_mode as PX4 sends it: AUTO.LOITER disarmed gives 29, as recorded on SIH."""
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode in (Px4Mode.MANUAL, Px4Mode.ACRO, Px4Mode.STABILIZED, Px4Mode.ALTCTL, Px4Mode.POSCTL):
        flags |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if mode in (Px4Mode.STABILIZED, Px4Mode.ALTCTL, Px4Mode.POSCTL) or mode.is_auto or mode == Px4Mode.OFFBOARD:
        flags |= MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode == Px4Mode.POSCTL or mode.is_auto or mode == Px4Mode.OFFBOARD:
        flags |= MAV_MODE_FLAG_GUIDED_ENABLED
    if mode.is_auto or mode == Px4Mode.OFFBOARD:
        flags |= MAV_MODE_FLAG_AUTO_ENABLED
    if armed:
        flags |= MAV_MODE_FLAG_SAFETY_ARMED
    return flags
