"""The paper's local planner: Algorithms 1-3 over one ``Observation``.

Read it beside the paper (section "Obstacle Avoidance"):

* Algorithm 1, ``obstacle_avoidance``: exclude the VIP's pixels
  (``exclude_vip_pixels``), compute H(i) per partition
  (``partition_mean_depth``), sort, reject partitions whose free width is
  below what the VIP needs, head to the first safe one, else re-route.
* Algorithm 2, ``free_space_widths``: x-extents of the objects within d'
  ahead, overlapping boxes merged, free widths within and across partitions.
* Algorithm 3, ``road_edge_check``: the two boxes at the lower left and right
  of the VIP's box, sized to about 0.5 m on the ground (the paper's 90x90 px
  at its altitude), the mean of the road mask (0/255) against a threshold.

One departure, stated: the paper's H(i) is a mean of MiDaS values, which are
inverse depth (larger = nearer), sorted in increasing order.  We work in
metric depth, so H(i) is a mean distance and we sort it in *decreasing*
order; the partition ranked first is the same one.

Pixel widths become metres with the depth and the shared camera model
(``width_m = width_px * z / fx``), so "the VIP needs 0.8 m" is a number in
metres.  Everything here is a pure function of its inputs except
``LocalPlanner``, which adds the hysteresis and approach rates across frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from perception.camera import CameraModel
from perception.smoothing import DecisionSmoother
from perception.tracking import ApproachRateEstimator
from perception.types import (
    SAME_OBSTACLE_M,
    Detection,
    Heading,
    Level,
    LocalDecision,
    Observation,
    ObstacleAssessment,
    PassingSide,
    RoadEdge,
    on_far_side,
    towards_side,
)
from perception.vip_model import VipModel


@dataclass(frozen=True)
class PlannerConfig:
    """Tunables of the local planner (units in the names).

    The VIP (h'', x, t_detect, t_react, w) is ``vip``, the one model the band
    reads too.  The danger zone is the paper's Eq. 2 distance plus its buffer,
    ``d' + d_buffer``, beyond the front of the body (:meth:`VipModel.view_ahead_m`): obstacles nearer than that
    to the VIP are *danger*, nearer than ``warning_factor`` times it *warning*;
    those at most that far ahead of the VIP (and not more than
    ``behind_tolerance_m`` behind) enter Algorithm 2.  Partitions narrower than
    the VIP's w are rejected.
    """

    n_partitions: int = 3  # Algorithm 1's left / centre / right; odd so the VIP's own partition is the centre
    vip: VipModel = field(default_factory=VipModel)  # the guided person (d', w): the one model the band reads too
    warning_factor: float = 4.0  # warn at 4 times the danger distance (13 m; 15 m in the walk): time to slow down before a stop
    # Algorithm 2's strip ahead, metres: None is the danger zone's reach (VipModel.view_ahead_m); the guided walk
    # passes VipModel.avoidance_distance_m() (that plus the step aside), so the way round comes in time
    avoid_within_m: float | None = None
    # how often the planner decides (the guided walk: 1 / perception_rate_hz, 0.5 s at 2 Hz): the paper's t_detect
    # assumes every frame is planned, so an obstacle may cross d' just after a decision and be said a period late;
    # danger then starts one period of walking further out.  0: every frame decides (the paper)
    decision_period_s: float = 0.0
    behind_tolerance_m: float = 0.5  # obstacles this far behind the VIP's feet still count (box and depth error)
    obstacle_min_height_m: float = 0.15  # lower boxes are ground texture or a kerb shadow, not an obstacle
    depth_clip_m: float = 15.0  # monocular depth beyond this is noise at 640x480; nothing that far decides a step
    depth_stride_px: int = 2  # Algorithm 1 on every 2nd pixel: a quarter of the work, same partition means
    road_edge_box_m: float = 0.5  # Algorithm 3's box beside the VIP's feet: one step sideways
    road_edge_threshold: float = 127.5  # mask mean at or below half of 255: the walkable surface ends in that box
    hysteresis_frames: int = 3  # a new heading must win 3 frames in a row (0.3 s at 10 Hz) so the cue does not flicker
    approach_rate_smoothing: float = 0.5  # exponential smoothing of an obstacle's approach rate (per frame)

    def __post_init__(self) -> None:
        if self.n_partitions < 1 or self.n_partitions % 2 == 0:
            raise ValueError(f"n_partitions must be a positive odd number, got {self.n_partitions}")
        for name in ("depth_clip_m", "road_edge_box_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        if not (math.isfinite(self.decision_period_s) and 0.0 <= self.decision_period_s <= 5.0):
            raise ValueError(f"decision_period_s must be within [0, 5], got {self.decision_period_s}")
        if self.hysteresis_frames < 1:
            raise ValueError("hysteresis_frames must be >= 1")
        if self.avoid_within_m is not None and not (math.isfinite(self.avoid_within_m) and self.avoid_within_m > 0):
            raise ValueError(f"avoid_within_m must be positive and finite (or None: the paper's d'), got {self.avoid_within_m}")

    @classmethod
    def for_guided_walk(cls, vip: VipModel, decision_rate_hz: float) -> PlannerConfig:
        """The guided walk's planner (``buddydrone guide --camera`` and ``simulate`` alike): the way round
        advised in time for the step aside (:meth:`VipModel.avoidance_distance_m`), deciding ``decision_rate_hz``."""
        return cls(vip=vip, avoid_within_m=vip.avoidance_distance_m(), decision_period_s=1.0 / decision_rate_hz)

    @property
    def _decision_walk_m(self) -> float:
        """How far the VIP walks between two decisions, metres (0 when every frame decides)."""
        return self.vip.walking_speed_m_s * self.decision_period_s

    @property
    def danger_distance_m(self) -> float:
        """d' + d_buffer (paper Eq. 2) at the VIP's nominal speed beyond the front of the body
        (:meth:`VipModel.view_ahead_m`), plus one decision period's walk, metres.

        Eq. 2's d' is walked before the VIP reacts, so it must end before the *front* of the body touches;
        obstacle distances are measured from the VIP's heels.  Said at d' from the heels, "Stop!" ended in
        contact in the crowd walk."""
        return self.vip.view_ahead_m() + self._decision_walk_m

    @property
    def avoid_distance_m(self) -> float:
        """Algorithm 2's strip ahead: ``avoid_within_m`` (or :meth:`VipModel.view_ahead_m`), plus one decision period's walk."""
        base = self.vip.view_ahead_m() if self.avoid_within_m is None else self.avoid_within_m
        return base + self._decision_walk_m

    @property
    def warning_distance_m(self) -> float:
        return self.warning_factor * self.danger_distance_m


# --- geometry helpers ---------------------------------------------------------------
def pixel_rays_world(camera: CameraModel, u: np.ndarray, v: np.ndarray, yaw_rad: float) -> np.ndarray:
    """World NED directions (N, 3), unit camera z, of rays through pixels (u, v)."""
    u = np.asarray(u, dtype=float).ravel()
    v = np.asarray(v, dtype=float).ravel()
    cam_dirs = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], axis=1)
    return cam_dirs @ camera.rotation_world_to_camera(yaw_rad)


def ground_point(camera: CameraModel, u: float, v: float, position_ned_m: np.ndarray, yaw_rad: float) -> tuple[np.ndarray, float] | None:
    """Where the ray through pixel (u, v) meets the ground (down = 0), and its depth; None above the horizon."""
    ray = pixel_rays_world(camera, np.array([u]), np.array([v]), yaw_rad)[0]
    origin = camera.camera_position_ned(position_ned_m, yaw_rad)
    if ray[2] <= 1e-6 or origin[2] >= 0:
        return None
    depth = -origin[2] / ray[2]
    return origin + depth * ray, float(depth)


def partition_bounds(width_px: int, n_partitions: int) -> list[tuple[float, float]]:
    """The n equally spaced vertical partitions P_j as (start_x, end_x)."""
    edges = np.linspace(0.0, float(width_px), n_partitions + 1)
    return [(float(a), float(b)) for a, b in zip(edges[:-1], edges[1:])]


def heading_name(partition: int, n_partitions: int) -> str:
    offset = partition - n_partitions // 2
    if offset == 0:
        return "straight"
    side = "left" if offset < 0 else "right"
    return side if abs(offset) == 1 else f"far {side}"


# --- Algorithm 1, lines 2-7 ---------------------------------------------------------
def exclude_vip_pixels(depth_m: np.ndarray, vip: Detection | None) -> np.ndarray:
    """Depth with the VIP's pixels set to NaN (the VIP is not an obstacle).

    Uses the VIP's mask when there is one, else the VIP's box.
    """
    out = np.array(depth_m, dtype=np.float32, copy=True)
    if vip is None:
        return out
    if vip.mask is not None and vip.mask.shape[1] == out.shape[1] and vip.mask.shape[0] >= out.shape[0]:
        out[vip.mask[: out.shape[0]]] = np.nan  # depth may be cropped to the rows ahead of the VIP
    else:
        x1, y1, x2, y2 = (int(round(c)) for c in vip.box)
        out[max(0, y1):max(0, y2), max(0, x1):max(0, x2)] = np.nan
    return out


def partition_mean_depth(depth_m: np.ndarray, bounds: list[tuple[float, float]], rows_until: int | None = None,
                         clip_m: float = 15.0, stride_px: int = 1) -> list[float]:
    """H(i): mean depth of each partition's pixels (paper Eq. 3), NaNs ignored.

    Depths beyond ``clip_m`` count as ``clip_m`` (open space); only rows above
    ``rows_until`` (the VIP's feet: the scene ahead of the VIP) are used.
    ``stride_px`` > 1 averages every n-th pixel (the mean barely changes, the
    cost falls by n^2).  A partition with no valid pixel gets NaN.
    """
    region = depth_m if rows_until is None else depth_m[: max(1, int(rows_until))]
    out = []
    for x0, x1 in bounds:
        part = np.minimum(region[::stride_px, int(round(x0)) : int(round(x1)) : stride_px], np.float32(clip_m))
        valid = np.isfinite(part)
        out.append(float(part[valid].mean()) if valid.any() else float("nan"))
    return out


# --- obstacle distances --------------------------------------------------------------
@dataclass
class VipReference:
    """Where the VIP stands: ground point (NED), its depth in the image, and pixel; and which way they face."""

    ground_ned_m: np.ndarray
    depth_m: float
    pixel: tuple[float, float]
    visible: bool
    measured_from: str = "the VIP's box"  # what the reference is: the box, their estimated position, the image's bottom centre
    heading_rad: float = 0.0  # the VIP's frame's forward (rad from north): their walking heading, else the drone's


def vip_reference(obs: Observation) -> VipReference:
    """The VIP's feet on the ground (from the bottom-centre of the VIP box).

    Without a VIP detection (a tree's canopy or a passer-by between drone and VIP, a missed vest), the walk's
    estimate of where they stand (:attr:`Observation.vip_estimate_ne_m`) stands in, flagged not visible;
    without that either, the point at the bottom centre of the image.  That point is 2-4 m ahead of the
    drone and so 3-5 m behind a VIP followed 7 m away: measured from it, a person 1 m in front of the
    occluded VIP was "4 m ahead", and the random walk's VIP walked into them.
    """
    cam = obs.camera
    visible = obs.vip is not None
    heading = obs.drone_yaw_rad if obs.vip_heading_rad is None else obs.vip_heading_rad
    if obs.vip is not None:
        u, v = 0.5 * (obs.vip.box[0] + obs.vip.box[2]), min(obs.vip.box[3], cam.height_px - 1.0)
        source = "the VIP's box"
    else:
        u, v, source = cam.cx, cam.height_px - 1.0, "the image's bottom centre"
        if obs.vip_estimate_ne_m is not None:
            feet = np.array([[obs.vip_estimate_ne_m[0], obs.vip_estimate_ne_m[1], 0.0]])
            uv, _z = cam.project(feet, obs.drone_position_ned_m, obs.drone_yaw_rad)
            if np.all(np.isfinite(uv)):
                u, v, source = float(uv[0, 0]), float(uv[0, 1]), "their estimated position"
    hit = ground_point(cam, u, v, obs.drone_position_ned_m, obs.drone_yaw_rad)
    if hit is None:  # camera at or above the horizon at that pixel: fall back to below the drone
        origin = cam.camera_position_ned(obs.drone_position_ned_m, obs.drone_yaw_rad)
        return VipReference(np.array([origin[0], origin[1], 0.0]), float("nan"), (u, v), visible, "the point below the drone", heading)
    point, depth = hit
    return VipReference(point, depth, (u, v), visible, source, heading)


@dataclass(frozen=True)
class ObstacleGeometry:
    """Where an obstacle's nearest part is, in the VIP's frame (their heading forward, their right right).

    ``distance_m``: horizontal, from the VIP's feet; ``ahead_m`` and ``lateral_m``: that offset along the
    heading and to its right; ``depth_m``: along the camera's ray; ``ground_ne_m``: its (north, east),
    None (and the rest infinite or NaN) when the box's foot is above the horizon.  ``lateral_extent_m``:
    (leftmost, rightmost) offset right of the VIP's line of the obstacle's face towards them (its parts
    within :data:`FACE_DEPTH_M` behind the nearest one), None where unknown: the way round a car wider than
    the lane is past its nearer edge, which the nearest part alone does not tell.
    """

    distance_m: float
    ahead_m: float
    lateral_m: float
    depth_m: float
    ground_ne_m: tuple[float, float] | None
    lateral_extent_m: tuple[float, float] | None = None

    @staticmethod
    def vip_frame(points_ne_m: np.ndarray, vip: VipReference) -> tuple[np.ndarray, np.ndarray]:
        """The one definition of the VIP's frame: (ahead, right) of each (north, east) point from the VIP's
        feet, their heading (:attr:`VipReference.heading_rad`) forward."""
        rel = np.atleast_2d(np.asarray(points_ne_m, dtype=float))[:, :2] - vip.ground_ned_m[:2]
        forward = np.array([math.cos(vip.heading_rad), math.sin(vip.heading_rad)])
        right = np.array([-math.sin(vip.heading_rad), math.cos(vip.heading_rad)])
        return rel @ forward, rel @ right

    @classmethod
    def of_points(cls, points_ne_m: np.ndarray, depth_m: np.ndarray, vip: VipReference) -> ObstacleGeometry:
        """The obstacle's nearest point to the VIP, with the lateral extent of its face (see the class)."""
        ahead, right = cls.vip_frame(points_ne_m, vip)
        i = int(np.argmin(np.hypot(ahead, right)))
        face = ahead <= ahead[i] + FACE_DEPTH_M
        point = np.atleast_2d(np.asarray(points_ne_m, dtype=float))[i]
        return cls(float(math.hypot(ahead[i], right[i])), float(ahead[i]), float(right[i]), float(np.atleast_1d(depth_m)[i]),
                   (float(point[0]), float(point[1])), (float(right[face].min()), float(right[face].max())))


#: How far behind an obstacle's nearest part (along the VIP's heading, metres) its face towards the VIP reaches:
#: a person's body, a car's rear and the back of its roof; not the wall or car a detector's box also holds.
FACE_DEPTH_M = 1.0

#: No ground position: the box's foot is above the horizon.
_NOWHERE = ObstacleGeometry(float("inf"), float("inf"), float("nan"), float("nan"), None)


def obstacle_geometry(obs: Observation, det: Detection, vip: VipReference, min_height_m: float,
                      max_points: int = 800) -> ObstacleGeometry:
    """Where an obstacle's nearest part is, relative to the VIP (:class:`ObstacleGeometry`).

    Back-projects the obstacle's pixels (its mask, else its box) with the
    metric depth (about ``max_points`` of them), keeps points higher than ``min_height_m`` above the ground
    (a box also holds ground pixels), and takes the one nearest the VIP in
    the horizontal plane.  No depth map -> the box's bottom edge on the
    ground plane (good for things standing on the ground).
    """
    cam = obs.camera
    x1, y1, x2, y2 = (int(round(c)) for c in det.box)
    x1, y1 = max(0, x1), max(0, y1)
    x2, y2 = min(cam.width_px, max(x2, x1 + 1)), min(cam.height_px, max(y2, y1 + 1))
    # About max_points samples per obstacle, whatever its size on screen.
    stride_px = max(1, int(math.ceil(math.sqrt((x2 - x1) * (y2 - y1) / max_points))))
    if obs.depth_m is not None:
        depth = obs.depth_m[y1:y2:stride_px, x1:x2:stride_px]
        vv, uu = np.meshgrid(np.arange(y1, y2, stride_px), np.arange(x1, x2, stride_px), indexing="ij")
        keep = np.isfinite(depth)
        if det.mask is not None and det.mask.shape == obs.depth_m.shape:
            keep &= det.mask[y1:y2:stride_px, x1:x2:stride_px]
        if keep.any():
            uu, vv, depth = uu[keep], vv[keep], depth[keep]
            origin = cam.camera_position_ned(obs.drone_position_ned_m, obs.drone_yaw_rad)
            points = origin + depth[:, None] * pixel_rays_world(cam, uu + 0.5, vv + 0.5, obs.drone_yaw_rad)
            raised = -points[:, 2] > min_height_m
            if raised.any():
                return ObstacleGeometry.of_points(points[raised], depth[raised], vip)
    # the box's bottom edge on the ground: its middle is the nearest part, its corners the extent
    hits = [ground_point(cam, u, float(y2), obs.drone_position_ned_m, obs.drone_yaw_rad) for u in (0.5 * (x1 + x2), x1, x2)]
    if hits[0] is None:
        return _NOWHERE
    foot, foot_depth_m = hits[0]
    g = ObstacleGeometry.of_points(foot, np.array([foot_depth_m]), vip)
    if hits[1] is None or hits[2] is None:
        return g
    _ahead, right = ObstacleGeometry.vip_frame(np.array([hits[1][0][:2], hits[2][0][:2]]), vip)
    return replace(g, lateral_extent_m=(float(right.min()), float(right.max())))


def assess_obstacles(obs: Observation, vip: VipReference, config: PlannerConfig) -> list[tuple[ObstacleAssessment, float]]:
    """Every obstacle with its distance, level (danger/warning/clear) and depth."""
    out = []
    lane_half_m = config.vip.required_width_m / 2.0
    for det in obs.obstacles:
        g = obstacle_geometry(obs, det, vip, config.obstacle_min_height_m)
        lateral = g.lateral_m if g.ground_ne_m is not None else None
        in_lane = lateral is not None and math.isfinite(lateral) and abs(lateral) <= lane_half_m and g.ahead_m >= 0.0
        if g.ahead_m < -config.behind_tolerance_m:
            level = Level.CLEAR  # behind the VIP
        elif g.distance_m <= config.danger_distance_m:
            level = Level.DANGER
        elif g.distance_m <= config.warning_distance_m:
            level = Level.WARNING
        else:
            level = Level.CLEAR
        out.append((ObstacleAssessment(det, g.distance_m, g.ahead_m, level, ground_ne_m=g.ground_ne_m, lateral_m=lateral,
                                       in_lane=in_lane, lateral_extent_m=g.lateral_extent_m if lateral is not None else None),
                    g.depth_m))
    return out


# --- Algorithm 2 ---------------------------------------------------------------------
@dataclass
class FreeSpace:
    """Algorithm 2's output: the free intervals C and, per partition, W_j.

    ``gaps_px`` are (x_start, x_end, depth_m) of the free x-intervals between
    merged obstacle boxes (depth: the one used to turn pixels into metres);
    ``widths_px[j]``/``widths_m[j]`` are the widest free span inside P_j and
    ``best_gap_px[j]`` where it is.
    """

    gaps_px: list[tuple[float, float, float]]
    widths_px: list[float]
    widths_m: list[float]
    best_gap_px: list[tuple[float, float] | None]
    occupied: list[bool] = field(default_factory=list)
    off_path: list[bool] = field(default_factory=list)
    walkable_share: np.ndarray | None = field(default=None, repr=False)  # what off_path was judged on


def merge_intervals(intervals: list[tuple[float, float, float]]) -> list[tuple[float, float, float]]:
    """Sort (x1, x2, depth) by x1 and merge overlapping ones (keeping the nearest depth).

    This is Algorithm 2's "retain C[i] as starting box, increment i until
    overlapping ends".
    """
    merged: list[list[float]] = []
    for x1, x2, depth in sorted(intervals):
        if merged and x1 <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], x2)
            merged[-1][2] = np.nanmin([merged[-1][2], depth])
        else:
            merged.append([x1, x2, depth])
    return [(a, b, c) for a, b, c in merged]


