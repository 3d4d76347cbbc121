"""The perception pipeline: frame -> detections, tracks, depth, masks -> Observation -> LocalDecision.

Backends are chosen by name in ``PipelineConfig`` (the same names the
``buddydrone perceive`` options take):

=============  =======================================================================
stage          names
=============  =======================================================================
detector       ``synthetic`` (a simulator's ground truth), ``yolo-fastest``,
               ``yolo-fastest-xl``, ``onnx:PATH`` (YOLOv8 layout), ``ultralytics:PATH``,
               ``none``
vip            ``hazard-vest`` (HSV, no weights), ``synthetic``, ``detector`` (a
               model that has a ``vip`` class), ``none``
depth          ``ground-truth`` (synthetic), ``ground-plane``, ``pydnet``, ``midas:PATH`` (ONNX),
               ``midas-hub:CLONE,WEIGHTS`` (torch hub from a local clone)
segmentation   ``synthetic``, ``onnx-seg:PATH`` (semantic, walkable classes), ``none``
tracker        ``bytetrack``, ``none``
=============  =======================================================================

Synthetic backends need a :class:`perception.types.SimulatedFrame` (the
simulator's camera, ``sitl.camera``, makes them) as input; the rest take any
BGR image.  Per-stage wall times are returned with every result,
for the benchmark.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from perception.camera import CameraModel
from perception.depth.calibration import DepthCalibration, fit_depth_calibration
from perception.depth.ground_plane import GroundPlaneDepth
from perception.detectors.vest import HazardVestDetector
from perception.local_planner import LocalPlanner, PlannerConfig
from perception.types import Detection, LocalDecision, Observation, SimulatedFrame, VipFromDrone
from perception.vip import vip_body_from_vest

log = logging.getLogger(__name__)


class PipelineConfigError(ValueError):
    """A backend name or option the pipeline does not know; the message lists the valid ones."""


@dataclass(frozen=True)
class PipelineConfig:
    """The backend of each stage by name (the module docstring lists them) and the planner's tunables."""

    detector: str = "synthetic"  # a simulator's ground truth: the default runs anywhere with no weights
    vip: str = "hazard-vest"  # colour of the VIP's vest (HSV), no weights; real detection even in simulation
    depth: str = "ground-truth"  # a simulator's depth; ground-plane or pydnet for real cameras
    segmentation: str = "synthetic"  # a simulator's walkable mask; onnx-seg:PATH for real cameras
    tracker: str = "bytetrack"  # ByteTrack ids make approach rates and stable warnings possible
    depth_calibration: str | None = None  # a fitted relative-depth-to-metres file (buddydrone calibrate-depth)
    frame_rate_hz: float = 30.0  # the camera's rate: the trackers' time step and plain images' clock
    walkable_classes: tuple[int, ...] = (1,)  # Cityscapes "sidewalk" for onnx-seg models
    planner: PlannerConfig = field(default_factory=PlannerConfig)  # the local planner's tunables (Algorithms 1-3)


@dataclass
class PipelineResult:
    observation: Observation
    decision: LocalDecision
    timings_s: dict[str, float]


def make_detector(name: str):
    """An obstacle detector by configuration name (see the module docstring)."""
    if name == "none":
        return None
    if name == "synthetic":
        return _SimulatorTruthDetector()
    if name in ("yolo-fastest", "yolo-fastest-xl"):
        from perception.detectors.yolo_fastest import YoloFastestDetector

        return YoloFastestDetector("xl" if name.endswith("xl") else "base")
    if name.startswith("onnx:"):
        from perception.detectors.yolo_onnx import YoloOnnxDetector

        return YoloOnnxDetector(name[5:])
    if name.startswith("ultralytics:"):
        from perception.detectors.ultralytics_backend import UltralyticsDetector

        return UltralyticsDetector(name[len("ultralytics:"):])
    raise PipelineConfigError(
        f"unknown detector {name!r}; choose synthetic, yolo-fastest, yolo-fastest-xl, onnx:PATH, ultralytics:PATH or none"
    )


