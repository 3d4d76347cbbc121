"""The UDP ports of a PX4 SITL instance, one definition for real PX4 SITL and the mock.

Why one module: the mock (``sitl.autopilot``) mirrors PX4's port layout
(``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink``) so that every client
connects to either the same way; ``sitl.px4_sitl`` runs real PX4 with it.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Px4Ports"]


@dataclass(frozen=True)
class Px4Ports:
    """UDP ports of PX4 SITL instance N (``px4-rc.mavlink``); system id N+1."""

    instance: int

    @property
    def system_id(self) -> int:
        return self.instance + 1

    @property
    def api_remote_port(self) -> int:
        """Where PX4's API/offboard link sends (MAVSDK listens here: ``udpin://0.0.0.0:PORT``)."""
        return 14540 + self.instance

    @property
    def api_local_port(self) -> int:
        """Where PX4's API/offboard link listens."""
        return 14580 + self.instance

    @property
    def gcs_remote_port(self) -> int:
        """Where the GCS link sends when no ground station has spoken yet (QGroundControl's port)."""
        return 14550

    @property
    def gcs_local_port(self) -> int:
        """Where PX4's GCS link listens (a ground station sends here; PX4 answers the sender)."""
        return 18570 + self.instance

    @property
    def api_url(self) -> str:
        """MAVSDK's URL for the API link."""
        return f"udpin://0.0.0.0:{self.api_remote_port}"
