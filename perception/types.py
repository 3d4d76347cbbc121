"""The data that flows through perception: detections in, a local decision out.

Why plain dataclasses: every backend (synthetic camera, Yolo-Fastest, ONNX,
ultralytics) produces the same ``Detection``; the planner consumes one
``Observation`` per frame and returns one ``LocalDecision`` that the mission
manager turns into a spoken cue.  Nothing here knows about a model.

Pixel boxes are ``(x1, y1, x2, y2)`` floats, x right and y down, in the
frame's own pixel grid (x2, y2 exclusive edges).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from perception.camera import CameraModel

BoxXYXY = tuple[float, float, float, float]


class Level(str, enum.Enum):
    """How urgently an obstacle matters to the VIP (the paper's red/yellow boxes)."""

    DANGER = "danger"
    WARNING = "warning"
    CLEAR = "clear"


@dataclass
class Detection:
    """One detected thing.

    ``kind`` is the obstacle kind (``person``, ``car``, ``bicycle``,
    ``barrier``, ``vip``, ...); ``class_name`` is what the model called it
    (``bus``, ``truck``); ``mask`` is an optional boolean image of its pixels.
    """

    kind: str
    box: BoxXYXY
    score: float = 1.0
    class_name: str = ""
    track_id: int | None = None
    mask: np.ndarray | None = field(default=None, repr=False)

    @property
    def centre_px(self) -> tuple[float, float]:
        x1, y1, x2, y2 = self.box
        return 0.5 * (x1 + x2), 0.5 * (y1 + y2)

    @property
    def width_px(self) -> float:
        return self.box[2] - self.box[0]

    def to_json(self) -> dict:
        return {
            "kind": self.kind,
            "class": self.class_name or self.kind,
            "score": round(float(self.score), 4),
            "box": [round(float(v), 1) for v in self.box],
            "track_id": self.track_id,
        }


@dataclass(frozen=True)
class VipFromDrone:
    """Where the walk's estimate puts the VIP, relative to the drone: (ahead, right) metres of its heading, and
    the VIP's walking heading less the drone's (rad, None where no walk was seen yet).

    Relative, so it holds in whatever frame a camera frame is placed (a simulated street's own, PX4's local
    frame).  The heading is the planner's "ahead": the drone's yaw points at the VIP, not along their walk,
    and lags it by up to 50 degrees round a corner; measured along it, a person 0.45 m left of the VIP's
    path read 1.2 m left, outside their lane, until the VIP walked into them (crowded walk, seed 4).
    """

    ahead_m: float
    right_m: float
    heading_rad: float | None = None

    def finite(self) -> bool:
        return math.isfinite(self.ahead_m) and math.isfinite(self.right_m) and (
            self.heading_rad is None or math.isfinite(self.heading_rad))


@dataclass
class Observation:
    """Everything the local planner sees in one frame.

    ``depth_m`` is metric depth (camera z, metres; NaN where unknown);
    ``road_mask`` marks the walkable surface the paper's road-edge check
    looks for (the footpath the VIP walks on); ``drone_position_ned_m`` and
    ``drone_yaw_rad`` place the camera so pixels can become metres.
    """

    frame_bgr: np.ndarray
    camera: CameraModel
    vip: Detection | None = None
    obstacles: list[Detection] = field(default_factory=list)
    road_mask: np.ndarray | None = None
    depth_m: np.ndarray | None = None
    drone_position_ned_m: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -3.5]))
    drone_yaw_rad: float = 0.0
    time_s: float = 0.0
    frame_index: int = 0
    # where the walk's VIP estimate (the phone's fixes fused with the camera's track) puts the VIP's feet,
    # (north, east) in the same local frame: the planner's reference in a frame where the camera misses them
    vip_estimate_ne_m: tuple[float, float] | None = None
    # the VIP's walking heading (rad from north) in the same frame, from the walk's estimate: the VIP's frame
    # forward (ahead of them, their lane); None: the drone's heading stands in
    vip_heading_rad: float | None = None

    @property
    def height_above_ground_m(self) -> float:
        return float(-self.drone_position_ned_m[2])


#: Without a tracker an obstacle is told apart by where it stands: seen again within this of where it was last
#: seen, it is the same one.  A walker moves 0.7 m between two decisions at 2 Hz and the nearest part of a body
#: shifts by its width; two people standing in a queue are about 1 m apart.  By kind alone, a crowd was one
#: "person": after "Stop! Person 1.1 m ahead" the next person was not news for 10 s and was walked into.
SAME_OBSTACLE_M = 1.0


@dataclass(frozen=True)
class PassingSide:
    """The way round the nearest obstacle in the VIP's lane (-1 left, +1 right, 0 either) and where that
    obstacle's nearest part stands ((north, east), the vehicle's local frame): what the planner keeps from one
    decision to the next, so the way round one obstacle does not flip with the VIP's sway."""

    side: int
    ground_ne_m: tuple[float, float]


