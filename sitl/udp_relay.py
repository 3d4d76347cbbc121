"""A UDP relay between an autopilot's API link and its client that can cut the link, as a radio drops out.

Why: a real link loss on real PX4 SITL cannot be made by the autopilot (the
mock has a fault switch, PX4 has none), so the cut is made on the wire: the
relay owns the port the autopilot sends to, forwards to the client's port and
the client's replies back, and drops everything both ways while ``cut`` is set.
"""

from __future__ import annotations

import select
import socket
import threading
from typing import Self


class UdpRelay:
    """Relays ``127.0.0.1:listen_port`` <-> ``client_port``; replies go to ``autopilot_port``."""

    def __init__(self, listen_port: int, client_port: int, autopilot_port: int) -> None:
        self.autopilot_addr = ("127.0.0.1", autopilot_port)
        self.client_addr = ("127.0.0.1", client_port)
        self.from_autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.from_autopilot.bind(("127.0.0.1", listen_port))
        self.cut = False
        self.dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"udp-relay-{listen_port}", daemon=True)

    @property
    def client_url(self) -> str:
        """MAVSDK's URL for the relayed link."""
        return f"udpin://127.0.0.1:{self.client_addr[1]}"

    def start(self) -> Self:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.from_autopilot.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self) -> None:
        # One socket both ways: the client sees the relay's port as the autopilot's address and answers it.
        sock = self.from_autopilot
        while not self._stop.is_set():
            ready, _, _ = select.select([sock], [], [], 0.1)
            if not ready:
                continue
            try:
                data, addr = sock.recvfrom(65535)
            except OSError:
                continue
            if self.cut:
                self.dropped += 1
                continue
            target = self.client_addr if addr[1] != self.client_addr[1] else self.autopilot_addr
            try:
                sock.sendto(data, target)
            except OSError:
                pass