class _SimulatorTruthDetector:
    """The ``synthetic`` detector: a simulated frame's own ground-truth obstacles."""

    name = "synthetic"

    def detect_frame(self, frame: SimulatedFrame) -> list[Detection]:
        return frame.ground_truth_obstacles()


class PerceptionPipeline:
    """Runs the configured backends and the local planner on one frame at a time."""

    def __init__(self, config: PipelineConfig = PipelineConfig(), camera: CameraModel | None = None) -> None:
        self.config = config
        self.camera = camera or CameraModel()
        self.detector = make_detector(config.detector)
        if config.vip not in ("hazard-vest", "synthetic", "detector", "none"):
            raise PipelineConfigError(f"unknown vip detector {config.vip!r}; choose hazard-vest, synthetic, detector or none")
        self.vest = HazardVestDetector() if config.vip == "hazard-vest" else None
        self.calibration = DepthCalibration.load(config.depth_calibration) if config.depth_calibration else None
        self._depth_backend = self._make_depth(config.depth)
        self._segmenter = self._make_segmenter(config.segmentation)
        self._ground = GroundPlaneDepth(self.camera)
        self.obstacle_tracker = self.vip_tracker = None
        if config.tracker == "bytetrack":
            from perception.tracking import ByteTrackAdapter, VipTracker, tracking_available

            if tracking_available():
                self.obstacle_tracker = ByteTrackAdapter(config.frame_rate_hz)
                self.vip_tracker = VipTracker(config.frame_rate_hz)
            else:
                log.warning("ByteTrack ('trackers' package) not installed: running without tracking")
        elif config.tracker != "none":
            raise PipelineConfigError(f"unknown tracker {config.tracker!r}; choose bytetrack or none")
        self.planner = LocalPlanner(config.planner)
        self.frame_index = 0

    # --- backends ---------------------------------------------------------------------
    def _make_depth(self, name: str):
        if name in ("ground-truth", "ground-plane"):
            return None
        if name == "pydnet" or name.startswith("pydnet:"):
            from perception.depth.pydnet import PydnetDepth

            return PydnetDepth(name.split(":", 1)[1] if ":" in name else None, self.calibration)
        if name.startswith("midas-hub:"):
            from perception.depth.midas import MidasTorchHubDepth

            repo, _, weights = name[len("midas-hub:"):].partition(",")
            if not weights:
                raise PipelineConfigError("midas-hub needs the clone and the weights: --depth midas-hub:CLONE_DIR,WEIGHTS.pt")
            return MidasTorchHubDepth(repo, weights, calibration=self.calibration)
        if name.startswith("midas:"):
            from perception.depth.midas import MidasOnnxDepth

            return MidasOnnxDepth(name[6:], self.calibration)
        raise PipelineConfigError(f"unknown depth backend {name!r}; choose ground-truth, ground-plane, pydnet, midas:PATH or midas-hub:CLONE,WEIGHTS")

    def _make_segmenter(self, name: str):
        if name in ("synthetic", "none"):
            return None
        if name.startswith("onnx-seg:"):
            from perception.segmentation import OnnxSemanticSegmenter

            return OnnxSemanticSegmenter(name[len("onnx-seg:"):], self.config.walkable_classes)
        raise PipelineConfigError(f"unknown segmentation backend {name!r}; choose synthetic, onnx-seg:PATH or none")

    # --- one frame --------------------------------------------------------------------
    def process(self, frame, drone_position_ned_m: np.ndarray | None = None, drone_yaw_rad: float | None = None,
                time_s: float | None = None, vip_from_drone: VipFromDrone | None = None) -> PipelineResult:
        """Run every stage on ``frame`` (a BGR image or a :class:`SimulatedFrame`).

        For a plain image the pose defaults to the camera at 3.5 m over the
        origin looking north and time to frame_index / frame_rate.  ``vip_from_drone``: where the walk
        thinks the VIP stands and walks, relative to the drone (:class:`VipFromDrone`): the reference if
        the camera misses them (:attr:`Observation.vip_estimate_ne_m`) and the VIP's frame's forward
        (:attr:`Observation.vip_heading_rad`).
        """
        from_sim = isinstance(frame, SimulatedFrame)
        image = frame.image_bgr if from_sim else frame
        if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError("expected an 8-bit BGR image (H, W, 3)")
        native = (image.shape[1], image.shape[0]) == (self.camera.width_px, self.camera.height_px)
        cam = self.camera if native else self.camera.scaled(image.shape[1], image.shape[0])
        if from_sim:
            cam = frame.camera
            position = frame.drone_position_ned_m if drone_position_ned_m is None else drone_position_ned_m
            yaw = frame.drone_yaw_rad if drone_yaw_rad is None else drone_yaw_rad
            t = frame.time_s if time_s is None else time_s
        else:
            position = np.array([0.0, 0.0, -3.5]) if drone_position_ned_m is None else np.asarray(drone_position_ned_m, dtype=float)
            yaw = 0.0 if drone_yaw_rad is None else float(drone_yaw_rad)
            t = self.frame_index / self.config.frame_rate_hz if time_s is None else float(time_s)
        if not (np.all(np.isfinite(position)) and np.isfinite(yaw) and np.isfinite(t)):
            raise ValueError("drone pose and time must be finite")
        timings: dict[str, float] = {}

        # detect
        t0 = time.perf_counter()
        obstacles = self._detect(frame if from_sim else None, image)
        vip = self._detect_vip(frame if from_sim else None, image, obstacles, cam, position, yaw)
        if vip is not None:
            vip, obstacles = _separate_vip(vip, obstacles)
        timings["detect"] = time.perf_counter() - t0

        # track
        t0 = time.perf_counter()
        if self.obstacle_tracker is not None:
            obstacles = self.obstacle_tracker.update(obstacles, t)
            vip = self.vip_tracker.update(vip, t)
        timings["track"] = time.perf_counter() - t0

        # depth
        t0 = time.perf_counter()
        depth = self._depth(frame if from_sim else None, image, cam, position)
        timings["depth"] = time.perf_counter() - t0

        # segment
        t0 = time.perf_counter()
        road_mask = self._road_mask(frame if from_sim else None, image, vip)
        timings["segment"] = time.perf_counter() - t0

        estimate, heading = None, None
        if vip_from_drone is not None and vip_from_drone.finite():
            ahead, right = vip_from_drone.ahead_m, vip_from_drone.right_m
            estimate = (float(position[0]) + ahead * math.cos(yaw) - right * math.sin(yaw),
                        float(position[1]) + ahead * math.sin(yaw) + right * math.cos(yaw))
            if vip_from_drone.heading_rad is not None:
                heading = math.remainder(float(yaw) + vip_from_drone.heading_rad, math.tau)
        obs = Observation(image, cam, vip, obstacles, road_mask, depth, np.asarray(position, dtype=float), float(yaw), float(t),
                          self.frame_index, estimate, heading)
        t0 = time.perf_counter()
        decision = self.planner.step(obs)
        timings["planner"] = time.perf_counter() - t0
        self.frame_index += 1
        return PipelineResult(obs, decision, timings)

    def _detect(self, sim_frame, image: np.ndarray) -> list[Detection]:
        if self.detector is None:
            return []
        if self.config.detector == "synthetic":
            if sim_frame is None:
                raise PipelineConfigError("the synthetic detector needs simulated frames; use --detector yolo-fastest-xl for images")
            return self.detector.detect_frame(sim_frame)
        return self.detector.detect(image)

    def _detect_vip(self, sim_frame, image, obstacles, cam, position, yaw) -> Detection | None:
        if self.config.vip == "none":
            return None
        if self.config.vip == "synthetic":
            if sim_frame is None:
                raise PipelineConfigError("the synthetic VIP detector needs simulated frames")
            return sim_frame.ground_truth_vip()
        if self.config.vip == "detector":
            vips = [d for d in obstacles if d.kind == "vip"]
            return max(vips, key=lambda d: d.score) if vips else None
        found = self.vest.detect(image)
        if not found:
            return None
        return vip_body_from_vest(found[0], cam, position, yaw)

    def _depth(self, sim_frame, image, cam: CameraModel, position) -> np.ndarray:
        name = self.config.depth
        height = float(-position[2])
        if name == "ground-truth":
            if sim_frame is None:
                raise PipelineConfigError("ground-truth depth needs simulated frames; use --depth ground-plane or pydnet")
            return sim_frame.depth_m
        if self._ground.camera != cam:
            self._ground = GroundPlaneDepth(cam)
        ground = self._ground.depth(height)
        if name == "ground-plane":
            return ground
        backend = self._depth_backend
        if backend.calibration is not None:
            return backend.depth(image)
        return self_calibrated_depth(backend.relative(image), ground, inverse=name.startswith("midas"))

    def _road_mask(self, sim_frame, image, vip: Detection | None) -> np.ndarray | None:
        name = self.config.segmentation
        if name == "none":
            return None
        if name == "synthetic":
            if sim_frame is None:
                raise PipelineConfigError("synthetic segmentation needs simulated frames; use --segmentation none")
            return sim_frame.ground_truth_walkable(vip)
        return self._segmenter.walkable_mask(image)


