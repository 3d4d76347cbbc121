"""Depth of a flat ground from the drone's height and camera pitch: the no-model baseline.

Why: the pixel-to-metre conversions need a metric depth even where no depth
network runs.  For things standing on the ground near the VIP, the depth of
the ground under their feet is close to their own depth; above the horizon
there is no ground and the depth is ``far_m``.
"""

from __future__ import annotations

import numpy as np

from perception.camera import CameraModel


class GroundPlaneDepth:
    """Per-pixel depth of the plane ``down = 0`` seen from height ``height_m``."""

    name = "ground-plane"

    def __init__(self, camera: CameraModel, far_m: float = 100.0) -> None:
        self.camera = camera
        self.far_m = far_m
        # The ray's down component depends only on the pitch and the row (yaw-free).
        down = camera.pixel_rays_world(0.0)[..., 2].astype(np.float32)
        with np.errstate(divide="ignore"):
            self._inv_down = np.where(down > 1e-6, np.float32(1.0) / down, np.float32(np.inf)).astype(np.float32)

    def depth(self, height_m: float) -> np.ndarray:
        if not np.isfinite(height_m) or height_m <= 0:
            raise ValueError(f"height above ground must be positive, got {height_m}")
        return np.minimum(self._inv_down * np.float32(height_m), np.float32(self.far_m))
