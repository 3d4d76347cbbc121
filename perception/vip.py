"""From the vest's box to the VIP's whole-body box, with the camera geometry.

Why: the vest covers the torso only, but Algorithm 3 puts its boxes at the
lower corners of the VIP's box, i.e. at the feet.  The vest's centre pixel
lies on a ray; the vest is at about chest height, so intersecting that ray
with the horizontal plane at ``vest_height_m`` gives where the VIP stands;
projecting their feet (ground) and the top of their head gives the body box.
Without a camera pose, the box is extended by body proportions instead.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from perception.camera import CameraModel
from perception.local_planner import pixel_rays_world
from perception.types import Detection
from perception.vip_model import VipModel


def vip_body_from_vest(vest: Detection, camera: CameraModel | None = None, drone_position_ned_m: np.ndarray | None = None,
                       drone_yaw_rad: float = 0.0, vest_height_m: float = 1.15, vip_height_m: float = VipModel().height_m,
                       body_radius_m: float = 0.2) -> Detection:
    """The VIP detection with its box grown from the vest to head-to-feet; mask kept (vest pixels)."""
    x1, y1, x2, y2 = vest.box
    if camera is not None and drone_position_ned_m is not None:
        u, v = 0.5 * (x1 + x2), 0.5 * (y1 + y2)
        ray = pixel_rays_world(camera, np.array([u]), np.array([v]), drone_yaw_rad)[0]
        origin = camera.camera_position_ned(np.asarray(drone_position_ned_m, dtype=float), drone_yaw_rad)
        if ray[2] > 1e-6 and origin[2] < -vest_height_m:
            t = (-vest_height_m - origin[2]) / ray[2]
            chest = origin + t * ray
            # The ray meets the vest's front, nearer the drone than the body's axis; the
            # front of the feet is nearer still, by about the body's radius.
            toward = origin[:2] - chest[:2]
            toward = toward / max(1e-6, float(np.hypot(*toward)))
            feet = np.array([chest[0] + body_radius_m * toward[0], chest[1] + body_radius_m * toward[1], 0.0])
            head = np.array([chest[0], chest[1], -vip_height_m])
            uv, z = camera.project(np.stack([feet, head]), np.asarray(drone_position_ned_m, dtype=float), drone_yaw_rad)
            if np.all(z > 0) and np.all(np.isfinite(uv)):
                top = float(min(y1, uv[1, 1]))
                bottom = float(max(y2, uv[0, 1]))
                return replace(vest, box=(x1, top, x2, bottom))
    h = y2 - y1
    return replace(vest, box=(x1, y1 - 0.45 * h, x2, y2 + 1.4 * h))