def free_space_widths(obstacle_intervals: list[tuple[float, float, float]], bounds: list[tuple[float, float]],
                      fx: float, default_depth_m: float, walkable_share: np.ndarray | None = None) -> FreeSpace:
    """Algorithm 2: free-space widths W_j within and across partitions.

    ``obstacle_intervals`` are (x1, x2, depth_m) of the objects within d'.
    A gap between two merged boxes in the same partition counts whole there;
    a gap that spans partitions counts, in each, from the box edge to the
    partition's end/start; a partition the gap covers entirely gets its full
    width.  All three are "the gap clipped to P_j".  A gap's pixels become
    metres at the depth of the boxes that bound it (mean of the two, or the
    one), or ``default_depth_m`` (the VIP's) when no box bounds it.

    ``walkable_share`` (per image column, :func:`walkable_column_share`; NaN unknown), where given: in a
    partition with an obstacle, a piece of gap on less than half walkable ground is no way past it
    (``off_path[j]``: P_j lost one).  Counted free, the grass beyond a road closure's barrier said "Go right"
    four times, no re-route, and the VIP walked into the barrier.  A partition with no obstacle keeps the
    paper's rule: with the VIP centred in the image the side partitions are mostly kerb, road or verge, and
    the paper's own parked-car scenario sends a VIP on the carriageway's edge right, onto the footpath.
    """
    frame_start, frame_end = bounds[0][0], bounds[-1][1]
    merged = merge_intervals([(max(frame_start, a), min(frame_end, b), d) for a, b, d in obstacle_intervals if b > frame_start and a < frame_end])
    gaps: list[tuple[float, float, float]] = []
    cursor, left_depth = frame_start, float("nan")
    for x1, x2, depth in merged:
        if x1 > cursor:
            gaps.append((cursor, x1, _gap_depth(left_depth, depth, default_depth_m)))
        cursor, left_depth = max(cursor, x2), depth
    if cursor < frame_end:
        gaps.append((cursor, frame_end, _gap_depth(left_depth, float("nan"), default_depth_m)))

    widths_px, widths_m, best, occupied, off_path = [], [], [], [], []
    for p0, p1 in bounds:
        w_px, w_m, where, skipped = 0.0, 0.0, None, False
        has_obstacle = any(a < p1 and b > p0 for a, b, _ in merged)
        for g0, g1, depth in gaps:
            lo, hi = max(g0, p0), min(g1, p1)
            if hi - lo > 0:
                if has_obstacle and not _on_walkable_ground(walkable_share, lo, hi):
                    skipped = True
                    continue
                metres = (hi - lo) * depth / fx
                if metres > w_m:
                    w_px, w_m, where = hi - lo, metres, (lo, hi)
        widths_px.append(w_px)
        widths_m.append(w_m)
        best.append(where)
        occupied.append(has_obstacle)
        off_path.append(skipped)
    return FreeSpace(gaps, widths_px, widths_m, best, occupied, off_path, walkable_share)


