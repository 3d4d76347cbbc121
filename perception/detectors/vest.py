"""The VIP detector: the fluorescent hazard vest by HSV colour segmentation, no weights.

Why colour: the paper retrains YOLOv8 to find a VIP in a hazard vest; the
vest is chosen precisely because its fluorescent yellow-green (or orange) is
rare in street scenes.  Thresholding hue and saturation finds it without a
model, and hue and saturation do not change when the light gets brighter or
dimmer; only the value (V) floor limits how dark it may get.

Stated robustness: with the default thresholds the vest is found under a
global brightness scaling of 0.5x to 1.6x of nominal daylight (the tests
render it at 0.5, 1.0 and 1.6), with Gaussian pixel noise up to sigma 8.
Below about 0.4x the vest's V falls under ``min_value`` and it is lost.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perception.types import Detection


@dataclass(frozen=True)
class VestColourRange:
    """One fluorescent colour as OpenCV HSV bounds (H in 0-179, S and V in 0-255)."""

    name: str
    hue_min: int
    hue_max: int
    min_saturation: int = 150
    min_value: int = 70


FLUORESCENT_YELLOW = VestColourRange("fluorescent yellow-green", 24, 42)
FLUORESCENT_ORANGE = VestColourRange("fluorescent orange", 4, 18, min_saturation=190, min_value=110)


class HazardVestDetector:
    """Finds the largest fluorescent blob and reports it as the VIP.

    By default only fluorescent yellow-green counts: orange also matches
    warm lamps and skin in shade (it fired on a ceiling light in a test
    photo), so add ``FLUORESCENT_ORANGE`` to ``colours`` only for orange vests.

    ``min_area_fraction`` of the image rejects specks (a yellow sign far
    away).  The score is the fraction of the blob's box filled by vest
    pixels (a vest is compact; a thin yellow line is not).
    """

    name = "hazard-vest"

    def __init__(self, colours: tuple[VestColourRange, ...] = (FLUORESCENT_YELLOW,),
                 min_area_fraction: float = 0.0004, min_fill: float = 0.25) -> None:
        self.colours = colours
        self.min_area_fraction = min_area_fraction
        self.min_fill = min_fill
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))

    def vest_mask(self, frame_bgr: np.ndarray) -> np.ndarray:
        """Boolean mask of vest-coloured pixels."""
        hsv = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2HSV)
        mask = np.zeros(frame_bgr.shape[:2], dtype=np.uint8)
        for c in self.colours:
            lo = np.array([c.hue_min, c.min_saturation, c.min_value], dtype=np.uint8)
            hi = np.array([c.hue_max, 255, 255], dtype=np.uint8)
            mask |= cv2.inRange(hsv, lo, hi)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel)
        return mask > 0

    def detect(self, frame_bgr: np.ndarray) -> list[Detection]:
        """The VIP's vest as at most one detection (kind ``vip``), with its mask."""
        mask = self.vest_mask(frame_bgr)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        if count <= 1:
            return []
        min_area = self.min_area_fraction * mask.size
        best = None
        for i in range(1, count):
            x, y, w, h, area = stats[i]
            fill = area / float(w * h)
            if area < min_area or fill < self.min_fill:
                continue
            if best is None or area > stats[best][4]:
                best = i
        if best is None:
            return []
        x, y, w, h, area = stats[best]
        fill = area / float(w * h)
        return [Detection("vip", (float(x), float(y), float(x + w), float(y + h)), float(min(1.0, 0.5 + fill / 2)),
                          "hazard vest", mask=labels == best)]
