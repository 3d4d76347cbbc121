"""Pinhole model of the drone's camera, shared by the geometry band, the
synthetic camera and the perception stack.

Why one module: the band of valid (h', d) (``controllers.geometry``), the
renderer (``sitl.camera``) and the pixel-to-metre conversions of the local
planner (``perception``) must all agree on where a 3-D point lands in the
image.  If each had its own projection they would drift apart silently.

Frames (named once, here):

* world: local NED, metres (north, east, down), the autopilot's frame.
* body: the drone's yaw-only frame (forward, right, down); roll and pitch of
  the airframe are ignored because the camera sits on a gimbal that holds the
  mount pitch (as on the paper's drone).
* camera: OpenCV optical frame, x right, y down, z forward (along the optical
  axis), metres.  Depth maps store z in this frame, like simulators' depth
  cameras do.

The mount pitch is the angle of the optical axis *below* the horizon, in
degrees: 0 looks at the horizon, 90 straight down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics and mount of an ideal pinhole camera (no distortion).

    ``hfov_deg`` is the horizontal field of view; the vertical one follows from
    the aspect ratio with square pixels, unless ``vfov_deg`` is given.
    ``offset_body_m`` is the optical centre in the body frame (forward, right,
    down) relative to the vehicle's reference point.
    """

    width_px: int = 640
    height_px: int = 480
    hfov_deg: float = 69.0
    vfov_deg: float | None = None
    pitch_down_deg: float = 30.0
    offset_body_m: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0:
            raise ValueError(f"image size must be positive, got {self.width_px}x{self.height_px}")
        if not 1.0 <= self.hfov_deg < 179.0:
            raise ValueError(f"hfov_deg must be in [1, 179), got {self.hfov_deg}")
        if self.vfov_deg is not None and not 1.0 <= self.vfov_deg < 179.0:
            raise ValueError(f"vfov_deg must be in [1, 179), got {self.vfov_deg}")
        if not -90.0 <= self.pitch_down_deg <= 90.0:
            raise ValueError(f"pitch_down_deg must be in [-90, 90], got {self.pitch_down_deg}")

    # --- intrinsics -----------------------------------------------------------------
    @property
    def fx(self) -> float:
        """Focal length along x, pixels."""
        return (self.width_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def fy(self) -> float:
        """Focal length along y, pixels (equal to fx unless vfov_deg is set)."""
        if self.vfov_deg is None:
            return self.fx
        return (self.height_px / 2.0) / math.tan(math.radians(self.vfov_deg) / 2.0)

    @property
    def cx(self) -> float:
        return self.width_px / 2.0

    @property
    def cy(self) -> float:
        return self.height_px / 2.0

    @property
    def vertical_fov_deg(self) -> float:
        """The vertical field of view actually in effect, degrees."""
        return math.degrees(2.0 * math.atan((self.height_px / 2.0) / self.fy))

    @property
    def intrinsic_matrix(self) -> np.ndarray:
        """The 3x3 matrix K (OpenCV convention)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width_px: int, height_px: int) -> CameraModel:
        """The same optics at another resolution (e.g. a detector's input size)."""
        return CameraModel(width_px, height_px, self.hfov_deg, self.vfov_deg, self.pitch_down_deg, self.offset_body_m)

    # --- extrinsics -----------------------------------------------------------------
    def rotation_world_to_camera(self, yaw_rad: float) -> np.ndarray:
        """R such that ``p_cam = R @ (p_world - camera_position)``.

        yaw_rad is the drone's heading (0 = north, positive clockwise seen from
        above, as in NED/PX4).
        """
        cy_, sy_ = math.cos(yaw_rad), math.sin(yaw_rad)
        # world NED -> body (forward, right, down): rotate by -yaw about down.
        r_world_to_body = np.array([[cy_, sy_, 0.0], [-sy_, cy_, 0.0], [0.0, 0.0, 1.0]])
        p = math.radians(self.pitch_down_deg)
        cp, sp = math.cos(p), math.sin(p)
        # body -> camera for a camera pitched down by p:
        # optical axis z_c = (cos p, 0, sin p) in body; x_c = right; y_c = z_c x x_c ... (down-ish)
        r_body_to_camera = np.array(
            [
                [0.0, 1.0, 0.0],  # x_c = body right
                [-sp, 0.0, cp],  # y_c = "image down"
                [cp, 0.0, sp],  # z_c = optical axis
            ]
        )
        return r_body_to_camera @ r_world_to_body

    def camera_position_ned(self, vehicle_position_ned_m: np.ndarray, yaw_rad: float) -> np.ndarray:
        """Optical centre in world NED for a vehicle at ``vehicle_position_ned_m``."""
        f, r, d = self.offset_body_m
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        return np.asarray(vehicle_position_ned_m, dtype=float) + np.array([f * c - r * s, f * s + r * c, d])

    # --- projection -----------------------------------------------------------------
    def world_to_camera(self, points_ned_m: np.ndarray, vehicle_position_ned_m: np.ndarray, yaw_rad: float) -> np.ndarray:
        """Points (N, 3) in world NED to the camera optical frame (N, 3)."""
        pts = np.atleast_2d(np.asarray(points_ned_m, dtype=float))
        origin = self.camera_position_ned(vehicle_position_ned_m, yaw_rad)
        return (pts - origin) @ self.rotation_world_to_camera(yaw_rad).T

    def project(
        self, points_ned_m: np.ndarray, vehicle_position_ned_m: np.ndarray, yaw_rad: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) and depth z (N,) of world points.

        Points behind the camera (z <= 0) get NaN pixel coordinates.
        """
        p_cam = self.world_to_camera(points_ned_m, vehicle_position_ned_m, yaw_rad)
        z = p_cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(z > 1e-9, self.fx * p_cam[:, 0] / z + self.cx, np.nan)
            v = np.where(z > 1e-9, self.fy * p_cam[:, 1] / z + self.cy, np.nan)
        return np.stack([u, v], axis=1), z

    def in_image(self, uv: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """Boolean mask of pixel coordinates inside the image (NaN -> False)."""
        uv = np.atleast_2d(uv)
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            return (
                (u >= margin_px)
                & (u <= self.width_px - margin_px)
                & (v >= margin_px)
                & (v <= self.height_px - margin_px)
            )

    def pixel_rays_camera(self) -> np.ndarray:
        """Unnormalised ray directions (H, W, 3) through each pixel centre, camera frame, z = 1."""
        u = (np.arange(self.width_px) + 0.5 - self.cx) / self.fx
        v = (np.arange(self.height_px) + 0.5 - self.cy) / self.fy
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu, vv, np.ones_like(uu)], axis=-1)

    def pixel_rays_world(self, yaw_rad: float) -> np.ndarray:
        """Ray directions (H, W, 3) in world NED with unit camera-z component.

        A point at depth z along the ray through pixel (u, v) is
        ``camera_position + z * rays[v, u]``; that is how a renderer turns a
        ray-hit distance into a depth map value.
        """
        r = self.rotation_world_to_camera(yaw_rad)
        return self.pixel_rays_camera() @ r  # (R^T applied to row vectors)

    def metres_per_pixel(self, depth_m: float | np.ndarray) -> float | np.ndarray:
        """Lateral size of one pixel at depth z (camera frame), metres."""
        return np.asarray(depth_m) / self.fx