#: Detection kinds that close a way (road works): the ground beyond their ends is no way round them, so
#: with no room left on the walkable ground the walk asks for a re-route.  Round anything else (people,
#: cars) the way may leave the walkable ground, as in the paper.
CLOSURE_KINDS = frozenset({"barrier"})

#: A piece of gap with less than this share of walkable ground (where seen) is off the VIP's surface.
WALKABLE_GAP_SHARE = 0.5


def _on_walkable_ground(walkable_share: np.ndarray | None, lo: float, hi: float) -> bool:
    """Columns ``lo``..``hi`` are free for the VIP: mostly walkable, or not judged (no mask, nothing seen)."""
    return walkable_share is None or _judged_walkable(walkable_share, lo, hi) is not False


def walkable_column_share(road_mask: np.ndarray, feet_rows_px: list[float], hidden_boxes: list[tuple[float, float, float, float]],
                          band_px: int) -> np.ndarray:
    """Per image column, the share of walkable pixels in bands of rows round the given feet rows, counting
    only pixels no detection hides (NaN where a column is all hidden).

    A row through an obstacle's feet crosses the ground at its distance, so the band tells where, beside
    it, the walkable surface goes on: the footpath, not the grass or the carriageway either side.
    """
    h, w = road_mask.shape
    rows = np.zeros(h, dtype=bool)
    for y in feet_rows_px:
        if math.isfinite(y):
            c = int(round(y))
            rows[max(0, c - band_px) : min(h, c + band_px + 1)] = True
    if not rows.any():
        return np.full(w, np.nan)
    seen = np.ones((h, w), dtype=bool)
    for x1, y1, x2, y2 in hidden_boxes:
        seen[max(0, int(y1)) : max(0, int(math.ceil(y2))), max(0, int(x1)) : max(0, int(math.ceil(x2)))] = False
    seen &= rows[:, None]
    n_seen = seen.sum(axis=0)
    n_walk = (seen & road_mask.astype(bool)).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n_seen > 0, n_walk / np.maximum(n_seen, 1), np.nan)


