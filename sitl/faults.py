"""Faults a test can inject into the mock autopilot while it runs.

Why a plain mutable object: tests flip these switches from their own thread
("cut the link now", "GPS gone") and the autopilot reads them every cycle.
Randomness (packet loss) comes from a seeded generator so that a failing test
can be replayed.
"""

from __future__ import annotations

import random
import threading
from dataclasses import dataclass, field


@dataclass
class FaultInjection:
    """Switches read by the autopilot loop; all default to "no fault"."""

    packet_loss_in: float = 0.0  # probability that a received datagram is dropped
    packet_loss_out: float = 0.0  # probability that a sent datagram is dropped
    latency_in_s: float = 0.0  # extra delay for received datagrams (wall-clock seconds)
    latency_out_s: float = 0.0  # extra delay for sent datagrams (wall-clock seconds)
    link_cut: bool = False  # drop everything in both directions
    gps_lost: bool = False  # no fix: GPS_RAW_INT fix_type 0, global position invalid
    battery_remaining_override: float | None = None  # force the battery level (0..1)
    seed: int = 0
    _rng: random.Random = field(default_factory=random.Random, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def __post_init__(self) -> None:
        self._rng.seed(self.seed)

    def drop_in(self) -> bool:
        if self.link_cut:
            return True
        with self._lock:
            return self.packet_loss_in > 0.0 and self._rng.random() < self.packet_loss_in

    def drop_out(self) -> bool:
        if self.link_cut:
            return True
        with self._lock:
            return self.packet_loss_out > 0.0 and self._rng.random() < self.packet_loss_out
