"""One MAVLink-over-UDP link of the mock autopilot, as PX4's mavlink module opens them.

Why a class per link: PX4 SITL runs one mavlink instance per port (GCS link
18570+i -> 14550, onboard/API link 14580+i -> 14540+i), each with its own
stream rates, sequence numbers and partner address.  A link sends to its
configured remote port until it hears from someone, and then answers whoever
spoke last (that is how QGC or a second MAVSDK can attach).

Received bytes go through pymavlink's parser with robust parsing, so garbage
datagrams become counted "bad data" rather than exceptions.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import socket
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import development as mavlink

from sitl.faults import FaultInjection

log = logging.getLogger(__name__)


@dataclass
class LinkStats:
    received_packets: int = 0
    received_messages: int = 0
    bad_data: int = 0
    sent_messages: int = 0
    dropped_in: int = 0
    dropped_out: int = 0


#: a bundle's datagram stays below a 1,500-byte Ethernet MTU (IP and UDP headers included)
BUNDLE_MAX_BYTES = 1400


class _DatagramSink:
    """File-like object pymavlink writes packed messages into."""

    def __init__(self, link: MavlinkLink) -> None:
        self._link = link

    def write(self, data: bytes) -> None:
        self._link._send_bytes(bytes(data))


class MavlinkLink:
    """A UDP socket bound to ``local_port`` that speaks MAVLink 2 as system ``system_id``."""

    def __init__(
        self,
        name: str,
        local_port: int,
        remote_port: int,
        system_id: int,
        component_id: int = 1,
        host: str = "127.0.0.1",
        faults: FaultInjection | None = None,
    ) -> None:
        self.name = name
        self.local_port = local_port
        self.remote = (host, remote_port)
        self.faults = faults or FaultInjection()
        self.stats = LinkStats()
        # No SO_REUSEADDR: on Linux it would let a second mock bind the same UDP port and
        # silently steal half the traffic; a clear "port in use" error is what PX4 gives too.
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind(("0.0.0.0", local_port))
        except OSError as exc:
            self._sock.close()
            raise OSError(f"{name} link: cannot bind UDP port {local_port} ({exc.strerror}); is another autopilot running?") from exc
        self._sock.setblocking(False)
        self._sink = _DatagramSink(self)
        self.mav = mavlink.MAVLink(self._sink, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self._parser = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._parser.robust_parsing = True
        self._delayed_out: list[tuple[float, int, bytes, tuple[str, int]]] = []
        self._delayed_in: list[tuple[float, int, bytes, tuple[str, int]]] = []
        self._counter = itertools.count()
        self.last_partner_heartbeat_wall_s: float | None = None
        self._bundle: bytearray | None = None  # set: messages are gathered into one datagram (start_bundle)

    def fileno(self) -> int:
        return self._sock.fileno()

    def close(self) -> None:
        try:
            self._sock.close()
        except OSError:
            pass

    # --- sending ----------------------------------------------------------------------
    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Pack and send one message (pymavlink fills sequence, ids and CRC)."""
        try:
            self.mav.send(msg)
            self.stats.sent_messages += 1
        except (OSError, mavlink.MAVError, ValueError, TypeError) as exc:  # never kill the loop on a send
            log.debug("%s: send of %s failed: %s", self.name, msg.get_type(), exc)

    def _send_bytes(self, data: bytes) -> None:
        if self.faults.drop_out():
            self.stats.dropped_out += 1
            return
        delay = self.faults.latency_out_s
        if delay > 0.0:
            heapq.heappush(self._delayed_out, (time.monotonic() + delay, next(self._counter), data, self.remote))
            return
        if self._bundle is not None:
            if len(self._bundle) + len(data) > BUNDLE_MAX_BYTES:
                self.flush_bundle()
                self._bundle = bytearray()
            self._bundle += data
            return
        self._sendto(data, self.remote)

    def start_bundle(self) -> None:
        """Gather what is sent from now on into datagrams of up to BUNDLE_MAX_BYTES, until :meth:`flush_bundle`.

        Why: every ``sendto`` releases and re-takes the GIL, and a thread that waits to take it
        back behind a busy one (the walk's MPC, the synthetic camera) loses up to the interpreter's
        switch interval each time; the mock sends ~800 messages per simulated second.  MAVLink over
        UDP is parsed as a byte stream per datagram (MAVSDK, pymavlink and QGroundControl read
        several messages from one), so the bundle changes the framing only, not what arrives.
        """
        if self._bundle is None:
            self._bundle = bytearray()

    def flush_bundle(self) -> None:
        """Send what was gathered (one datagram) and stop gathering."""
        bundle, self._bundle = self._bundle, None
        if bundle:
            self._sendto(bytes(bundle), self.remote)

    def _sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            self._sock.sendto(data, addr)
        except OSError:
            pass  # nobody listening (ECONNREFUSED on loopback) is normal for UDP

    def flush_delayed(self) -> None:
        now = time.monotonic()
        while self._delayed_out and self._delayed_out[0][0] <= now:
            _, _, data, addr = heapq.heappop(self._delayed_out)
            self._sendto(data, addr)

    # --- receiving ----------------------------------------------------------------------
    def receive(self, max_datagrams: int = 256) -> list[mavlink.MAVLink_message]:
        """Read what has arrived (non-blocking) and return the decoded messages."""
        now = time.monotonic()
        datagrams: list[tuple[bytes, tuple[str, int]]] = []
        for _ in range(max_datagrams):
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            self.stats.received_packets += 1
            if self.faults.drop_in():
                self.stats.dropped_in += 1
                continue
            if self.faults.latency_in_s > 0.0:
                heapq.heappush(self._delayed_in, (now + self.faults.latency_in_s, next(self._counter), data, addr))
                continue
            datagrams.append((data, addr))
        while self._delayed_in and self._delayed_in[0][0] <= now:
            _, _, data, addr = heapq.heappop(self._delayed_in)
            datagrams.append((data, addr))
        messages: list[mavlink.MAVLink_message] = []
        for data, addr in datagrams:
            try:
                decoded = self._parser.parse_buffer(data) or []
            except Exception as exc:  # pymavlink can raise on pathological input; count it
                self.stats.bad_data += 1
                log.debug("%s: undecodable datagram from %s: %s", self.name, addr, exc)
                continue
            good = [m for m in decoded if m.get_type() != "BAD_DATA"]
            self.stats.bad_data += len(decoded) - len(good)
            if good:
                # Answer whoever talks to us, like PX4 does on a UDP link.
                self.remote = addr
            self.stats.received_messages += len(good)
            messages.extend(good)
        return messages