def _gap_depth(left: float, right: float, default: float) -> float:
    known = [d for d in (left, right) if math.isfinite(d)]
    return float(np.mean(known)) if known else float(default)


# --- Algorithm 3 ---------------------------------------------------------------------
def road_edge_box_px(camera: CameraModel, vip_depth_m: float, box_m: float = 0.5) -> int:
    """Side of the road-edge box in pixels: ``box_m`` on the ground at the VIP's depth.

    The paper's 90 px is this at its altitude and resolution; here it scales
    with the image (fx) and with the drone's height (the VIP's depth).
    """
    if not math.isfinite(vip_depth_m) or vip_depth_m <= 0:
        return max(4, int(round(90 * camera.width_px / 640)))
    return max(4, int(round(box_m * camera.fx / vip_depth_m)))


def road_edge_check(road_mask: np.ndarray, vip_box: tuple[float, float, float, float], box_px: int,
                    threshold: float = 127.5) -> list[RoadEdge]:
    """Algorithm 3: mean of the road mask (255 road / 0 not) in boxes at the VIP's lower left and right.

    M > threshold: the VIP is at a safe distance from the edge; else warn.
    A box entirely outside the image is not judged.
    """
    h, w = road_mask.shape
    x1, _, x2, y2 = vip_box
    out = []
    for side, (bx0, bx1) in (("left", (x1 - box_px, x1)), ("right", (x2, x2 + box_px))):
        by0, by1 = y2 - box_px, y2
        c0, c1 = int(max(0, round(bx0))), int(min(w, round(bx1)))
        r0, r1 = int(max(0, round(by0))), int(min(h, round(by1)))
        if c1 <= c0 or r1 <= r0:
            continue
        mean = float(road_mask[r0:r1, c0:c1].mean()) * 255.0
        out.append(RoadEdge(side, (float(c0), float(r0), float(c1), float(r1)), mean, mean <= threshold))
    return out


