"""Mission upload, download, clear and start over MAVSDK's ``mission_raw``.

Why raw: our missions are :class:`flightstack.mission_items.MissionItem`
(MISSION_ITEM_INT as it is on the wire), shared with the route planner and
the mock autopilot, so nothing is lost converting to MAVSDK's higher-level
mission plugin.  Items are checked before upload (PX4 refuses the whole
mission for one bad item, and MAVSDK wants contiguous seqs with exactly one
current item), and progress is an async iterator.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass

from mavsdk.plugins.mission_raw import MissionItem as RawItem
from mavsdk.plugins.mission_raw import MissionRawError

from flightstack.errors import InvalidMission, MissionTransferError
from flightstack.mission_items import (
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_FRAME_GLOBAL_INT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_MISSION,
    MissionItem,
)
from flightstack.state import FlightMode

_GLOBAL_FRAMES = (MAV_FRAME_GLOBAL_INT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0, 3, 10, 11)


@dataclass(frozen=True)
class MissionProgress:
    """``current`` is the seq being flown (0-based), ``total`` the item count."""

    current: int
    total: int
    finished: bool


def check_mission(items: Sequence[MissionItem]) -> list[MissionItem]:
    """Refuse missions PX4 or MAVSDK would reject, with the item and the reason."""
    items = list(items)
    if not all(isinstance(i, MissionItem) for i in items):
        raise InvalidMission("mission items must be flightstack.mission_items.MissionItem")
    for index, item in enumerate(items):
        if item.seq != index:
            raise InvalidMission(f"item {index} has seq {item.seq}: seqs must be 0, 1, 2, ... in order")
        for name in ("param1", "param2", "param3", "z"):
            if not math.isfinite(getattr(item, name)):
                raise InvalidMission(f"item {index}: {name} is not finite ({getattr(item, name)})")
        if item.command == MAV_CMD_NAV_RETURN_TO_LAUNCH and item.frame != MAV_FRAME_MISSION:
            raise InvalidMission(f"item {index}: NAV_RETURN_TO_LAUNCH must use frame {MAV_FRAME_MISSION} "
                                 "(MAV_FRAME_MISSION); PX4 refuses the whole upload otherwise")
        in_range = -900_000_000 <= item.x <= 900_000_000 and -1_800_000_000 <= item.y <= 1_800_000_000
        if item.frame in _GLOBAL_FRAMES and (item.x, item.y) != (0, 0) and not in_range:
            raise InvalidMission(f"item {index}: latitude/longitude out of range ({item.x}, {item.y} in 1e-7 deg)")
    if items and sum(1 for i in items if i.current) != 1:
        raise InvalidMission("exactly one mission item must have current = 1 (normally seq 0)")
    return items


def to_mavsdk(item: MissionItem) -> RawItem:
    return RawItem(item.seq, item.frame, item.command, item.current, item.autocontinue, item.param1, item.param2,
                   item.param3, item.param4, item.x, item.y, item.z, item.mission_type)


def from_mavsdk(raw: RawItem) -> MissionItem:
    return MissionItem(int(raw.seq), int(raw.frame), int(raw.command), int(raw.current), int(raw.autocontinue),
                       float(raw.param1), float(raw.param2), float(raw.param3), float(raw.param4), int(raw.x),
                       int(raw.y), float(raw.z), int(raw.mission_type))


def _mission_error(what: str, exc: MissionRawError, texts: list[str]) -> MissionTransferError:
    return MissionTransferError(what, result=exc.result.name, status_texts=texts)


class Missions:
    """Mission capability of a :class:`flightstack.Vehicle` (``vehicle.missions``)."""

    def __init__(self, mission_raw, cache, set_mode) -> None:
        self._raw = mission_raw
        self._cache = cache
        self._set_mode = set_mode  # Vehicle's verified mode change, for start/pause

    async def upload(self, items: Sequence[MissionItem]) -> None:
        """Upload (replacing any mission on the vehicle)."""
        items = check_mission(items)
        since = _now()
        try:
            await self._raw.upload_mission([to_mavsdk(i) for i in items])
        except MissionRawError as exc:
            raise _mission_error(f"mission upload of {len(items)} items failed", exc, self._cache.status_texts(since)) from exc

    async def download(self) -> list[MissionItem]:
        since = _now()
        try:
            raw = await self._raw.download_mission()
        except MissionRawError as exc:
            if exc.result.name == "NO_MISSION_AVAILABLE":
                return []
            raise _mission_error("mission download failed", exc, self._cache.status_texts(since)) from exc
        return [from_mavsdk(r) for r in raw]

    async def clear(self) -> None:
        since = _now()
        try:
            await self._raw.clear_mission()
        except MissionRawError as exc:
            raise _mission_error("mission clear failed", exc, self._cache.status_texts(since)) from exc

    async def start(self) -> None:
        """Switch to AUTO.MISSION and prove it in telemetry (the vehicle must be armed)."""
        await self._set_mode("start mission", self._raw.start_mission, FlightMode.MISSION)

    async def pause(self) -> None:
        """Hold where the vehicle is; :meth:`start` resumes."""
        await self._set_mode("pause mission", self._raw.pause_mission, FlightMode.HOLD)

    async def progress(self) -> AsyncIterator[MissionProgress]:
        """Each change of the current item, until the last item has been reached.

        MAVSDK reports ``current == total`` once PX4's MISSION_CURRENT says the
        mission is complete (``mission_state`` COMPLETE; real PX4 ending on a
        LAND item: ``is_mission_finished`` stays False there), else the last
        item's seq with ``is_mission_finished`` True; either ends the stream.
        """
        last = None
        # aclosing: MAVSDK's subscription ends when we stop, not when the generator is collected
        async with contextlib.aclosing(self._raw.subscribe_mission_progress()) as updates:
            async for p in updates:
                current, total = int(p.current), int(p.total)
                finished = total > 0 and (current >= total or (
                    current == total - 1 and bool(await self._raw.is_mission_finished())))
                item = MissionProgress(current, total, finished)
                if item != last:
                    last = item
                    yield item
                if finished:
                    return


def _now() -> float:
    return time.monotonic()