def towards_side(partition: int, n_partitions: int, side: int) -> bool:
    """Whether ``partition`` (of ``n_partitions``) leads towards ``side`` (-1 left, +1 right; 0: none does)."""
    return (partition - n_partitions // 2) * side > 0


def on_far_side(partition: int, n_partitions: int, side: int) -> bool:
    """Whether ``partition`` (of ``n_partitions``) leads round the far side of an obstacle whose way round
    is ``side`` (:class:`PassingSide`): towards it, across the VIP's line."""
    return towards_side(partition, n_partitions, -side)


@dataclass
class ObstacleAssessment:
    """One obstacle judged against the VIP: how far, how fast it closes, how urgent."""

    detection: Detection
    distance_m: float
    ahead_m: float
    level: Level
    approach_rate_m_s: float | None = None
    # where the obstacle's nearest part stands, (north, east) metres in the vehicle's local frame: without a
    # tracker this is what tells two people apart (the cues say each person once, not "a person" once)
    ground_ne_m: tuple[float, float] | None = None
    # that part's offset right of the VIP's line (left: negative), metres; None without a ground position
    lateral_m: float | None = None
    # its nearest part within the width the VIP sweeps (VipModel.required_width_m): it is in their way
    in_lane: bool = False
    # (leftmost, rightmost) offset right of the VIP's line of its face towards the VIP, metres; None if unknown
    lateral_extent_m: tuple[float, float] | None = None

    @property
    def lateral_centre_m(self) -> float:
        """Which side of the VIP's line the obstacle stands: the middle of its face's lateral extent (the
        nearest part's offset where the extent is unknown; NaN without a ground position)."""
        if self.lateral_extent_m is not None:
            return 0.5 * (self.lateral_extent_m[0] + self.lateral_extent_m[1])
        return float("nan") if self.lateral_m is None else float(self.lateral_m)

    def to_json(self) -> dict:
        out = self.detection.to_json()
        out.update(
            distance_m=round(self.distance_m, 2) if np.isfinite(self.distance_m) else None,
            ahead_m=round(self.ahead_m, 2) if np.isfinite(self.ahead_m) else None,
            level=self.level.value,
            approach_rate_m_s=None if self.approach_rate_m_s is None else round(self.approach_rate_m_s, 2),
            ground_ne_m=None if self.ground_ne_m is None else [round(float(v), 2) for v in self.ground_ne_m],
            lateral_m=None if self.lateral_m is None else round(self.lateral_m, 2),
            lateral_extent_m=None if self.lateral_extent_m is None else [round(float(v), 2) for v in self.lateral_extent_m],
            in_lane=self.in_lane,
        )
        return out


@dataclass
class Heading:
    """The partition the VIP should walk towards and the angle to it.

    ``angle_rad`` is positive to the right of straight ahead (like NED yaw);
    ``name`` is the cue ("left", "straight", "right"; "far left"/"far right"
    for n = 5).
    """

    partition: int
    n_partitions: int
    angle_rad: float
    name: str
    free_width_m: float

    def to_json(self) -> dict:
        return {
            "partition": self.partition,
            "n_partitions": self.n_partitions,
            "angle_deg": round(float(np.degrees(self.angle_rad)), 1),
            "name": self.name,
            "free_width_m": round(self.free_width_m, 2) if np.isfinite(self.free_width_m) else None,
        }


@dataclass
class RoadEdge:
    """Algorithm 3's verdict for one side of the VIP."""

    side: str
    box: BoxXYXY
    mean_value: float
    warning: bool


@dataclass
class LocalDecision:
    """What the local planner says for one frame.

    ``heading`` is None when no partition is safe, and then ``reroute`` is
    True: the mission manager must ask the global planner for a new route.
    ``reasons`` are short human-readable sentences (for logs and cues).
    """

    heading: Heading | None
    obstacles: list[ObstacleAssessment] = field(default_factory=list)
    road_edges: list[RoadEdge] = field(default_factory=list)
    reroute: bool = False
    reasons: list[str] = field(default_factory=list)
    partition_mean_depth_m: list[float] = field(default_factory=list)
    partition_free_width_m: list[float] = field(default_factory=list)
    vip_visible: bool = True
    time_s: float = 0.0
    passing: PassingSide | None = None  # the way round the nearest obstacle in the VIP's lane, if any
    flank: int = 0  # where a danger just beside the VIP's lane stands (-1 left, +1 right): no heading towards it

    @property
    def road_edge_warning(self) -> bool:
        return any(edge.warning for edge in self.road_edges)

    def to_json(self) -> dict:
        return {
            "time_s": round(self.time_s, 3),
            "heading": None if self.heading is None else self.heading.to_json(),
            "reroute": self.reroute,
            "vip_visible": self.vip_visible,
            "road_edge_warning": self.road_edge_warning,
            "road_edges": [
                {"side": e.side, "box": [round(v, 1) for v in e.box], "mean": round(e.mean_value, 1), "warning": e.warning}
                for e in self.road_edges
            ],
            "obstacles": [o.to_json() for o in self.obstacles],
            "partition_mean_depth_m": [round(v, 2) if np.isfinite(v) else None for v in self.partition_mean_depth_m],
            "partition_free_width_m": [round(v, 2) if np.isfinite(v) else None for v in self.partition_free_width_m],
            "reasons": list(self.reasons),
        }


@runtime_checkable
class SimulatedFrame(Protocol):
    """A camera frame that carries its simulator's ground truth.

    Why a protocol here: the pipeline's ``synthetic`` backends (a perfect detector,
    ground-truth depth, the walkable-surface mask) read a simulator's truth in place
    of Detectron2 and MiDaS, so the planner can be tested on exact inputs.  The
    simulator (``sitl.camera.CameraFrame``) implements this; perception never
    imports the simulator.
    """

    image_bgr: np.ndarray
    depth_m: np.ndarray
    camera: CameraModel
    drone_position_ned_m: np.ndarray
    drone_yaw_rad: float
    time_s: float

    def ground_truth_obstacles(self) -> list[Detection]:
        """What a perfect COCO detector with instance masks would see (cars, people, barriers)."""
        ...

    def ground_truth_vip(self) -> Detection | None:
        """The VIP's box and mask, or ``None`` when they are out of view."""
        ...

    def ground_truth_walkable(self, vip: Detection | None) -> np.ndarray:
        """The surface the VIP walks on (the paper's "road" segment) as a boolean mask."""
        ...
