"""Multi-object tracking (ByteTrack) and per-obstacle approach rates.

Why a library: ByteTrack's two-stage association (high- then low-confidence
detections against Kalman-predicted tracks) is subtle to get right, and
Roboflow's ``trackers`` package (the home of ``supervision``'s ByteTrack
since supervision 0.27) is maintained and tested.  We wrap it so the rest of
perception sees only our ``Detection`` with ``track_id`` filled in.

Install note: ``trackers`` declares ``opencv-python``, which would clash with
the ``opencv-python-headless`` we depend on (both provide ``cv2``).  Install
it with ``pip install --no-deps trackers`` after its other requirements (see
docs/perception.md); it imports and runs with the headless build.

The VIP gets a tracker of its own: their id must stay stable through short
occlusions (a pedestrian walking between drone and VIP), and while the
vest is hidden the tracker's Kalman prediction stands in for a few frames
(``VipTracker``), as the paper uses tracking to "predict the bounding box
coordinates even if there are missed detections".
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from perception.types import Detection


def _require_trackers():
    try:
        import supervision as sv
        from trackers import ByteTrackTracker
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "ByteTrack needs the 'track' extra: pip install 'supervision>=0.27' rich pydeprecate scipy "
            "&& pip install --no-deps 'trackers>=2.6' (" + str(exc) + ")"
        ) from exc
    return sv, ByteTrackTracker


def tracking_available() -> bool:
    try:
        _require_trackers()
    except ImportError:
        return False
    return True


class ByteTrackAdapter:
    """ByteTrack over our detections.

    ``lost_track_buffer_frames`` is how many frames (at ``frame_rate``) a
    lost track is kept for re-association; the default 30 rides out
    occlusions of a second at 30 fps.
    """

    def __init__(self, frame_rate: float = 30.0, lost_track_buffer_frames: int = 30,
                 track_activation_threshold: float = 0.25, high_conf_det_threshold: float = 0.5,
                 minimum_consecutive_frames: int = 1, minimum_iou_threshold: float = 0.1) -> None:
        sv, byte_track = _require_trackers()
        self._sv = sv
        # trackers counts the buffer in 30 fps frames; convert ours.
        self._tracker = byte_track(
            lost_track_buffer=max(0, int(round(lost_track_buffer_frames * 30.0 / frame_rate))),
            frame_rate=frame_rate,
            track_activation_threshold=track_activation_threshold,
            minimum_consecutive_frames=minimum_consecutive_frames,
            minimum_iou_threshold=minimum_iou_threshold,
            high_conf_det_threshold=high_conf_det_threshold,
        )

    def update(self, detections: list[Detection], time_s: float | None = None) -> list[Detection]:
        """Detections of this frame, each with ``track_id`` (None while a track is not yet confirmed)."""
        sv = self._sv
        if detections:
            dets = sv.Detections(
                xyxy=np.array([d.box for d in detections], dtype=float),
                confidence=np.array([d.score for d in detections], dtype=float),
                class_id=np.zeros(len(detections), dtype=int),
                data={"index": np.arange(len(detections))},
            )
        else:
            dets = sv.Detections.empty()
        out = self._tracker.update(dets, timestamp=time_s)
        tracked: list[Detection] = [replace(d, track_id=None) for d in detections]
        if len(out):
            for index, track_id in zip(out.data["index"], out.tracker_id):
                tracked[int(index)].track_id = None if int(track_id) < 0 else int(track_id)
        return tracked

    def predicted_boxes(self) -> dict[int, tuple[float, float, float, float]]:
        """Kalman-predicted boxes of the live tracks, by track id."""
        return {int(t.tracker_id): tuple(float(v) for v in t.get_state_bbox()) for t in self._tracker.tracks if t.tracker_id >= 0}


class VipTracker:
    """Keeps one VIP id and box through short losses of the vest detection.

    When the vest is not seen, the last VIP track's Kalman prediction is
    returned (score 0, same id) for up to ``coast_frames`` frames.
    """

    def __init__(self, frame_rate: float = 30.0, coast_frames: int = 10) -> None:
        self._bt = ByteTrackAdapter(frame_rate, lost_track_buffer_frames=max(coast_frames, 30),
                                    track_activation_threshold=0.2, high_conf_det_threshold=0.3)
        self.coast_frames = coast_frames
        self.vip_id: int | None = None
        self._missed = 0
        self._last: Detection | None = None
        self._track_key: int = -1  # ByteTrack's own id of the VIP's current track

    def update(self, candidate: Detection | None, time_s: float | None = None) -> Detection | None:
        tracked = self._bt.update([candidate] if candidate is not None else [], time_s)
        if tracked:
            vip = tracked[0]
            if vip.track_id is not None:
                self._track_key = vip.track_id
            if vip.track_id is not None and self.vip_id is None:
                self.vip_id = vip.track_id
            # Report one stable id: the first the VIP got.
            if self.vip_id is not None:
                vip.track_id = self.vip_id
            self._missed = 0
            self._last = vip
            return vip
        self._missed += 1
        if self._last is None or self._missed > self.coast_frames:
            return None
        # Coast: the last box, moved with the Kalman prediction's centre.  The
        # predicted corners alone can cross over (a box shrinking under a
        # partial occlusion extrapolates into a negative width), the centre cannot.
        predicted = self._bt.predicted_boxes().get(self._track_key)
        x1, y1, x2, y2 = self._last.box
        if predicted is not None and all(np.isfinite(predicted)):
            dx = 0.5 * (predicted[0] + predicted[2]) - 0.5 * (x1 + x2)
            dy = 0.5 * (predicted[1] + predicted[3]) - 0.5 * (y1 + y2)
            limit = max(x2 - x1, y2 - y1)
            dx, dy = float(np.clip(dx, -limit, limit)), float(np.clip(dy, -limit, limit))
            x1, y1, x2, y2 = x1 + dx, y1 + dy, x2 + dx, y2 + dy
        return replace(self._last, box=(x1, y1, x2, y2), score=0.0, mask=None)


class ApproachRateEstimator:
    """Rate (m/s) at which each tracked obstacle closes on the VIP; positive = approaching.

    Exponential smoothing of finite differences of distance over time: the
    depth of a monocular model is noisy, a raw difference would jump.
    """

    def __init__(self, smoothing: float = 0.5) -> None:
        if not 0.0 <= smoothing < 1.0:
            raise ValueError("smoothing must be in [0, 1)")
        self.smoothing = smoothing
        self._last: dict[int, tuple[float, float]] = {}
        self._rate: dict[int, float] = {}

    def update(self, track_id: int, distance_m: float, time_s: float) -> float | None:
        prev = self._last.get(track_id)
        self._last[track_id] = (distance_m, time_s)
        if prev is None or not (time_s > prev[1]) or not math.isfinite(distance_m):
            return self._rate.get(track_id)
        raw = -(distance_m - prev[0]) / (time_s - prev[1])
        old = self._rate.get(track_id)
        rate = raw if old is None else self.smoothing * old + (1 - self.smoothing) * raw
        self._rate[track_id] = rate
        return rate

    def prune(self, time_s: float, max_age_s: float = 2.0) -> None:
        """Forget tracks not updated for ``max_age_s`` (their ids will not come back)."""
        for key in [k for k, (_, t) in self._last.items() if time_s - t > max_age_s]:
            self._last.pop(key, None)
            self._rate.pop(key, None)
