"""The synthetic camera as the walk's :class:`mission.ports.FrameSource`: the street along the VIP's route.

Why: the walk asks a camera for a frame and runs the local planner on it; in
simulation the frame is rendered (``sitl.route_scene``) from where the VIP and
the drone really are (the truth: the simulated VIP's state and the drone's
pose from the mock, or from telemetry on real PX4 SITL).  The street is built
for the path the VIP walks now and rebuilt when the walk installs a new one,
with the same seeded obstacles and closures wherever the paths overlap the
same streets (closures are world points, obstacles are seeded per path).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np

from perception.camera import CameraModel
from sitl.camera import CameraFrame
from sitl.route_scene import RouteScene
from sitl.simulated_vip import SimulatedVip

__all__ = ["DronePose", "SyntheticFrames"]

#: the drone's true pose: (position NED metres, yaw rad) or None when not known yet
DronePose = Callable[[], "tuple[np.ndarray, float] | None"]


class SyntheticFrames:
    """Renders what the drone's camera sees; ``scene_factory(path_ne_m, version)`` builds the street of a path."""

    def __init__(self, vip: SimulatedVip, drone_pose: DronePose, scene_factory: Callable[[np.ndarray, int], RouteScene],
                 camera: CameraModel | None = None) -> None:
        self.vip = vip
        self.drone_pose = drone_pose
        self.scene_factory = scene_factory
        self.camera = camera or CameraModel()
        self._lock = threading.Lock()
        self._version = -1
        self._scene: RouteScene | None = None

    @property
    def scene(self) -> RouteScene:
        """The street of the VIP's current path (built on first use and after each new route)."""
        with self._lock:
            if self._scene is None or self._version != self.vip.path_version:
                self._version = self.vip.path_version
                self._scene = self.scene_factory(self.vip.path_ne_m, self._version)
            return self._scene

    def capture(self, time_s: float) -> CameraFrame | None:
        pose = self.drone_pose()
        if pose is None:
            return None
        position, yaw = pose
        state = self.vip.state
        return self.scene.render(state.along_m, state.position_ned_m[:2].copy(), np.asarray(position, float), float(yaw), time_s)

    def close(self) -> None:
        pass