#: The band of rows round each obstacle's feet that :func:`walkable_column_share` reads, as a share of the
#: image's height each way (14 px at 480: 0.4-1.2 m of ground either side of the feet, 6-12 m ahead of a drone 4 m up).
WALKABLE_BAND_SHARE = 0.03


#: An obstacle's nearest part this close to the VIP's line (metres) is dead ahead: either side is as near.
DEAD_AHEAD_M = 0.05


def passing_side(within: list[tuple[ObstacleAssessment, float]], lane_half_m: float, kept: PassingSide | None = None) -> PassingSide | None:
    """Which way round the nearest obstacle in the VIP's lane (see :class:`PassingSide`); None with none in the lane.

    Algorithm 1 ranks the partitions by mean depth alone, so it may send the VIP round the far side of what
    stands in their way: "Go right" round a person 0.36 m right of the VIP's line walked them into that person
    (a step past the near edge is 0.1 m, past the far one 0.8 m).  The side is the one the VIP already stands
    on, seen from the middle of the obstacle's face (:attr:`ObstacleAssessment.lateral_centre_m`): the step
    past its nearer edge is the shorter.  Its nearest part alone sent a VIP at the kerb "left" into the road
    round a car parked across the footpath, whose nearest corner was 0.4 m right of their line and whose
    face spanned 1.1 m left to 0.7 m right.  ``kept``, the last decision's: while the same obstacle
    (within :data:`SAME_OBSTACLE_M`) stays within half a lane (``lane_half_m / 2``) of the VIP's line, its way
    round is kept.  Decided afresh each time, a person 0.1 m off the line was passed "left", "right", "left" as
    the VIP swayed 0.3 m: the steps cancelled and the VIP walked into them.
    """
    in_lane = [a for a, _ in within if a.in_lane and a.lateral_m is not None and a.ground_ne_m is not None]
    if not in_lane:
        return None
    nearest = min(in_lane, key=lambda a: a.ahead_m)
    lateral_m, where = nearest.lateral_centre_m, nearest.ground_ne_m
    assert where is not None  # the filter above
    if (kept is not None and kept.side and abs(lateral_m) <= lane_half_m / 2.0
            and math.hypot(where[0] - kept.ground_ne_m[0], where[1] - kept.ground_ne_m[1]) <= SAME_OBSTACLE_M):
        return PassingSide(kept.side, where)
    side = 0 if abs(lateral_m) < DEAD_AHEAD_M else (-1 if lateral_m > 0.0 else 1)
    return PassingSide(side, where)


