"""Synthetic drone camera: RGB, ground-truth metric depth and masks of ``sitl.world``.

Why ray casting with numpy: every shape in the world has a closed-form
intersection, so one frame is a handful of vectorised array operations per
primitive, restricted to the primitive's screen-space rectangle (its
bounding box projected with the shared ``perception.camera.CameraModel``).
That keeps a 640x480 frame well inside the closed loop's 30 fps budget on a
laptop CPU, and the depth map and masks come out exact, like a simulator's
depth and segmentation cameras.

Outputs follow the camera model's conventions: depth is the optical-frame z
in metres (``far_plane_m`` where a ray hits nothing), the image is 8-bit BGR
(OpenCV's order, so it feeds ``cv2`` and the detectors unchanged).

Imperfections are optional (``CameraNoise``): pixel noise, global brightness
(lighting), depth noise and depth dropouts (holes, as stereo/ToF cameras
have), dropped frames and latency (``SyntheticCamera.capture``).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

import numpy as np

from perception.camera import CameraModel
from perception.types import Detection
from sitl.world import (
    Box,
    Cylinder,
    Label,
    Material,
    SceneObject,
    Sphere,
    World,
)
from sitl.world import vip as make_vip

SKY_BGR = np.array([235, 206, 170], dtype=np.float32)  # pale blue, BGR
GRASS_RGB = (76, 128, 52)


@dataclass(frozen=True)
class CameraNoise:
    """Optional imperfections of the synthetic camera.

    brightness: multiplies the whole image (1.0 = nominal lighting).
    pixel_sigma: std-dev of additive Gaussian pixel noise, in 8-bit counts.
    depth_sigma_fraction: std-dev of multiplicative depth noise (0.02 = 2 %).
    depth_dropout_fraction: fraction of depth pixels reported as NaN (holes).
    frame_dropout_probability: chance that ``capture`` returns no frame.
    latency_s: ``capture`` returns the frame rendered this long ago.
    """

    brightness: float = 1.0
    pixel_sigma: float = 0.0
    depth_sigma_fraction: float = 0.0
    depth_dropout_fraction: float = 0.0
    frame_dropout_probability: float = 0.0
    latency_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("brightness", "pixel_sigma", "depth_sigma_fraction", "latency_s"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        for name in ("depth_dropout_fraction", "frame_dropout_probability"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value}")


@dataclass
class CameraFrame:
    """One rendered frame plus its ground truth.

    ``instances`` holds 1-based indices into ``objects`` (0 = ground/sky);
    ``rects`` gives, per instance id, the screen rectangle (u0, v0, u1, v1)
    that bounds where it can appear, so boxes are cheap to extract.
    """

    image_bgr: np.ndarray
    depth_m: np.ndarray
    labels: np.ndarray
    instances: np.ndarray
    camera: CameraModel
    drone_position_ned_m: np.ndarray
    drone_yaw_rad: float
    time_s: float
    objects: list[SceneObject]
    rects: dict[int, tuple[int, int, int, int]] = field(default_factory=dict)
    vip_instance: int = 0

    # --- perception.types.SimulatedFrame: the ground truth the synthetic backends read ---
    def ground_truth_obstacles(self) -> list[Detection]:
        from sitl.ground_truth import GroundTruthDetector

        return GroundTruthDetector().detect_frame(self)

    def ground_truth_vip(self) -> Detection | None:
        from sitl.ground_truth import GroundTruthDetector

        return GroundTruthDetector().vip(self)

    def ground_truth_walkable(self, vip: Detection | None) -> np.ndarray:
        from sitl.ground_truth import walkable_mask

        return walkable_mask(self, vip)

    def mask(self, *labels: Label) -> np.ndarray:
        """Boolean mask of the pixels whose semantic label is one of ``labels``."""
        return np.isin(self.labels, np.array([int(x) for x in labels], dtype=np.uint8))

    def instance_box(self, instance_id: int, min_pixels: int = 1) -> tuple[int, int, int, int] | None:
        """Tight pixel box (x1, y1, x2, y2), exclusive end, of an instance's visible pixels."""
        rect = self.rects.get(instance_id)
        if rect is None:
            return None
        u0, v0, u1, v1 = rect
        sub = self.instances[v0:v1, u0:u1] == instance_id
        if int(sub.sum()) < min_pixels:
            return None
        rows = np.flatnonzero(sub.any(axis=1))
        cols = np.flatnonzero(sub.any(axis=0))
        return (u0 + int(cols[0]), v0 + int(rows[0]), u0 + int(cols[-1]) + 1, v0 + int(rows[-1]) + 1)

    def instance_mask(self, instance_id: int) -> np.ndarray:
        return self.instances == instance_id


