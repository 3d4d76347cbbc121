"""What the mock autopilot is told and what it tells: :class:`SitlConfig` and :class:`AutopilotSnapshot`.

Why apart from :mod:`sitl.autopilot`: the CLI, the tests and the benches build a configuration and read
snapshots without caring how the autopilot is put together; both are re-exported by ``sitl.autopilot``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flightstack.px4_modes import Px4Mode
from sitl.px4_ports import Px4Ports
from sitl.vehicle_model import WindModel

PX4_DEFAULT_HOME = (47.397742, 8.545594, 488.0)


@dataclass
class SitlConfig:
    """How to run the mock; defaults match ``make px4_sitl sihsim_quadx`` instance 0."""

    instance: int = 0
    home: tuple[float, float, float] = PX4_DEFAULT_HOME  # latitude deg, longitude deg, AMSL m
    speedup: float = 1.0
    physics_rate_hz: float = 200.0
    host: str = "127.0.0.1"
    seed: int = 0
    estimator_noise_m: float = 0.15
    home_local_z_m: float = -0.3  # PX4 reports home a little above the EKF origin
    boot_time_s: float = 4.0  # "Ready for takeoff!" this long after start
    wind: WindModel = field(default_factory=WindModel)
    params: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (isinstance(self.instance, int) and 0 <= self.instance <= 255):
            raise ValueError(f"instance must be an integer in [0, 255], got {self.instance!r}")
        lat, lon, alt = self.home
        if not (math.isfinite(lat) and -90.0 < lat < 90.0):
            raise ValueError(f"home latitude must be within (-90, 90) degrees, got {lat}")
        if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
            raise ValueError(f"home longitude must be within [-180, 180] degrees, got {lon}")
        if not (math.isfinite(alt) and -500.0 <= alt <= 9000.0):
            raise ValueError(f"home altitude must be within [-500, 9000] m AMSL, got {alt}")
        if not (math.isfinite(self.speedup) and 0.1 <= self.speedup <= 1000.0):
            raise ValueError(f"speedup must be within [0.1, 1000], got {self.speedup}")
        if not (20.0 <= self.physics_rate_hz <= 1000.0):
            raise ValueError(f"physics_rate_hz must be within [20, 1000], got {self.physics_rate_hz}")

    @property
    def ports(self) -> Px4Ports:
        """PX4's port layout for this instance (the mock listens and sends where PX4 SITL would)."""
        return Px4Ports(self.instance)

    @property
    def system_id(self) -> int:
        return self.ports.system_id

    @property
    def gcs_local_port(self) -> int:
        return self.ports.gcs_local_port

    @property
    def gcs_remote_port(self) -> int:
        return self.ports.gcs_remote_port

    @property
    def api_local_port(self) -> int:
        return self.ports.api_local_port

    @property
    def api_remote_port(self) -> int:
        return self.ports.api_remote_port


@dataclass(frozen=True)
class AutopilotSnapshot:
    """A consistent copy of the mock's state, for tests and logs (truth, not estimate)."""

    time_s: float
    armed: bool
    mode: Px4Mode
    user_mode: Px4Mode
    landed_state: int
    failsafe: bool
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    yaw_rad: float
    battery_remaining: float
    offboard_setpoints_ignored: int
    bad_datagrams: int
