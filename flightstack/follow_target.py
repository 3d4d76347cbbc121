"""FOLLOW_TARGET (MAVLink message 144) in: the fixes a phone or ground station sends
for PX4's Follow-Me (QGroundControl, MAVSDK's follow_me plugin).

Why its own endpoint and thread: the target arrives on a different MAVLink
link than the vehicle (e.g. ``udpin://0.0.0.0:14560``), at 1-10 Hz, and must
never stall the 50 Hz setpoint loop; a daemon thread reads the socket and
queues timestamped fixes, :meth:`FollowTargetReceiver.drain` hands them over.
Garbled datagrams are dropped by pymavlink's robust parser; fixes with
non-finite or out-of-range coordinates are counted and dropped here.
Senders re-send their last fix: MAVSDK's follow_me sends the last location
again every second unless a new one is set, stamped 0 like all its fixes, so
an app that sets one a second sends a stale copy before about every other
fresh fix.  Fused as new, each copy says the walker stood still for the
second (measured, PX4 walk at 1 Hz over MAVLink: distance RMS 1.32 m with
them, 0.65 m without; ``bench/follow_link_bench.py``), so copies are
dropped: by the sender's timestamp where it fills one in and it advances, else a copy
is held back ``resend_hold_s`` and dropped if a different fix follows, and
handed over late if not (a target standing perfectly still, as a simulator's
does).
The same thread answers the sender as the vehicle would (HEARTBEAT in
AUTO.FOLLOW_TARGET, mode commands, FLW_TGT_* parameters:
``flightstack.follow_me_peer``), without which MAVSDK's follow_me and
QGroundControl never send a fix.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass

from flightstack.follow_me_peer import FollowMePeer, FollowMePeerConfig

__all__ = ["FollowTargetReceiver", "TargetFix", "to_pymavlink_url"]

log = logging.getLogger("flightstack.follow_target")

# FOLLOW_TARGET.est_capabilities bits (MAVLink common.xml)
CAP_POS, CAP_VEL = 1, 2


@dataclass(frozen=True)
class TargetFix:
    received_monotonic_s: float
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    velocity_ned_m_s: tuple[float, float, float] | None  # None unless est_capabilities says so


def to_pymavlink_url(url: str) -> str:
    """``udpin://host:port`` (MAVSDK style) -> ``udpin:host:port`` (pymavlink style)."""
    for scheme in ("udpin", "udpout", "udp", "tcp", "tcpin"):
        prefix = scheme + "://"
        if url.startswith(prefix):
            rest = url[len(prefix):]
            host, sep, port = rest.rpartition(":")
            if not sep or not port.isdigit() or not host:
                raise ValueError(f"expected {scheme}://HOST:PORT, got {url!r}")
            return f"{scheme}:{host}:{port}"
    raise ValueError(f"unsupported target URL {url!r} (use udpin://0.0.0.0:PORT)")


class FollowTargetReceiver:
    """Listens for FOLLOW_TARGET on ``url`` in a background thread.

    ``peer``: how the endpoint presents itself to the sender (None: it stays silent,
    which only a hand-written sender such as a pymavlink script tolerates)."""

    drop_resends = True  # False: every copy is queued as a new fix (bench/follow_link_bench.py's baseline)

    def __init__(self, url: str, peer: FollowMePeerConfig | None = None, resend_hold_s: float = 0.6) -> None:
        from pymavlink import mavutil

        self.url = url
        ids = (peer.system_id, peer.component_id) if peer is not None else (255, 190)
        self._conn = mavutil.mavlink_connection(to_pymavlink_url(url), source_system=ids[0], source_component=ids[1])
        self._conn.mav.robust_parsing = True
        self.peer = FollowMePeer(self._conn, peer) if peer is not None else None
        self._fixes: deque[TargetFix] = deque(maxlen=1000)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.received_count = 0
        self.rejected_count = 0
        self.resent_count = 0  # copies of the previous fix dropped (see the module docstring)
        self.resend_hold_s = resend_hold_s
        self._last_content: tuple | None = None
        self._held: TargetFix | None = None  # an unstamped copy, until a different fix or resend_hold_s
        self._sender_has_clock = False
        self._thread = threading.Thread(target=self._run, name="follow-target-rx", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._conn.recv_match(blocking=True, timeout=0.1)
            except (OSError, ValueError):
                continue
            now = time.monotonic()
            if self.peer is not None:
                self.peer.tick(now)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if msg.get_type() != "FOLLOW_TARGET":
                if self.peer is not None:
                    try:
                        self.peer.handle(msg)
                    except Exception:  # whatever a message holds, the fixes must keep coming
                        self.peer.bad_messages += 1
                        log.debug("unanswerable %s from the target's sender", msg.get_type(), exc_info=True)
                continue
            lat, lon, alt = msg.lat / 1e7, msg.lon / 1e7, float(msg.alt)
            if not (math.isfinite(lat) and math.isfinite(lon) and -90 < lat < 90 and -180 <= lon <= 180
                    and (lat != 0.0 or lon != 0.0)):
                self.rejected_count += 1
                continue
            vel = None
            if msg.est_capabilities & CAP_VEL and all(math.isfinite(v) for v in msg.vel):
                vel = (float(msg.vel[0]), float(msg.vel[1]), float(msg.vel[2]))
            known_alt = alt if math.isfinite(alt) else None
            fix = TargetFix(now, lat, lon, math.nan if known_alt is None else alt, vel)
            with self._lock:  # (NaN is not equal to itself: an unknown altitude enters the comparison as None)
                self._accept(fix, (int(msg.timestamp), msg.lat, msg.lon, known_alt, vel))

    def _accept(self, fix: TargetFix, content: tuple) -> None:
        """Queue a fix unless it is a copy of the previous one (the module docstring); lock held.

        The sender's stamp counts as a clock only once it has been seen to advance (a
        sender may fill in a constant: then a standing target's fixes are all alike)."""
        stamp, last = content[0], self._last_content
        if stamp == 0:  # MAVSDK's, or another sender's that has no clock to give
            self._sender_has_clock = False
        elif last is not None and last[0] != 0 and stamp != last[0]:
            self._sender_has_clock = True
        same, self._last_content = content == last, content
        if not self.drop_resends:
            self._queue(fix)
        elif same and self._sender_has_clock:  # the sender's own clock says it is the same fix
            self.resent_count += 1
        elif same:  # unstamped: a copy, or a target standing perfectly still
            if self._held is not None:  # two in a row: it stands still
                self._queue(self._held)
            self._held = fix
        else:
            if self._held is not None:  # a different fix followed: the held one was a copy
                self.resent_count += 1
                self._held = None
            self._queue(fix)

    def _queue(self, fix: TargetFix) -> None:
        self._fixes.append(fix)
        self.received_count += 1

    def drain(self) -> list[TargetFix]:
        """All fixes received since the last call, oldest first."""
        with self._lock:
            if self._held is not None and time.monotonic() - self._held.received_monotonic_s >= self.resend_hold_s:
                self._queue(self._held)
                self._held = None
            out = list(self._fixes)
            self._fixes.clear()
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        try:
            self._conn.close()
        except OSError:
            pass