def self_calibrated_depth(relative: np.ndarray, ground_depth_m: np.ndarray, inverse: bool = False,
                          rows_fraction: float = 0.3) -> np.ndarray:
    """Metres from a relative depth map, calibrated on this frame against the ground plane.

    Without a measured calibration, the bottom ``rows_fraction`` of the image
    (mostly ground just ahead of the drone, whose depth the height and pitch
    give) supplies (REV, metres) pairs for the same second-order fit the
    paper uses.  Objects there bias it; a measured calibration is better.
    """
    h = relative.shape[0]
    r0 = int(h * (1 - rows_fraction))
    rev = relative[r0::4, ::4].ravel()
    target = ground_depth_m[r0::4, ::4].ravel()
    ok = np.isfinite(rev) & np.isfinite(target) & (target < 60)
    if ok.sum() < 10 or np.unique(rev[ok]).size < 3:
        return ground_depth_m
    x = 1.0 / np.maximum(rev[ok], 1e-6) if inverse else rev[ok]
    calib = fit_depth_calibration(x, target[ok])
    full = 1.0 / np.maximum(relative, 1e-6) if inverse else relative
    lo, hi = np.nanpercentile(x, [0, 100])
    # Do not extrapolate the parabola far beyond the fitted range: clamp REV a bit outside it.
    span = hi - lo
    return replace(calib, max_m=100.0).to_metres(np.clip(full, lo - span, hi + 3 * span))