class _Palette:
    """Material -> small integer, so the frame stores one byte per pixel until shading."""

    def __init__(self) -> None:
        self.colours: list[tuple[int, int, int]] = [(0, 0, 0)]  # 0 = sky (coloured separately)
        self.index: dict[tuple[int, int, int], int] = {}

    def id(self, material: Material) -> int:
        key = material.rgb
        if key not in self.index:
            self.index[key] = len(self.colours)
            self.colours.append(key)
        return self.index[key]

    def bgr_table(self) -> np.ndarray:
        table = np.array([(b, g, r) for r, g, b in self.colours], dtype=np.float32)
        table[0] = SKY_BGR
        return table


class SyntheticCamera:
    """Renders ``world`` as the drone's camera sees it.

    ``far_plane_m`` is the depth reported where a ray hits nothing (sky),
    as simulators' depth cameras clamp to their far plane.
    """

    def __init__(
        self,
        world: World,
        camera: CameraModel | None = None,
        noise: CameraNoise = CameraNoise(),
        seed: int = 0,
        far_plane_m: float = 100.0,
        sun_direction_ned: tuple[float, float, float] = (-0.35, 0.45, -0.82),
        ambient: float = 0.55,
    ) -> None:
        self.world = world
        self.camera = camera or CameraModel()
        self.noise = noise
        self.far_plane_m = float(far_plane_m)
        sun = np.asarray(sun_direction_ned, dtype=float)
        self._to_sun = sun / np.linalg.norm(sun)  # unit vector from surface towards the sun
        self._ambient = float(ambient)
        self._rng = np.random.default_rng(seed)
        self._palette = _Palette()
        self._grass_id = self._palette.id(Material(GRASS_RGB))
        for strip in world.strips:
            self._palette.id(strip.material)
        self._strip_edges, self._strip_labels, self._strip_materials = self._strip_lookup()
        self._split_cache: dict[int, list] = {}
        self._table_key: tuple | None = None
        self._table = np.zeros((1, 3), dtype=np.uint8)
        self._rays_cache: dict[float, np.ndarray] = {}
        self._queue: collections.deque[CameraFrame] = collections.deque()

    # --- public API -------------------------------------------------------------------
    def render(
        self,
        drone_position_ned_m: np.ndarray | tuple[float, float, float],
        drone_yaw_rad: float,
        vip_position_ne_m: tuple[float, float] | None = None,
        vip_heading_rad: float = 0.0,
        time_s: float = 0.0,
    ) -> CameraFrame:
        """Render one frame.

        The VIP's pose comes as plain arguments (from a walker); the VIP model
        is rotationally symmetric, so ``vip_heading_rad`` is recorded, not
        drawn.  Raises ValueError on non-finite poses.
        """
        position = np.asarray(drone_position_ned_m, dtype=float).reshape(3)
        if not (np.all(np.isfinite(position)) and math.isfinite(drone_yaw_rad)):
            raise ValueError(f"drone pose must be finite, got {position}, yaw {drone_yaw_rad}")
        objects = list(self.world.objects)
        vip_instance = 0
        if vip_position_ne_m is not None:
            if not all(math.isfinite(x) for x in vip_position_ne_m) or not math.isfinite(vip_heading_rad):
                raise ValueError(f"VIP pose must be finite, got {vip_position_ne_m}, heading {vip_heading_rad}")
            objects.append(make_vip(float(vip_position_ne_m[0]), float(vip_position_ne_m[1])))
            vip_instance = len(objects)
        frame = self._cast(position, float(drone_yaw_rad), objects, float(time_s))
        frame.vip_instance = vip_instance
        self._apply_noise(frame)
        return frame

    def capture(
        self,
        time_s: float,
        drone_position_ned_m: np.ndarray | tuple[float, float, float],
        drone_yaw_rad: float,
        vip_position_ne_m: tuple[float, float] | None = None,
        vip_heading_rad: float = 0.0,
    ) -> CameraFrame | None:
        """Render at ``time_s`` and deliver with the configured latency and dropouts.

        Returns the newest frame at least ``latency_s`` old, or None when no
        frame is due yet or this one was dropped.
        """
        self._queue.append(self.render(drone_position_ned_m, drone_yaw_rad, vip_position_ne_m, vip_heading_rad, time_s))
        due: CameraFrame | None = None
        while self._queue and self._queue[0].time_s <= time_s - self.noise.latency_s + 1e-9:
            due = self._queue.popleft()
        if due is None or self._rng.random() < self.noise.frame_dropout_probability:
            return None
        return due

    # --- ray casting --------------------------------------------------------------------
    def _rays(self, yaw_rad: float) -> np.ndarray:
        key = round(yaw_rad, 6)
        rays = self._rays_cache.get(key)
        if rays is None:
            if len(self._rays_cache) > 128:
                self._rays_cache.clear()
            rays = np.ascontiguousarray(self.camera.pixel_rays_world(yaw_rad).transpose(2, 0, 1), dtype=np.float32)
            self._rays_cache[key] = rays
        return rays

    def _cast(self, position: np.ndarray, yaw_rad: float, objects: list[SceneObject], time_s: float) -> CameraFrame:
        cam = self.camera
        h, w = cam.height_px, cam.width_px
        rays = self._rays(yaw_rad)
        origin = cam.camera_position_ned(position, yaw_rad).astype(np.float32)
        rn, re, rd = rays[0], rays[1], rays[2]

        # Ground plane down = 0 (only rays going down can hit it).
        inv_rd = self._inverse_down(yaw_rad, rd)
        t_ground = inv_rd * np.float32(-origin[2])  # inf for rays at or above the horizon
        hit_ground = t_ground < self.far_plane_m
        depth = np.minimum(t_ground, np.float32(self.far_plane_m))
        east = origin[1] + t_ground * re
        slot = np.zeros((h, w), dtype=np.uint8)
        for edge in self._strip_edges:  # a few compares beat searchsorted here
            slot += east >= edge
        labels = np.where(hit_ground, self._strip_labels[slot], np.uint8(Label.SKY))
        material = np.where(hit_ground, self._strip_materials[slot], np.uint8(0))
        ground_level = _shade_level(self._ambient + (1 - self._ambient) * max(0.0, -float(self._to_sun[2])))
        shade = np.where(hit_ground, np.uint8(ground_level), np.uint8(_SHADE_LEVELS - 1))
        instances = np.zeros((h, w), dtype=np.int32)

        rects: dict[int, tuple[int, int, int, int]] = {}
        pieces = [(index, prim) for index, obj in enumerate(objects, start=1) for prim in self._split(obj)]
        screen = self._screen_rects([prim for _, prim in pieces], position, yaw_rad)
        by_object: dict[int, list] = collections.defaultdict(list)
        for (index, prim), rect in zip(pieces, screen):
            if rect is not None:
                by_object[index].append((prim, rect))
        for index, obj in enumerate(objects, start=1):
            union: list[int] | None = None
            for prim, rect in by_object.get(index, ()):
                u0, v0, u1, v1 = rect
                union = list(rect) if union is None else [min(union[0], u0), min(union[1], v0), max(union[2], u1), max(union[3], v1)]
                sub_rays = (rn[v0:v1, u0:u1], re[v0:v1, u0:u1], rd[v0:v1, u0:u1])
                d_sub = depth[v0:v1, u0:u1]
                t, cos_sun = self._intersect(prim, origin, sub_rays)
                closer = t < d_sub
                if not closer.any():
                    continue
                d_sub[closer] = t[closer]
                labels[v0:v1, u0:u1][closer] = obj.label
                material[v0:v1, u0:u1][closer] = self._palette.id(prim.material)
                lit = self._ambient + (1 - self._ambient) * np.maximum(cos_sun[closer], 0.0)
                shade[v0:v1, u0:u1][closer] = (lit * (_SHADE_LEVELS - 1) + 0.5).astype(np.uint8)
                instances[v0:v1, u0:u1][closer] = index
            if union is not None:
                rects[index] = (union[0], union[1], union[2], union[3])

        index = material.astype(np.uint16) * _SHADE_LEVELS + shade
        image = np.take(self._colour_table(), index, axis=0)
        return CameraFrame(
            image_bgr=image,
            depth_m=depth,
            labels=labels,
            instances=instances,
            camera=cam,
            drone_position_ned_m=position.copy(),
            drone_yaw_rad=yaw_rad,
            time_s=time_s,
            objects=objects,
            rects=rects,
        )

    def _inverse_down(self, yaw_rad: float, rd: np.ndarray) -> np.ndarray:
        """1 / (down component of each ray), inf at or above the horizon; cached per yaw."""
        key = ("inv", round(yaw_rad, 6))
        cached = self._rays_cache.get(key)
        if cached is None:
            with np.errstate(divide="ignore"):
                cached = np.where(rd > 1e-6, np.float32(1.0) / rd, np.float32(np.inf)).astype(np.float32)
            self._rays_cache[key] = cached
        return cached

    def _colour_table(self) -> np.ndarray:
        """(materials x shade levels, 3) uint8 BGR, with the brightness folded in."""
        key = (len(self._palette.colours), self.noise.brightness)
        if self._table_key != key:
            base = self._palette.bgr_table()  # (M, 3) float
            levels = np.arange(_SHADE_LEVELS, dtype=np.float32) / (_SHADE_LEVELS - 1)
            table = base[:, None, :] * levels[None, :, None] * np.float32(self.noise.brightness)
            table[0] = SKY_BGR * np.float32(self.noise.brightness)  # the sky is not shaded
            self._table = np.clip(table, 0, 255).astype(np.uint8).reshape(-1, 3)
            self._table_key = key
        return self._table

    def _strip_lookup(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sorted east edges and, per interval, label and material (grass outside strips).

        One ``searchsorted`` then labels every ground pixel, instead of a
        masked assignment per strip.
        """
        edges = sorted({e for s in self.world.strips for e in (s.east_min_m, s.east_max_m)})
        labels = [int(Label.GRASS)]
        materials = [self._grass_id]
        for lo, hi in zip(edges[:-1], edges[1:]):
            mid = 0.5 * (lo + hi)
            match = next((s for s in self.world.strips if s.east_min_m <= mid < s.east_max_m), None)
            labels.append(int(match.label) if match else int(Label.GRASS))
            materials.append(self._palette.id(match.material) if match else self._grass_id)
        labels.append(int(Label.GRASS))
        materials.append(self._grass_id)
        return np.array(edges, dtype=np.float32), np.array(labels, dtype=np.uint8), np.array(materials, dtype=np.uint8)

    def _split(self, obj: SceneObject) -> list:
        """The object's primitives with long boxes cut into short pieces.

        A kerb or a wall 100 m long projects onto most of the image; cut into
        3 m pieces each piece has a small screen rectangle, which is what
        makes the per-primitive ray test cheap.
        """
        key = id(obj)
        cached = self._split_cache.get(key)
        if cached is not None and cached[0] is obj:
            return cached[1]
        pieces: list = []
        for prim in obj.primitives:
            if isinstance(prim, Box) and prim.max_ned_m[0] - prim.min_ned_m[0] > 3.0:
                edges = np.arange(prim.min_ned_m[0], prim.max_ned_m[0], 3.0).tolist() + [prim.max_ned_m[0]]
                for a, b in zip(edges[:-1], edges[1:]):
                    pieces.append(Box((a, prim.min_ned_m[1], prim.min_ned_m[2]), (b, prim.max_ned_m[1], prim.max_ned_m[2]), prim.material))
            else:
                pieces.append(prim)
        if len(self._split_cache) > 4096:
            self._split_cache.clear()
        self._split_cache[key] = (obj, pieces)
        return pieces

    def _screen_rects(self, prims: list, position: np.ndarray, yaw_rad: float) -> list[tuple[int, int, int, int] | None]:
        """Per primitive, the pixel rectangle containing its projection (None if off-screen).

        All bounding-box corners are projected in one call: per-primitive
        projection calls cost more than the ray tests of small primitives.
        """
        if not prims:
            return []
        corners = np.empty((len(prims), 8, 3))
        for i, prim in enumerate(prims):
            lo, hi = SceneObject(Label.SKY, [prim]).bounds_ned_m()
            corners[i] = [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        uv, z = self.camera.project(corners.reshape(-1, 3), position, yaw_rad)
        uv = uv.reshape(-1, 8, 2)
        z = z.reshape(-1, 8)
        w, h = self.camera.width_px, self.camera.height_px
        out: list[tuple[int, int, int, int] | None] = []
        for i in range(len(prims)):
            if np.all(z[i] <= 1e-3):
                out.append(None)
                continue
            if np.any(z[i] <= 1e-3):
                u0, v0, u1, v1 = 0, 0, w, h  # straddles the camera plane: test everywhere
            else:
                u0 = int(max(0, math.floor(uv[i, :, 0].min())))
                v0 = int(max(0, math.floor(uv[i, :, 1].min())))
                u1 = int(min(w, math.ceil(uv[i, :, 0].max()) + 1))
                v1 = int(min(h, math.ceil(uv[i, :, 1].max()) + 1))
            out.append((u0, v0, u1, v1) if u0 < u1 and v0 < v1 else None)
        return out

    def _intersect(self, prim, origin: np.ndarray, rays: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Ray parameter t (= camera depth, inf on a miss) and cos(normal, sun) per ray."""
        if isinstance(prim, Box):
            return _intersect_box(prim, origin, rays, self._to_sun)
        if isinstance(prim, Cylinder):
            return _intersect_cylinder(prim, origin, rays, self._to_sun)
        if isinstance(prim, Sphere):
            return _intersect_sphere(prim, origin, rays, self._to_sun)
        raise TypeError(f"unknown primitive {type(prim).__name__}")

    def _apply_noise(self, frame: CameraFrame) -> None:
        noise = self.noise
        if noise.pixel_sigma > 0:
            noisy = frame.image_bgr.astype(np.float32) + self._rng.normal(0.0, noise.pixel_sigma, frame.image_bgr.shape).astype(np.float32)
            frame.image_bgr = np.clip(noisy, 0, 255).astype(np.uint8)
        if noise.depth_sigma_fraction > 0:
            frame.depth_m = frame.depth_m * (1.0 + self._rng.normal(0.0, noise.depth_sigma_fraction, frame.depth_m.shape)).astype(np.float32)
        if noise.depth_dropout_fraction > 0:
            holes = self._rng.random(frame.depth_m.shape) < noise.depth_dropout_fraction
            frame.depth_m = frame.depth_m.copy()
            frame.depth_m[holes] = np.nan


_EPS = 1e-4
_SHADE_LEVELS = 32


def _shade_level(lit: float) -> int:
    return int(round(min(max(lit, 0.0), 1.0) * (_SHADE_LEVELS - 1)))


def _intersect_box(box: Box, o: np.ndarray, rays, to_sun: np.ndarray):
    # Slab method.  A ray exactly parallel to a slab gives +-inf (or NaN when it
    # lies on the face); NaN fails every comparison below, i.e. counts as a miss.
    t_near = t_far = axis_near = None
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for axis in range(3):
            inv = np.float32(1.0) / rays[axis]
            t1 = (np.float32(box.min_ned_m[axis] - o[axis])) * inv
            t2 = (np.float32(box.max_ned_m[axis] - o[axis])) * inv
            lo = np.minimum(t1, t2)
            hi = np.maximum(t1, t2, out=t1)
            if t_near is None:
                t_near, t_far, axis_near = lo, hi, np.zeros(lo.shape, dtype=np.int8)
            else:
                axis_near[lo > t_near] = axis
                np.maximum(t_near, lo, out=t_near)
                np.minimum(t_far, hi, out=t_far)
        hit = (t_far >= t_near) & (t_near > _EPS)
    t = np.where(hit, t_near, np.float32(np.inf))
    # Face normal = -sign(ray component) along the entering axis.
    cos_sun = np.zeros(t.shape, dtype=np.float32)
    for axis in range(3):
        on = hit & (axis_near == axis)
        cos_sun[on] = -np.sign(rays[axis][on]) * to_sun[axis]
    return t, cos_sun


def _intersect_cylinder(cyl: Cylinder, o: np.ndarray, rays, to_sun: np.ndarray):
    rn, re, rd = rays
    dn, de = o[0] - cyl.north_m, o[1] - cyl.east_m
    a = rn * rn + re * re
    b = 2.0 * (dn * rn + de * re)
    c = dn * dn + de * de - cyl.radius_m**2
    disc = b * b - 4.0 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
        down_side = o[2] + t_side * rd
        side_ok = (disc >= 0) & (a > 1e-12) & (t_side > _EPS) & (down_side >= cyl.top_down_m) & (down_side <= cyl.bottom_down_m)
        t_cap = (cyl.top_down_m - o[2]) / rd
        pn = dn + t_cap * rn
        pe = de + t_cap * re
        cap_ok = (rd > 1e-9) & (t_cap > _EPS) & (pn * pn + pe * pe <= cyl.radius_m**2)
    t_s = np.where(side_ok, t_side, np.inf)
    t_c = np.where(cap_ok, t_cap, np.inf)
    use_cap = t_c < t_s
    t = np.minimum(t_s, t_c).astype(np.float32)
    nn = (dn + t_side * rn) / cyl.radius_m
    ne = (de + t_side * re) / cyl.radius_m
    cos_side = nn * to_sun[0] + ne * to_sun[1]
    cos_sun = np.where(use_cap, -to_sun[2], cos_side).astype(np.float32)
    return t, cos_sun


def _intersect_sphere(sph: Sphere, o: np.ndarray, rays, to_sun: np.ndarray):
    rn, re, rd = rays
    c = np.asarray(sph.centre_ned_m, dtype=np.float32)
    d0, d1, d2 = o[0] - c[0], o[1] - c[1], o[2] - c[2]
    a = rn * rn + re * re + rd * rd
    b = 2.0 * (d0 * rn + d1 * re + d2 * rd)
    cc = d0 * d0 + d1 * d1 + d2 * d2 - sph.radius_m**2
    disc = b * b - 4.0 * a * cc
    with np.errstate(invalid="ignore"):
        t_hit = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
    ok = (disc >= 0) & (t_hit > _EPS)
    t = np.where(ok, t_hit, np.inf).astype(np.float32)
    r = sph.radius_m
    cos_sun = (((d0 + t_hit * rn) * to_sun[0] + (d1 + t_hit * re) * to_sun[1] + (d2 + t_hit * rd) * to_sun[2]) / r).astype(np.float32)
    return t, cos_sun