# --- Algorithm 1 ---------------------------------------------------------------------
def obstacle_avoidance(obs: Observation, config: PlannerConfig = PlannerConfig(), kept_side: PassingSide | None = None) -> LocalDecision:
    """Algorithm 1 (with 2 and 3) on one observation; its only memory is ``kept_side``, the way round the
    obstacle in the VIP's lane the last decision chose (:func:`passing_side`)."""
    cam = obs.camera
    reasons: list[str] = []
    obs = _without_garbage(obs, reasons)
    vip = vip_reference(obs)
    if not vip.visible:
        reasons.append(f"VIP not detected: distances measured from {vip.measured_from}")
    bounds = partition_bounds(cam.width_px, config.n_partitions)

    assessed = assess_obstacles(obs, vip, config)
    # Algorithm 2 looks at "objects within d'": the strip from beside the VIP to d' ahead.
    reach = config.avoid_distance_m
    within = [(a, d) for a, d in assessed if -config.behind_tolerance_m <= a.ahead_m <= reach]
    intervals = [(a.detection.box[0], a.detection.box[2], d) for a, d in within]
    default_depth = vip.depth_m if math.isfinite(vip.depth_m) else config.vip.lookahead_m()
    walkable = None
    hidden = [d.box for d in obs.obstacles] + ([obs.vip.box] if obs.vip is not None else [])
    band_px = max(2, round(WALKABLE_BAND_SHARE * cam.height_px))
    if obs.road_mask is not None and within:
        walkable = walkable_column_share(obs.road_mask, [a.detection.box[3] for a, _ in within], hidden, band_px)
    free = free_space_widths(intervals, bounds, cam.fx, default_depth, walkable)

    if obs.depth_m is not None:
        rows_until = int(min(max(obs.vip.box[3], 1), cam.height_px)) if obs.vip is not None else None
        h_mean = _partition_mean_depth_without_vip(obs, bounds, rows_until, config)
    else:
        reasons.append("no depth map: partitions ranked by free width only")
        h_mean = [float("nan")] * config.n_partitions

    centre = config.n_partitions // 2
    passing = passing_side(within, config.vip.required_width_m / 2.0, kept_side)
    passing, moved = _way_round_on_walkable_ground(passing, within, obs.road_mask, hidden, band_px, cam.fx,
                                                   config.vip.required_width_m)
    flank = flanking_side(within, config.vip.required_width_m / 2.0, config.behind_tolerance_m)
    if flank:
        reasons.append(f"a danger just beside the VIP's lane on the {'left' if flank < 0 else 'right'}: not towards it")
    side = passing.side if passing is not None else 0
    if moved:
        reasons.append(moved)
    elif side and side == flank:
        # the step past the near edge would be a step into the danger beside the lane: round the far side
        passing, side = PassingSide(-flank, passing.ground_ne_m), -flank  # type: ignore[union-attr]
        reasons.append(f"the way round the obstacle in the VIP's lane is on the {'left' if side < 0 else 'right'}: "
                       "its near side is the danger beside the lane")
    elif side:
        reasons.append(f"the nearest obstacle in the VIP's lane stands {'right' if side < 0 else 'left'} of their line: "
                       f"the way round is on the {'left' if side < 0 else 'right'}")
    heading: Heading | None = None
    chosen = _first_with_room(_ranked(h_mean, free, side, flank), free, config.vip.required_width_m, reasons)
    if chosen is None and walkable is not None and not any(a.detection.kind in CLOSURE_KINDS for a, _ in within):
        # No room on the walkable ground, and no closure: round people or a car on whatever ground is free,
        # as the paper does (a re-route round a person would throw the route away)
        free = free_space_widths(intervals, bounds, cam.fx, default_depth)
        chosen = _first_with_room(_ranked(h_mean, free, side, flank), free, config.vip.required_width_m, reasons)
        if chosen is not None:
            reasons.append("no room on the walkable ground: the way round leaves it")
    if chosen is not None:
        j = chosen
        name = heading_name(j, config.n_partitions)
        target = free.best_gap_px[j] or bounds[j]
        if j == centre and side:
            target = _gap_on_passing_side(free, bounds[j], within, passing, cam.fx, config.vip.required_width_m) or target
        heading = Heading(j, config.n_partitions, _bearing_rad(cam, target, vip, config), name, free.widths_m[j])
        mean_text = f"{h_mean[j]:.2f} m" if math.isfinite(h_mean[j]) else "n/a"
        reasons.append(f"heading {name}: mean depth {mean_text}, free width {free.widths_m[j]:.2f} m")
    reroute = heading is None
    if reroute:
        reasons.append("no partition has room for the VIP: re-route requested")

    edges: list[RoadEdge] = []
    if obs.vip is not None and obs.road_mask is not None:
        edges = road_edge_check(obs.road_mask, obs.vip.box, road_edge_box_px(cam, vip.depth_m, config.road_edge_box_m),
                                config.road_edge_threshold)
        for e in edges:
            if e.warning:
                away = "right" if e.side == "left" else "left"
                reasons.append(f"road edge on the {e.side} (mean {e.mean_value:.0f} <= {config.road_edge_threshold:.0f}): move {away}")
    for a, _ in assessed:
        if a.level is Level.DANGER:
            reasons.append(f"danger: {a.detection.kind} {a.distance_m:.1f} m from the VIP")

    return LocalDecision(
        heading=heading,
        obstacles=[a for a, _ in assessed],
        road_edges=edges,
        reroute=reroute,
        reasons=reasons,
        partition_mean_depth_m=h_mean,
        partition_free_width_m=free.widths_m,
        vip_visible=vip.visible,
        time_s=obs.time_s,
        passing=passing,
        flank=flank,
    )


