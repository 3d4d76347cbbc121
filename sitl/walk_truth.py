"""What only a simulation can measure of a guided walk: the truth, as :class:`mission.ports.GroundTruth`.

Why separate from the walk: the walk sees the VIP through FOLLOW_TARGET fixes
and the world through a camera; whether the VIP really touched a parked car,
how close they came to one, and whether they were really in the image are
measured here, against the simulated person, the simulated street and the
drone's true pose, 10 times a second of walk time.  ``walk.json`` takes
``vip_collisions``, ``min_clearance_m`` and ``vip_in_image_share`` from here.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mission.ports import Clock
from perception.camera import CameraModel
from perception.vip_model import VipModel
from sitl.simulated_vip import SimulatedVip
from sitl.synthetic_frames import DronePose, SyntheticFrames

__all__ = ["TruthSample", "WalkTruth"]


@dataclass(frozen=True)
class TruthSample:
    time_s: float
    vip_ne_m: tuple[float, float]
    drone_ned_m: tuple[float, float, float]
    clearance_m: float  # the VIP's body to the nearest obstacle footprint; <= 0 touching
    guiding: bool  # the walk was guiding the walking VIP (what the shares and collisions count over)
    vip_in_image: bool  # head and knees of the VIP inside the true camera image


class WalkTruth:
    """Samples the truth at ``rate_hz`` of walk time while :meth:`run` runs; :meth:`figures` sums it up."""

    def __init__(self, vip: SimulatedVip, frames: SyntheticFrames, drone_pose: DronePose, guiding: Callable[[], bool], *,
                 camera: CameraModel | None = None, vip_model: VipModel | None = None, rate_hz: float = 10.0) -> None:
        self.vip = vip
        self.frames = frames
        self.drone_pose = drone_pose
        self.guiding = guiding
        self.camera = camera or CameraModel()
        self.vip_model = vip_model or VipModel()
        self.period_s = 1.0 / rate_hz
        self.samples: list[TruthSample] = []
        self.contacts: list[dict] = []  # each collision as it began (see _contact)
        self._touching = False
        self._stop = asyncio.Event()

    def stop(self) -> None:
        self._stop.set()

    def sample(self, time_s: float) -> TruthSample | None:
        pose = self.drone_pose()
        if pose is None:
            return None
        position, yaw = pose
        vip = self.vip.state
        ne = vip.position_ned_m[:2]
        clearance = float(self.frames.scene.clearance_m(ne, time_s=time_s))  # walking pedestrians move with the clock
        points = np.array([[ne[0], ne[1], -self.vip_model.height_m], [ne[0], ne[1], -0.6]])
        uv, _depth = self.camera.project(points, np.asarray(position, float), float(yaw))
        in_image = bool(self.camera.in_image(uv).all())
        s = TruthSample(time_s, (float(ne[0]), float(ne[1])), tuple(float(v) for v in position), clearance,  # type: ignore[arg-type]
                        bool(self.guiding() and self.vip.walking and not self.vip.finished), in_image)
        self.samples.append(s)
        if s.guiding:  # one collision per contact, however long it lasts; told while the scene is the one touched
            if s.clearance_m <= 0.0 and not self._touching:
                self.contacts.append(self._contact(s))
            self._touching = s.clearance_m <= 0.0
        return s

    async def run(self, clock: Clock) -> None:
        while not self._stop.is_set():
            now = clock.now()
            self.sample(now)
            await clock.sleep_until(now + self.period_s)

    def figures(self) -> dict:
        guided = [s for s in self.samples if s.guiding]
        clear = np.array([s.clearance_m for s in guided], float)
        contacts = self.contacts
        finite = clear[np.isfinite(clear)]
        # in view from the moment the camera first has the VIP: the drone takes off beside the VIP and
        # looks down past them for the first second or two of guiding (the band is judged after settling too)
        first = next((i for i, s in enumerate(guided) if s.vip_in_image), None)
        viewed = guided[first:] if first is not None else []
        return {
            "vip_collisions": len(contacts),
            "collision_events": contacts,
            "min_clearance_m": round(float(finite.min()), 3) if finite.size else None,
            "vip_in_image_share": round(float(np.mean([s.vip_in_image for s in viewed])), 4) if viewed else 0.0,
            "vip_first_in_image_after_s": round(guided[first].time_s - guided[0].time_s, 2) if first is not None else None,
            "truth_samples": len(guided),
            "walked_truth_m": round(self.vip.walked_m, 1),
        }

    def _contact(self, s: TruthSample) -> dict:
        """One collision as a researcher asks of it: when, where, and what the VIP touched (match the cues by time)."""
        _gap, what = self.frames.scene.nearest_obstacle(s.vip_ne_m, time_s=s.time_s)  # clearance_m's own distances
        return {
            "time_s": round(s.time_s, 2),
            "vip_ne_m": [round(v, 2) for v in s.vip_ne_m],
            "obstacle": None if what is None else {"kind": what.kind, "name": what.name, "moving": what.moving,
                                                   "centre_ne_m": [round(v, 2) for v in what.centre_ne_m]},
        }

    def clearance_series(self) -> tuple[np.ndarray, np.ndarray]:
        guided = [s for s in self.samples if s.guiding]
        return np.array([s.time_s for s in guided]), np.array([s.clearance_m for s in guided])
