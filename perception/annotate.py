"""Annotated frames in the paper's colours: VIP blue, danger red, warning yellow, heading green.

Why a picture: a decision log says "right"; the frame shows *why* (which
box was red, which partition was free), which is what a person checking the
planner wants to see.
"""

from __future__ import annotations

import cv2
import numpy as np

from perception.local_planner import partition_bounds
from perception.types import Level, LocalDecision, Observation

# BGR
VIP_BLUE = (255, 0, 0)
DANGER_RED = (0, 0, 255)
WARNING_YELLOW = (0, 255, 255)
HEADING_GREEN = (0, 200, 0)
CLEAR_GREY = (160, 160, 160)
EDGE_ORANGE = (0, 140, 255)


def annotate(obs: Observation, decision: LocalDecision) -> np.ndarray:
    """A copy of the frame with partitions, boxes, road-edge boxes, heading and cue text."""
    img = obs.frame_bgr.copy()
    h, w = img.shape[:2]
    bounds = partition_bounds(w, len(decision.partition_mean_depth_m) or 3)
    for x0, _ in bounds[1:]:
        cv2.line(img, (int(x0), 0), (int(x0), h - 1), (255, 255, 255), 1, cv2.LINE_AA)
    # H(i) and W_j per partition, the two numbers Algorithm 1 decides on.
    for j, (x0, _) in enumerate(bounds):
        parts = []
        if j < len(decision.partition_mean_depth_m) and np.isfinite(decision.partition_mean_depth_m[j]):
            parts.append(f"H {decision.partition_mean_depth_m[j]:.1f}m")
        if j < len(decision.partition_free_width_m):
            parts.append(f"W {decision.partition_free_width_m[j]:.1f}m")
        _text(img, " ".join(parts), (int(x0) + 6, h - 8), (255, 255, 255))

    if decision.heading is not None:
        x0, x1 = bounds[decision.heading.partition]
        overlay = img.copy()
        cv2.rectangle(overlay, (int(x0) + 2, 2), (int(x1) - 2, h - 3), HEADING_GREEN, -1)
        img = cv2.addWeighted(overlay, 0.18, img, 0.82, 0)
        cv2.rectangle(img, (int(x0) + 2, 2), (int(x1) - 2, h - 3), HEADING_GREEN, 3)
        start = (int(obs.vip.centre_px[0]) if obs.vip else w // 2, h - 12)
        end = (int(start[0] + 80 * np.sin(decision.heading.angle_rad)), int(start[1] - 80 * np.cos(decision.heading.angle_rad)))
        cv2.arrowedLine(img, start, end, HEADING_GREEN, 4, cv2.LINE_AA, tipLength=0.3)

    for a in decision.obstacles:
        colour = {Level.DANGER: DANGER_RED, Level.WARNING: WARNING_YELLOW}.get(a.level, CLEAR_GREY)
        x1, y1, x2, y2 = (int(round(v)) for v in a.detection.box)
        cv2.rectangle(img, (x1, y1), (x2, y2), colour, 2 if a.level is not Level.CLEAR else 1)
        label = f"{a.detection.kind} {a.distance_m:.1f}m" if np.isfinite(a.distance_m) else a.detection.kind
        if a.detection.track_id is not None:
            label = f"#{a.detection.track_id} " + label
        _text(img, label, (x1, max(12, y1 - 4)), colour)

    for e in decision.road_edges:
        x1, y1, x2, y2 = (int(round(v)) for v in e.box)
        cv2.rectangle(img, (x1, y1), (x2, y2), EDGE_ORANGE if e.warning else (255, 255, 255), 2 if e.warning else 1)

    if obs.vip is not None:
        x1, y1, x2, y2 = (int(round(v)) for v in obs.vip.box)
        cv2.rectangle(img, (x1, y1), (x2, y2), VIP_BLUE, 3)
        _text(img, "VIP" + (f" #{obs.vip.track_id}" if obs.vip.track_id is not None else ""), (x1, max(12, y1 - 4)), VIP_BLUE)

    cue = "RE-ROUTE" if decision.reroute else (decision.heading.name.upper() if decision.heading else "?")
    if decision.road_edge_warning:
        cue += "  road edge!"
    _text(img, cue, (10, 28), HEADING_GREEN if not decision.reroute else DANGER_RED, scale=0.9, thickness=2)
    return img


def _text(img: np.ndarray, text: str, origin: tuple[int, int], colour, scale: float = 0.45, thickness: int = 1) -> None:
    cv2.putText(img, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thickness + 2, cv2.LINE_AA)
    cv2.putText(img, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thickness, cv2.LINE_AA)