def flanking_side(within: list[tuple[ObstacleAssessment, float]], lane_half_m: float, level_m: float = 0.0) -> int:
    """Where the nearest danger just beside the VIP's lane stands (-1 left, +1 right, 0 none): its nearest part
    ahead of the VIP, outside the lane but within another half lane of it (``lane_half_m`` to twice that), or
    level with the VIP (up to ``level_m`` behind their heels, the planner's ``behind_tolerance_m``) anywhere
    within twice ``lane_half_m`` of their line: nothing there is in their lane ahead, but a step that way walks
    into it ("Go right" with a person at the VIP's right shoulder did, in the crowd walk).

    Not in their way, so Algorithm 1 may send the VIP towards it: the verge beyond a person standing 0.5 m
    right of a VIP at the footpath's edge is open and deep, and "Stop! Person 1.3 m ahead. Go right."
    stepped the crowd walk's VIP into them.  The partitions on its side come last (:func:`_ranked`); the
    others keep their order, so a VIP who has room straight on is not told to step away.
    """
    beside = [a for a, _ in within if a.level is Level.DANGER and not a.in_lane and a.lateral_m is not None
              and abs(a.lateral_m) <= 2.0 * lane_half_m
              and ((a.ahead_m >= 0.0 and abs(a.lateral_m) > lane_half_m) or -level_m <= a.ahead_m < 0.0)]
    if not beside:
        return 0
    nearest = min(beside, key=lambda a: abs(a.ahead_m))
    return 1 if float(nearest.lateral_m) > 0.0 else -1  # type: ignore[arg-type]


def _ranked(h_mean: list[float], free: FreeSpace, side: int, flank: int = 0) -> list[int]:
    """Algorithm 1's order of the partitions: farthest mean depth H first (= the paper's increasing MiDaS
    inverse depth); ties (to the centimetre) to the wider, then to the one nearest straight ahead.  Before
    all that, round an obstacle in the VIP's lane (``side``, :func:`passing_side`): the side they already
    stand on, then straight on (the centre's gap may pass either side), and the far side last; and towards
    a danger just beside the lane (``flank``, :func:`flanking_side`) last of all."""
    n = len(h_mean)
    centre = n // 2
    return sorted(range(n), key=lambda j: (towards_side(j, n, flank), on_far_side(j, n, side), side != 0 and j == centre,
                                           -round(h_mean[j] if math.isfinite(h_mean[j]) else -1.0, 2),
                                           -round(free.widths_m[j], 2), abs(j - centre)))


def _first_with_room(order: list[int], free: FreeSpace, required_m: float, reasons: list[str]) -> int | None:
    """Algorithm 1's pick: the first partition in ``order`` with no object in it, or with a free gap of
    ``required_m`` (the VIP's w); each one passed over says why in ``reasons``."""
    n = len(free.widths_m)
    for j in order:
        if free.occupied[j] and free.widths_m[j] < required_m:
            off = " (off the walkable ground left out)" if free.off_path[j] else ""
            reasons.append(f"{heading_name(j, n)}: free width {free.widths_m[j]:.2f} m{off} < {required_m:.2f} m needed, rejected")
            continue
        return j
    return None


def _passed_obstacle(within: list[tuple[ObstacleAssessment, float]],
                     passing: PassingSide) -> tuple[ObstacleAssessment, float] | None:
    """The obstacle in the VIP's lane that ``passing`` goes round (with its depth), or None: the way round is
    kept by the obstacle's ground point (:func:`passing_side`), so that is what finds it again."""
    return next(((a, d) for a, d in within if a.in_lane and a.ground_ne_m == passing.ground_ne_m), None)


def _way_round_on_walkable_ground(passing: PassingSide | None, within: list[tuple[ObstacleAssessment, float]],
                                  road_mask: np.ndarray | None, hidden: list[tuple[float, float, float, float]],
                                  band_px: int, fx: float, required_m: float) -> tuple[PassingSide | None, str | None]:
    """The way round the obstacle in the VIP's lane, moved to its other side when the near edge's side is off
    the walkable ground (the road beyond a car parked on the footpath) and the other side is on it.

    The VIP's own side is the shorter step (:func:`passing_side`), but a VIP at the kerb told "Go left" round
    a car parked half on the footpath steps into the road; told "Stop!" there again and again, the random
    walk's VIP, who keeps to the footpath, stood in front of the car until a missed "Stop!" walked them
    into it.  Judged on the columns the VIP needs (``required_m`` at the obstacle's depth) just beside its box,
    in the band of rows round its own feet (another obstacle's, a car's in the road, would judge the road).
    Returns the way round and, when it was moved, why.
    """
    if passing is None or road_mask is None:
        return passing, None
    target = _passed_obstacle(within, passing)
    if target is None or not math.isfinite(target[1]) or target[1] <= 0.0:
        return passing, None
    (x1, _, x2, feet_px), need_px = target[0].detection.box, required_m * fx / target[1]
    walkable = walkable_column_share(road_mask, [feet_px], hidden, band_px)
    walkable_on = {-1: _judged_walkable(walkable, x1 - need_px, x1), 1: _judged_walkable(walkable, x2, x2 + need_px)}
    near = passing.side
    for side in ((near, -near) if near else (-1, 1)):
        if walkable_on[side] is True and walkable_on[-side] is False and side != near:
            why = (f"the {'left' if side > 0 else 'right'} side of the {target[0].detection.kind} in the VIP's lane is off "
                   f"the walkable ground: the way round is on the {'left' if side < 0 else 'right'}")
            return PassingSide(side, passing.ground_ne_m), why
    return passing, None


