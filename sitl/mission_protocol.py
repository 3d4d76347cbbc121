"""The MAVLink mission micro-service, as PX4's ``mavlink_mission.cpp`` serves it.

Why a state machine per link: a transfer is a conversation with one partner
(upload: COUNT -> REQUEST_INT* -> ITEM_INT* -> ACK; download: REQUEST_LIST ->
COUNT -> REQUEST_INT* -> ITEM_INT* -> ACK).  PX4 requests items only with
MISSION_REQUEST_INT, answers a legacy MISSION_REQUEST with
MAV_MISSION_UNSUPPORTED, re-requests an out-of-order item, refuses the whole
upload if one item is infeasible (e.g. RTL in frame 6: "IGN MISSION_ITEM:
Invalid item"), and retries a request that got no answer.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import development as mavlink

from flightstack.mission_items import MissionItem
from sitl.navigator import mission_item_supported
from sitl.status import SEVERITY_CRITICAL, SEVERITY_WARNING

log = logging.getLogger(__name__)

MAX_ITEMS = 500
RETRY_INTERVAL_S = 0.25
MAX_RETRIES = 10


@dataclass
class _Upload:
    partner: tuple[int, int]
    mission_type: int
    count: int
    items: list[MissionItem] = field(default_factory=list)
    last_request_wall_s: float = 0.0
    retries: int = 0


class MissionProtocol:
    """Serves uploads/downloads on one link; stores missions via callbacks."""

    def __init__(
        self,
        send: Callable[[mavlink.MAVLink_message], None],
        mav: mavlink.MAVLink,
        get_items: Callable[[int], list[MissionItem]],
        store_items: Callable[[int, list[MissionItem]], None],
        announce: Callable[[int, str], None],
    ) -> None:
        self._send = send
        self._mav = mav
        self._get_items = get_items
        self._store_items = store_items
        self._announce = announce
        self._upload: _Upload | None = None

    def handle(self, msg: mavlink.MAVLink_message) -> bool:
        """Handle a mission message; True if it was one."""
        kind = msg.get_type()
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = getattr(msg, "mission_type", mavlink.MAV_MISSION_TYPE_MISSION)
        if kind == "MISSION_COUNT":
            self._start_upload(partner, int(msg.count), mission_type)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._receive_item(partner, msg)
        elif kind == "MISSION_REQUEST_LIST":
            items = self._get_items(mission_type)
            self._send(self._mav.mission_count_encode(partner[0], partner[1], len(items), mission_type))
        elif kind == "MISSION_REQUEST_INT":
            self._send_item(partner, int(msg.seq), mission_type)
        elif kind == "MISSION_REQUEST":
            self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
        elif kind == "MISSION_CLEAR_ALL":
            self._upload = None
            self._store_items(mission_type, [])
            self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, mission_type)
        elif kind == "MISSION_ACK":
            if self._upload is not None and msg.type == mavlink.MAV_MISSION_OPERATION_CANCELLED:
                log.info("mission upload cancelled by the partner")
                self._upload = None
        else:
            return False
        return True

    def poll(self) -> None:
        """Retry the pending item request if the partner went quiet (called every cycle)."""
        up = self._upload
        if up is None:
            return
        now = time.monotonic()
        if now - up.last_request_wall_s < RETRY_INTERVAL_S:
            return
        if up.retries >= MAX_RETRIES:
            log.warning("mission upload timed out at item %d of %d", len(up.items), up.count)
            self._announce(SEVERITY_WARNING, "Mission upload timed out")
            self._upload = None
            return
        up.retries += 1
        self._request(up)

    # --- upload ---------------------------------------------------------------------------
    def _start_upload(self, partner: tuple[int, int], count: int, mission_type: int) -> None:
        if count == 0:
            self._upload = None
            self._store_items(mission_type, [])
            self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, mission_type)
            return
        if count < 0 or count > MAX_ITEMS:
            self._ack(partner, mavlink.MAV_MISSION_NO_SPACE, mission_type)
            return
        self._upload = _Upload(partner, mission_type, count)
        self._request(self._upload)

    def _request(self, up: _Upload) -> None:
        up.last_request_wall_s = time.monotonic()
        seq = len(up.items)
        self._send(self._mav.mission_request_int_encode(up.partner[0], up.partner[1], seq, up.mission_type))

    def _receive_item(self, partner: tuple[int, int], msg: mavlink.MAVLink_message) -> None:
        up = self._upload
        if up is None or partner != up.partner:
            return  # not in a transfer with this partner: PX4 ignores it
        if int(msg.seq) != len(up.items):
            self._request(up)  # out of order or duplicate: ask again for the one we need
            return
        item = _to_item(msg)
        if item is None or not (up.mission_type != mavlink.MAV_MISSION_TYPE_MISSION or mission_item_supported(item)):
            log.warning("refusing mission upload: infeasible item %s", item or msg)
            self._announce(SEVERITY_CRITICAL, "IGN MISSION_ITEM: Invalid item")
            self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, up.mission_type)
            self._upload = None
            return
        up.items.append(item)
        up.retries = 0
        if len(up.items) < up.count:
            self._request(up)
            return
        currents = [i.current for i in up.items]
        items = up.items
        if sum(1 for c in currents if c) != 1:
            # Normalise: exactly one current item (the first), as PX4 stores it.
            items = [MissionItem(**{**i.__dict__, "current": 1 if k == 0 else 0}) for k, i in enumerate(items)]
        self._store_items(up.mission_type, items)
        self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, up.mission_type)
        self._upload = None

    # --- download --------------------------------------------------------------------------
    def _send_item(self, partner: tuple[int, int], seq: int, mission_type: int) -> None:
        items = self._get_items(mission_type)
        if not 0 <= seq < len(items):
            self._ack(partner, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return
        i = items[seq]
        self._send(
            self._mav.mission_item_int_encode(
                partner[0], partner[1], i.seq, i.frame, i.command, i.current, i.autocontinue,
                i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z, mission_type,
            )
        )

    def _ack(self, partner: tuple[int, int], result: int, mission_type: int) -> None:
        self._send(self._mav.mission_ack_encode(partner[0], partner[1], result, mission_type))


def _to_item(msg: mavlink.MAVLink_message) -> MissionItem | None:
    try:
        if msg.get_type() == "MISSION_ITEM":
            x, y = round(msg.x * 1e7), round(msg.y * 1e7)
        else:
            x, y = int(msg.x), int(msg.y)
        params = [float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4)]
        return MissionItem(
            int(msg.seq), int(msg.frame), int(msg.command), int(msg.current), int(msg.autocontinue),
            *params, x, y, float(msg.z), int(getattr(msg, "mission_type", mavlink.MAV_MISSION_TYPE_MISSION)),
        )
    except (TypeError, ValueError, OverflowError) as exc:
        log.warning("undecodable mission item %s: %s", msg, exc)
        return None
