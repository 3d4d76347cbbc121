"""One mavlink instance of the mock autopilot: a link and the services PX4 runs on it.

Why: PX4 starts one ``Mavlink`` object per port (``src/modules/mavlink/mavlink_main.cpp``), and each
keeps its own stream rates, mission transfer (``MavlinkMissionManager``) and telemetry status (whether a
ground station is heard).  The receiver (:mod:`sitl.mavlink_receiver`) writes the heartbeat times, the
stream scheduler (:mod:`sitl.stream_scheduler`) reads them and drains the queued texts.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable

from flightstack.mission_items import MissionItem
from sitl.mavlink_link import MavlinkLink
from sitl.mission_protocol import MissionProtocol
from sitl.telemetry import StreamSchedule

GCS_HEARTBEAT_TIMEOUT_S = 2.5  # msg/TelemetryStatus.msg HEARTBEAT_TIMEOUT_US = 2500000
STALE_TEXT_S = 5.0  # STATUSTEXT.hpp: "don't send stale messages" (hrt_elapsed_time(&timestamp) < 5_s)

# A STATUSTEXT waiting for a ground station: (boot s, wall s, severity, text, id).
PendingText = tuple[float, float, int, str, int]


class LinkEndpoint:
    """A link plus the per-link services PX4 runs on it (streams, mission transfer, GCS presence)."""

    def __init__(
        self,
        link: MavlinkLink,
        rates: dict[str, float],
        get_items: Callable[[int], list[MissionItem]],
        store_items: Callable[[int, list[MissionItem]], None],
        announce: Callable[[int, str], None],
    ) -> None:
        self.link = link
        self.streams = StreamSchedule(rates)
        self.mission = MissionProtocol(link.send, link.mav, get_items, store_items, announce)
        # PX4's STATUSTEXT stream sends only while the link hears a MAV_TYPE_GCS HEARTBEAT
        # (streams/STATUSTEXT.hpp: ``if (_mavlink->is_gcs_connected())``; mavlink_main.h: is_gcs_connected() is
        # telemetry_status.heartbeat_type_gcs, which MavlinkReceiver::CheckHeartbeats keeps true for
        # telemetry_status_s::HEARTBEAT_TIMEOUT_US = 2.5 s after the last one).  Texts published meanwhile stay
        # in the link's mavlink_log subscription and go out once a GCS beats, unless older than 5 s (stale).
        self.gcs_heartbeat_wall_s = -math.inf
        self.gcs_heartbeat_boot_s = -math.inf
        self.pending_texts: deque[PendingText] = deque(maxlen=8)  # mavlink_log's ORB queue

    def heard_gcs(self, wall_s: float, boot_s: float) -> None:
        """A MAV_TYPE_GCS HEARTBEAT arrived (MavlinkReceiver::CheckHeartbeats)."""
        self.gcs_heartbeat_wall_s = wall_s
        self.gcs_heartbeat_boot_s = boot_s

    def gcs_connected(self, boot_s: float) -> bool:
        """PX4's is_gcs_connected(): a GCS HEARTBEAT within HEARTBEAT_TIMEOUT_US (either clock, for speedups)."""
        return (time.monotonic() - self.gcs_heartbeat_wall_s <= GCS_HEARTBEAT_TIMEOUT_S
                or boot_s - self.gcs_heartbeat_boot_s <= GCS_HEARTBEAT_TIMEOUT_S)