def _judged_walkable(walkable_share: np.ndarray, lo: float, hi: float) -> bool | None:
    """Whether columns ``lo``..``hi`` are mostly walkable ground; None where none of them is seen."""
    cols = walkable_share[max(0, int(math.floor(lo))) : max(0, int(math.ceil(hi)))]
    seen = cols[np.isfinite(cols)]
    return None if seen.size == 0 else bool(float(seen.mean()) >= WALKABLE_GAP_SHARE)


def _gap_on_passing_side(free: FreeSpace, bounds: tuple[float, float], within: list[tuple[ObstacleAssessment, float]],
                         passing: PassingSide | None, fx: float, required_m: float) -> tuple[float, float] | None:
    """The centre partition's widest gap on the walkable ground wide enough for the VIP on the way round
    (``passing``) the nearest obstacle in their lane, or None.  The centre is chosen when the passing side's partition has no room
    (the road beyond a parked car); its widest gap may be past the far side of the obstacle, "slightly
    right" round a person standing on the right."""
    if passing is None or not passing.side:
        return None
    target = _passed_obstacle(within, passing)
    if target is None:
        return None
    x1, _, x2, _ = target[0].detection.box
    p0, p1 = bounds
    best: tuple[float, float] | None = None
    best_m = required_m
    for g0, g1, depth in free.gaps_px:
        lo, hi = max(g0, p0), min(g1, p1)
        if passing.side < 0:
            hi = min(hi, x1)
        else:
            lo = max(lo, x2)
        if hi > lo and (hi - lo) * depth / fx >= best_m and _on_walkable_ground(free.walkable_share, lo, hi):
            best, best_m = (lo, hi), (hi - lo) * depth / fx
    return best


def _partition_mean_depth_without_vip(obs: Observation, bounds: list[tuple[float, float]], rows_until: int | None,
                                      config: PlannerConfig) -> list[float]:
    """Algorithm 1 lines 2-6 on every ``depth_stride_px``-th pixel (subsample first, then copy)."""
    k = max(1, config.depth_stride_px)
    depth = obs.depth_m[: rows_until or None : k, ::k]
    vip = obs.vip
    if vip is not None:
        x1, y1, x2, y2 = vip.box
        scaled_box = (x1 / k, y1 / k, x2 / k, y2 / k)
        mask = None if vip.mask is None or vip.mask.shape != obs.depth_m.shape else vip.mask[::k, ::k]
        vip = replace(vip, box=scaled_box, mask=mask)
    depth = exclude_vip_pixels(depth, vip)
    scaled_bounds = [(a / k, b / k) for a, b in bounds]
    return partition_mean_depth(depth, scaled_bounds, None, config.depth_clip_m)


def _box_ok(det: Detection) -> bool:
    x1, y1, x2, y2 = det.box
    return all(math.isfinite(v) for v in det.box) and x2 > x1 and y2 > y1


def _without_garbage(obs: Observation, reasons: list[str]) -> Observation:
    """Drop detections whose boxes are non-finite or empty (a broken backend must not crash the cue)."""
    good = [d for d in obs.obstacles if _box_ok(d)]
    vip = obs.vip if obs.vip is None or _box_ok(obs.vip) else None
    if len(good) != len(obs.obstacles) or vip is not obs.vip:
        reasons.append(f"ignored {len(obs.obstacles) - len(good) + (vip is not obs.vip)} detection(s) with invalid boxes")
        obs = replace(obs, obstacles=good, vip=vip)
    return obs


def _bearing_rad(cam: CameraModel, target_px: tuple[float, float], vip: VipReference, config: PlannerConfig) -> float:
    """Angle from straight ahead to the middle of the chosen free span, d' ahead of the VIP."""
    z = vip.depth_m if math.isfinite(vip.depth_m) else config.vip.lookahead_m()
    lateral_target = (0.5 * (target_px[0] + target_px[1]) - cam.cx) * z / cam.fx
    lateral_vip = (vip.pixel[0] - cam.cx) * z / cam.fx
    return math.atan2(lateral_target - lateral_vip, config.vip.lookahead_m())


class LocalPlanner:
    """Algorithm 1 per frame, with hysteresis and per-track approach rates.

    ``step`` is the closed-loop call: the heading cue changes only when a
    new partition wins ``hysteresis_frames`` frames in a row, and a re-route
    needs as many consecutive frames with no safe partition, so one noisy
    frame neither flips the cue nor throws away the route.  Danger levels
    are never delayed.
    """

    def __init__(self, config: PlannerConfig = PlannerConfig()) -> None:
        self.config = config
        self._smoother = DecisionSmoother(config.hysteresis_frames)
        self._rates = ApproachRateEstimator(config.approach_rate_smoothing)
        self._passing: PassingSide | None = None

    def step(self, obs: Observation) -> LocalDecision:
        raw = obstacle_avoidance(obs, self.config, self._passing)
        self._passing = raw.passing
        for a in raw.obstacles:
            if a.detection.track_id is not None and math.isfinite(a.distance_m):
                a.approach_rate_m_s = self._rates.update(a.detection.track_id, a.distance_m, obs.time_s)
        self._rates.prune(obs.time_s)
        return self._smoother.smooth(raw)

    def reset(self) -> None:
        self._smoother = DecisionSmoother(self.config.hysteresis_frames)
        self._rates = ApproachRateEstimator(self.config.approach_rate_smoothing)
        self._passing = None
