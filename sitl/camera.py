"""Synthetic drone camera: RGB, ground-truth metric depth and masks of ``sitl.world``.

Why ray casting with numpy: every shape in the world has a closed-form
intersection, so one frame is a handful of vectorised array operations per
primitive, restricted to the primitive's screen-space rectangle (its
bounding box projected with the shared ``perception.camera.CameraModel``).
That keeps a 640x480 frame well inside the closed loop's 30 fps budget on a
laptop CPU, and the depth map and masks come out exact, like a simulator's
depth and segmentation cameras.  What does not change between frames is
kept: the camera-frame pixel rays (per camera model), each object's pieces
and their corners, the ground's slot tables and box faces' shade levels;
and a box across the camera plane is ray-tested only where its front part
projects (``SyntheticCamera._clipped_rect``), not over the whole image.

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
import sys
import threading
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
        self._shading = _Shading(self._to_sun, self._ambient)
        self._rng = np.random.default_rng(seed)
        self._palette = _Palette()
        self._grass_id = self._palette.id(Material(GRASS_RGB))
        for strip in world.strips:
            self._palette.id(strip.material)
        self._strip_edges, self._strip_labels, self._strip_materials = self._strip_lookup()
        ground_level = _shade_level(self._ambient + (1 - self._ambient) * max(0.0, -float(self._to_sun[2])))
        # Per ground slot (the strip intervals, then one more slot for the sky): label and colour code
        # (material * _SHADE_LEVELS + shade level), so the ground is two table look-ups per pixel.
        self._slot_labels = np.append(self._strip_labels, np.uint8(Label.SKY))
        self._slot_codes = np.append(self._strip_materials.astype(np.uint16) * _SHADE_LEVELS + ground_level,
                                     np.uint16(_SHADE_LEVELS - 1))  # the sky: material 0, full level
        self._split_cache: dict[int, tuple] = {}
        self._table_key: tuple | None = None
        self._table = np.zeros((1, 3), dtype=np.uint8)
        self._down: tuple[np.ndarray, np.ndarray] | None = None  # (down component, its clamped inverse)
        self._rays_cache: collections.OrderedDict[float, np.ndarray] = collections.OrderedDict()
        self._rays_lock = threading.Lock()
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
        """World ray directions (3, H, W) float32 for ``yaw_rad``: ``CameraModel.pixel_rays_world``, cheaper.

        ``pixel_rays_world`` is ``pixel_rays_camera() @ rotation_world_to_camera(yaw)``; building the
        camera-frame rays (meshgrid and stack, ~12 ms) is most of its cost and depends on neither the
        yaw nor the world, so it is built once per camera model (``_camera_rays``: a route scene has a
        ``SyntheticCamera`` per leg) and only the product is taken per yaw: the same float64 product,
        so the same rays bit for bit (``tests/sitl/test_camera_render.py`` checks it).

        The drone's yaw changes from frame to frame in a walk, so a table is seldom reused: the cache
        is small (a hovering drone or a test still hits it), and the table evicted from it is written
        over rather than allocated afresh (fresh memory costs page faults, ~0.5 ms a frame).  An
        evicted table still held by a render in another thread is left alone.
        """
        key = round(yaw_rad, 6)
        with self._rays_lock:
            rays = self._rays_cache.get(key)
            if rays is not None:
                self._rays_cache.move_to_end(key)
                return rays
            spare = None
            if len(self._rays_cache) >= _RAYS_CACHED:
                _, spare = self._rays_cache.popitem(last=False)
                if sys.getrefcount(spare) > 2:  # this name and the call's argument: anything more is a render
                    spare = None
            world = _camera_rays(self.camera) @ self.camera.rotation_world_to_camera(yaw_rad)
            rays = spare if spare is not None else np.empty(world.shape[2:] + world.shape[:2], dtype=np.float32)
            np.copyto(rays, world.transpose(2, 0, 1))  # float64 -> float32, rounded to nearest
            self._rays_cache[key] = rays
        return rays

    def _inverse_down(self, rd: np.ndarray) -> np.ndarray:
        """1 / (down component of each ray), inf at or above the horizon.

        The down component does not depend on the yaw (the yaw turns the rays about the down axis), so
        the inverse is kept per camera; it is rebuilt if ``rd`` ever differs (one cheap comparison).
        """
        if self._down is None or not np.array_equal(self._down[0], rd):
            with np.errstate(divide="ignore"):
                inv = np.where(rd > 1e-6, np.float32(1.0) / rd, np.float32(np.inf)).astype(np.float32)
            self._down = (rd.copy(), inv)
        return self._down[1]

    def _cast(self, position: np.ndarray, yaw_rad: float, objects: list[SceneObject], time_s: float) -> CameraFrame:
        cam = self.camera
        h, w = cam.height_px, cam.width_px
        rays = self._rays(yaw_rad)
        origin = cam.camera_position_ned(position, yaw_rad).astype(np.float32)
        rn, re, rd = rays[0], rays[1], rays[2]

        # Ground plane down = 0 (only rays going down can hit it).  Each ground pixel falls in a slot
        # (a strip interval, or the sky slot), whose label and colour code are looked up.  ``code``
        # is material * _SHADE_LEVELS + shade level: the colour table's row, one array for both.
        inv_rd = self._inverse_down(rd)
        t_ground = inv_rd * np.float32(-origin[2])  # inf for rays at or above the horizon
        hit_ground = t_ground < self.far_plane_m
        depth = np.minimum(t_ground, np.float32(self.far_plane_m))
        with np.errstate(invalid="ignore"):  # inf * 0 east of a sky ray: NaN, and that pixel is sky
            east = np.multiply(t_ground, re, out=t_ground)  # t_ground is not needed after this
            east += origin[1]
        slot = np.zeros((h, w), dtype=np.uint8)
        ge = np.empty((h, w), dtype=bool)
        for edge in self._strip_edges:  # a few compares beat searchsorted here
            np.greater_equal(east, edge, out=ge)
            slot += ge
        if not hit_ground.all():
            np.copyto(slot, np.uint8(len(self._slot_labels) - 1), where=~hit_ground)
        slot_index = slot.astype(np.intp)  # converted once for both look-ups
        labels = self._slot_labels.take(slot_index, mode="clip")
        code = self._slot_codes.take(slot_index, mode="clip")
        instances = np.zeros((h, w), dtype=np.int32)

        rects: dict[int, tuple[int, int, int, int]] = {}
        pieces = [(index, piece) for index, obj in enumerate(objects, start=1) for piece in self._split(obj)]
        screen = self._screen_rects(pieces, position, yaw_rad)
        by_object: dict[int, list] = collections.defaultdict(list)
        for (index, piece), rect in zip(pieces, screen):
            if rect is not None:
                by_object[index].append((piece, rect))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for index, obj in enumerate(objects, start=1):
                union: list[int] | None = None
                for piece, (rect, cast) in by_object.get(index, ()):
                    u0, v0, u1, v1 = rect
                    union = list(rect) if union is None else [min(union[0], u0), min(union[1], v0), max(union[2], u1), max(union[3], v1)]
                    if cast is None:
                        continue
                    u0, v0, u1, v1 = cast
                    window = (slice(v0, v1), slice(u0, u1))
                    t, levels, face = piece.intersect(origin, (rn[window], re[window], rd[window]), self._shading)
                    d_sub = depth[window]
                    closer = t < d_sub
                    if not closer.any():
                        continue
                    base = np.uint16(self._palette.id(piece.prim.material) * _SHADE_LEVELS)
                    if face is None:  # a shade level per pixel
                        colour = np.add(levels, base, dtype=np.uint16)
                    else:  # a shade level per face: face indexes ``levels``
                        colour = (levels + base).take(face)
                    np.copyto(d_sub, t, where=closer)
                    np.copyto(labels[window], np.uint8(obj.label), where=closer)
                    np.copyto(code[window], colour, where=closer)
                    np.copyto(instances[window], np.int32(index), where=closer)
                if union is not None:
                    rects[index] = (union[0], union[1], union[2], union[3])

        image = np.take(self._colour_table(), code, axis=0)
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

        Counting the edges at or west of a pixel gives its interval, so every
        ground pixel is labelled by a table look-up, not a masked assignment per strip.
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

    def _split(self, obj: SceneObject) -> list[_Piece]:
        """The object's primitives, long boxes cut into short pieces, each with its bounding-box corners.

        A kerb or a wall 100 m long projects onto most of the image; cut into
        3 m pieces each piece has a small screen rectangle, which is what
        makes the per-primitive ray test cheap.  Kept per object (the street's
        objects live for the whole walk), with their corners, so a frame only
        projects them.
        """
        key = id(obj)
        cached = self._split_cache.get(key)
        if cached is not None and cached[0] is obj:
            return cached[1]
        pieces: list[_Piece] = []
        for prim in obj.primitives:
            if isinstance(prim, Box) and prim.max_ned_m[0] - prim.min_ned_m[0] > 3.0:
                edges = np.arange(prim.min_ned_m[0], prim.max_ned_m[0], 3.0).tolist() + [prim.max_ned_m[0]]
                for a, b in zip(edges[:-1], edges[1:]):
                    pieces.append(_Piece(Box((a, prim.min_ned_m[1], prim.min_ned_m[2]), (b, prim.max_ned_m[1], prim.max_ned_m[2]), prim.material)))
            else:
                pieces.append(_Piece(prim))
        if len(self._split_cache) > 4096:
            self._split_cache.clear()
        self._split_cache[key] = (obj, pieces)
        return pieces

    def _screen_rects(self, pieces: list[tuple[int, _Piece]], position: np.ndarray, yaw_rad: float) -> list:
        """Per piece, None (off-screen) or (rect, cast): the pixel rectangle containing its projection,
        as the frame reports it, and the one to ray-test (None: nothing of it can be on screen).

        All bounding-box corners are projected in one call: per-primitive
        projection calls cost more than the ray tests of small primitives.
        A box that straddles the camera plane (part of it behind the camera)
        has no projected rectangle; the frame reports the whole image for it,
        as it always has, but only the rectangle of the part in front of the
        camera is ray-tested (``_clipped_rect``): a kerb piece under the drone
        would otherwise cost a full-frame ray test.
        """
        if not pieces:
            return []
        corners = np.concatenate([piece.corners for _, piece in pieces])
        uv, z = self.camera.project(corners, position, yaw_rad)
        uv = uv.reshape(-1, 8, 2)
        z = z.reshape(-1, 8)
        w, h = self.camera.width_px, self.camera.height_px
        behind = z <= 1e-3
        all_behind = behind.all(axis=1)
        straddles = behind.any(axis=1) & ~all_behind
        with np.errstate(invalid="ignore"):  # NaN pixels of corners behind the camera: those rows are not used
            u0 = np.maximum(0.0, np.floor(uv[:, :, 0].min(axis=1)))
            v0 = np.maximum(0.0, np.floor(uv[:, :, 1].min(axis=1)))
            u1 = np.minimum(float(w), np.ceil(uv[:, :, 0].max(axis=1)) + 1)
            v1 = np.minimum(float(h), np.ceil(uv[:, :, 1].max(axis=1)) + 1)
            visible = (u0 < u1) & (v0 < v1) & ~behind.any(axis=1)
        out: list = [None] * len(pieces)
        for i in np.flatnonzero(visible).tolist():
            rect = (int(u0[i]), int(v0[i]), int(u1[i]), int(v1[i]))
            out[i] = (rect, rect)
        for i in np.flatnonzero(straddles).tolist():
            out[i] = ((0, 0, w, h), self._clipped_rect(pieces[i][1].corners, position, yaw_rad))
        return out

    def _clipped_rect(self, corners: np.ndarray, position: np.ndarray, yaw_rad: float) -> tuple[int, int, int, int] | None:
        """Pixel rectangle containing the projection of the part of a box (8 corners) in front of the camera.

        That part is the box cut by the plane ``z = _CLIP_Z_M``: its vertices
        are the corners in front and the points where the box's edges cross
        the plane, and its projection lies in their projections' bounding
        rectangle (a convex body's projection is its vertices' hull).  The
        caster's hits are at depth > ``_EPS``, far in front of that plane, so
        nothing that can be drawn is cut off.

        The caster casts from the float32 rounding of the camera's position
        (up to ~1e-4 m off within 1.5 km of the origin), which turns a hit at
        distance d by up to ~700 * 1e-4 / d pixels from where this projection
        puts it: the rectangle gets ``_CLIP_MARGIN_PX`` more on each side than
        the plain one, and a camera within ``_CLIP_NEAR_M`` of the box (where
        that could exceed the margin) tests the whole image, as before.
        """
        w, h = self.camera.width_px, self.camera.height_px
        cam = self.camera
        centre = cam.camera_position_ned(position, yaw_rad)
        lo, hi = corners[0], corners[-1]
        gap = np.maximum(np.maximum(lo - centre, centre - hi), 0.0)
        if float(np.dot(gap, gap)) < _CLIP_NEAR_M**2:
            return (0, 0, w, h)
        p = (corners - centre) @ cam.rotation_world_to_camera(yaw_rad).T
        z = p[:, 2]
        front = z >= _CLIP_Z_M
        points = [p[front]]
        a, b = p[_BOX_EDGES[:, 0]], p[_BOX_EDGES[:, 1]]
        za, zb = a[:, 2], b[:, 2]
        cross = (za < _CLIP_Z_M) != (zb < _CLIP_Z_M)
        if cross.any():
            a, b, za, zb = a[cross], b[cross], za[cross], zb[cross]
            points.append(a + ((_CLIP_Z_M - za) / (zb - za))[:, None] * (b - a))
        pts = np.concatenate(points)
        if len(pts) == 0:
            return None
        zs = np.maximum(pts[:, 2], _CLIP_Z_M)  # the crossing points are on the plane, up to rounding
        u = cam.fx * pts[:, 0] / zs + cam.cx
        v = cam.fy * pts[:, 1] / zs + cam.cy
        m = _CLIP_MARGIN_PX
        u0 = int(max(0.0, math.floor(float(u.min())) - m))
        v0 = int(max(0.0, math.floor(float(v.min())) - m))
        u1 = int(min(float(w), math.ceil(float(u.max())) + 1 + m))
        v1 = int(min(float(h), math.ceil(float(v.max())) + 1 + m))
        return (u0, v0, u1, v1) if u0 < u1 and v0 < v1 else None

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
#: yaws whose ray tables are kept (3.7 MB each at 640x480)
_RAYS_CACHED = 2
#: a box straddling the camera plane is cut at this depth (far inside _EPS, the nearest hit) ...
_CLIP_Z_M = 1e-6
#: ... its clipped rectangle gets this many pixels more on each side ...
_CLIP_MARGIN_PX = 2
#: ... and a camera closer than this to the box ray-tests the whole image
_CLIP_NEAR_M = 0.05
#: the 12 edges of a box, as pairs of indices of its corners (ordered x-major, then y, then z)
_BOX_EDGES = np.array([(i, i | bit) for i in range(8) for bit in (1, 2, 4) if not i & bit])


_CAMERA_RAYS: dict[CameraModel, np.ndarray] = {}


def _camera_rays(camera: CameraModel) -> np.ndarray:
    """``camera.pixel_rays_camera()`` (float64, (H, W, 3)), built once per camera model and shared (read-only)."""
    rays = _CAMERA_RAYS.get(camera)
    if rays is None:
        rays = camera.pixel_rays_camera()
        rays.flags.writeable = False
        if len(_CAMERA_RAYS) >= 8:
            _CAMERA_RAYS.clear()
        _CAMERA_RAYS[camera] = rays
    return rays


def _shade_level(lit: float) -> int:
    return int(round(min(max(lit, 0.0), 1.0) * (_SHADE_LEVELS - 1)))


def _shade_levels(cos_sun: np.ndarray, ambient: float) -> np.ndarray:
    """Shade level (uint8) per float32 cos(normal, sun): ambient plus diffuse, quantised.

    Element-wise float32, so a face's level computed once equals the level of each of its pixels.
    Pixels that miss may hold NaN or inf (cast to an arbitrary level: never drawn).
    """
    lit = ambient + (1 - ambient) * np.maximum(cos_sun, 0.0)
    return (lit * (_SHADE_LEVELS - 1) + 0.5).astype(np.uint8)


class _Shading:
    """A camera's sun (``to_sun``, unit NED vector towards it) and ambient light, with box faces' shade levels.

    A box face's normal is an axis, so its level depends only on which way
    it faces: ``box_levels(signs)`` is kept per combination (27 at most).
    """

    def __init__(self, to_sun: np.ndarray, ambient: float) -> None:
        self.to_sun = to_sun
        self.ambient = ambient
        self._box: dict[tuple[int, int, int], np.ndarray] = {}

    def box_levels(self, signs: tuple[int, int, int]) -> np.ndarray:
        """Shade level (uint8) of the face a ray enters by, per axis, for rays going ``signs`` along each axis.

        The face's normal is -sign along the axis: cos(normal, sun) = -sign * to_sun[axis], rounded to
        float32 as the per-pixel shading rounds it.
        """
        levels = self._box.get(signs)
        if levels is None:
            cos_sun = np.array([-s * self.to_sun[axis] for axis, s in enumerate(signs)], dtype=np.float32)
            levels = self._box[signs] = _shade_levels(cos_sun, self.ambient)
        return levels


class _Piece:
    """A primitive as the caster tests it: its bounding-box corners (for the screen rectangle) and its ray test.

    ``intersect(origin, rays, shading)`` gives, per ray of the window,
    t (the camera depth, inf on a miss) and the shade: ``(levels, None)`` with
    a level per pixel, or ``(levels, face)`` with a level per face and each
    pixel's face index.  Callers run it under ``np.errstate`` that ignores
    divide, invalid and overflow (rays parallel to a face, misses).
    """

    __slots__ = ("corners", "intersect", "prim")

    def __init__(self, prim) -> None:
        if isinstance(prim, Box):
            test = _intersect_box
        elif isinstance(prim, Cylinder):
            test = _intersect_cylinder
        elif isinstance(prim, Sphere):
            test = _intersect_sphere
        else:
            raise TypeError(f"unknown primitive {type(prim).__name__}")
        self.prim = prim
        self.intersect = lambda origin, rays, shading: test(prim, origin, rays, shading)
        lo, hi = SceneObject(Label.SKY, [prim]).bounds_ned_m()
        self.corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], dtype=float)


def _intersect_box(box: Box, o: np.ndarray, rays, shading: _Shading):
    """Slab method, shaded per face.

    A ray exactly parallel to a slab gives +-inf (or NaN when it lies on the
    face); NaN fails every comparison below, i.e. counts as a miss.  The face
    a ray enters by is the first axis whose slab entry is the latest; on a hit
    (entry > _EPS > 0) that slab's entry and exit are both ahead, so the ray's
    sign along that axis is the sign of (face - origin): each axis has one
    visible face, one normal and one shade level for the whole box.
    """
    t_near = t_far = None
    face = None
    signs = [0, 0, 0]  # per axis, the way a ray entering the box there goes (0: it cannot enter there)
    for axis in range(3):
        near_gap = np.float32(box.min_ned_m[axis] - o[axis])
        far_gap = np.float32(box.max_ned_m[axis] - o[axis])
        if near_gap > 0 and far_gap > 0:
            signs[axis] = 1
        elif near_gap < 0 and far_gap < 0:
            signs[axis] = -1
        inv = np.float32(1.0) / rays[axis]
        t1 = near_gap * inv
        t2 = far_gap * inv
        lo = np.minimum(t1, t2)
        hi = np.maximum(t1, t2, out=t1)
        if t_near is None:
            t_near, t_far = lo, hi
        else:
            later = lo > t_near
            if face is None:
                face = later.view(np.uint8)  # 0: the first axis, 1: this one
            else:
                np.copyto(face, np.uint8(axis), where=later)
            np.maximum(t_near, lo, out=t_near)
            np.minimum(t_far, hi, out=t_far)
    hit = t_far >= t_near
    hit &= t_near > _EPS
    t = np.where(hit, t_near, np.float32(np.inf))
    return t, shading.box_levels((signs[0], signs[1], signs[2])), face


def _intersect_cylinder(cyl: Cylinder, o: np.ndarray, rays, shading: _Shading):
    """Side (a quadratic in the horizontal plane) and top cap; the cap only when the camera is above it."""
    rn, re, rd = rays
    to_sun = shading.to_sun
    dn, de = o[0] - cyl.north_m, o[1] - cyl.east_m
    a = rn * rn + re * re
    b = 2.0 * (dn * rn + de * re)
    c = dn * dn + de * de - cyl.radius_m**2
    disc = b * b - 4.0 * a * c
    t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
    down_side = o[2] + t_side * rd
    side_ok = (disc >= 0) & (a > 1e-12) & (t_side > _EPS) & (down_side >= cyl.top_down_m) & (down_side <= cyl.bottom_down_m)
    t_s = np.where(side_ok, t_side, np.inf)
    nn = (dn + t_side * rn) / cyl.radius_m
    ne = (de + t_side * re) / cyl.radius_m
    cos_side = nn * to_sun[0] + ne * to_sun[1]
    if cyl.top_down_m - o[2] > 0:  # camera above the cap's plane: rays going down can reach it
        t_cap = (cyl.top_down_m - o[2]) / rd
        pn = dn + t_cap * rn
        pe = de + t_cap * re
        cap_ok = (rd > 1e-9) & (t_cap > _EPS) & (pn * pn + pe * pe <= cyl.radius_m**2)
        t_c = np.where(cap_ok, t_cap, np.inf)
        use_cap = t_c < t_s
        t = np.minimum(t_s, t_c).astype(np.float32)
        cos_sun = np.where(use_cap, -to_sun[2], cos_side).astype(np.float32)
    else:  # t_cap <= 0 where rd > 0: no ray reaches the cap
        t = t_s.astype(np.float32)
        cos_sun = cos_side.astype(np.float32)
    return t, _shade_levels(cos_sun, shading.ambient), None


def _intersect_sphere(sph: Sphere, o: np.ndarray, rays, shading: _Shading):
    rn, re, rd = rays
    to_sun = shading.to_sun
    c = np.asarray(sph.centre_ned_m, dtype=np.float32)
    d0, d1, d2 = o[0] - c[0], o[1] - c[1], o[2] - c[2]
    a = rn * rn + re * re + rd * rd
    b = 2.0 * (d0 * rn + d1 * re + d2 * rd)
    cc = d0 * d0 + d1 * d1 + d2 * d2 - sph.radius_m**2
    disc = b * b - 4.0 * a * cc
    t_hit = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
    ok = (disc >= 0) & (t_hit > _EPS)
    t = np.where(ok, t_hit, np.inf).astype(np.float32)
    r = sph.radius_m
    cos_sun = (((d0 + t_hit * rn) * to_sun[0] + (d1 + t_hit * re) * to_sun[1] + (d2 + t_hit * rd) * to_sun[2]) / r).astype(np.float32)
    return t, _shade_levels(cos_sun, shading.ambient), None