def _separate_vip(vip: Detection, obstacles: list[Detection]) -> tuple[Detection, list[Detection]]:
    """Take the detector's 'person' that is the VIP (it contains the vest) out of the obstacles.

    The VIP then takes that person's box (head to feet, widened to the
    vest), and, if it came with an instance mask (a ``-seg`` model), its
    mask: the paper's VIP mask from instance segmentation.
    """
    vx1, vy1, vx2, vy2 = vip.box
    vcx, vcy = 0.5 * (vx1 + vx2), 0.5 * (vy1 + vy2)
    best, best_overlap = None, 0.0
    for i, d in enumerate(obstacles):
        if d.kind not in ("person", "vip"):
            continue
        x1, y1, x2, y2 = d.box
        if not (x1 <= vcx <= x2 and y1 <= vcy <= y2):
            continue
        inter = max(0.0, min(x2, vx2) - max(x1, vx1)) * max(0.0, min(y2, vy2) - max(y1, vy1))
        overlap = inter / max(1e-6, (vx2 - vx1) * (vy2 - vy1))
        if d.mask is not None and vip.mask is not None and d.mask.shape == vip.mask.shape:
            # With masks, the VIP's person must own the vest's pixels: a passer-by
            # in front of the VIP has a box around the vest but not its pixels.
            overlap = min(overlap, float(d.mask[vip.mask].mean()) if vip.mask.any() else 0.0)
        if overlap > best_overlap:
            best, best_overlap = i, overlap
    if best is None or best_overlap < 0.5:
        return vip, obstacles
    person = obstacles[best]
    # The detector's person box is a better head-to-feet box than the one grown from the vest.
    x1, y1, x2, y2 = person.box
    vip = replace(vip, box=(min(x1, vx1), y1, max(x2, vx2), y2), mask=person.mask if person.mask is not None else vip.mask)
    return vip, [d for i, d in enumerate(obstacles) if i != best]
