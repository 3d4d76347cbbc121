"""The synthetic camera's ground truth as perception reads it (``perception.types.SimulatedFrame``).

Why: in simulation the "segmentation camera" and "depth camera" of a
simulator replace Detectron2 and MiDaS, so the planner can be tested on
exact inputs; the same frames also feed the real colour-based VIP detector.
The obstacle "detector" here reports what a COCO detector could see: the
classes in ``detect_labels`` (by default cars, people and barriers, but not
trees, as in the paper's scenario 1).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from perception.types import Detection
from sitl.world import LABEL_KIND, Label

if TYPE_CHECKING:  # sitl.camera's frames call in here
    from sitl.camera import CameraFrame

DEFAULT_DETECT_LABELS = (Label.CAR, Label.PERSON, Label.BARRIER)


class GroundTruthDetector:
    """Boxes and masks of visible instances, like a perfect detector with instance segmentation."""

    name = "synthetic"

    def __init__(self, detect_labels: tuple[Label, ...] = DEFAULT_DETECT_LABELS, min_pixels: int = 30) -> None:
        self.detect_labels = tuple(detect_labels)
        self.min_pixels = min_pixels

    def detect_frame(self, frame: CameraFrame) -> list[Detection]:
        out = []
        for instance_id in frame.rects:
            obj = frame.objects[instance_id - 1]
            if obj.label not in self.detect_labels:
                continue
            box = frame.instance_box(instance_id, self.min_pixels)
            if box is None:
                continue
            x1, y1, x2, y2 = box
            mask = np.zeros(frame.instances.shape, dtype=bool)
            mask[y1:y2, x1:x2] = frame.instances[y1:y2, x1:x2] == instance_id
            kind = LABEL_KIND.get(obj.label, obj.label.name.lower())
            out.append(Detection(kind, (float(x1), float(y1), float(x2), float(y2)), 1.0, obj.name or kind, mask=mask))
        return out

    def vip(self, frame: CameraFrame) -> Detection | None:
        """The VIP's ground-truth box and mask (for tests of the vest detector)."""
        if not frame.vip_instance:
            return None
        box = frame.instance_box(frame.vip_instance)
        if box is None:
            return None
        return Detection("vip", tuple(float(v) for v in box), 1.0, "vip", mask=frame.instance_mask(frame.vip_instance))


def walkable_mask(frame: CameraFrame, vip: Detection | None) -> np.ndarray:
    """The surface the VIP walks on (the paper's "road" segment): footpath, or road if they stand on it.

    The class under the VIP's feet decides; without a VIP, the footpath.
    """
    surface = Label.FOOTPATH
    if vip is not None:
        x1, _, x2, y2 = vip.box
        h, w = frame.labels.shape
        u = int(np.clip(0.5 * (x1 + x2), 0, w - 1))
        v0 = int(np.clip(y2 - 10, 0, h - 1))
        # Look a little above and below the box's bottom edge (the box may end short of the feet).
        patch = frame.labels[v0 : min(h, v0 + 40), max(0, u - 4) : u + 5].ravel()
        ground = [int(c) for c in patch if int(c) in (Label.ROAD, Label.FOOTPATH, Label.GRASS)]
        if ground:
            surface = Label(max(set(ground), key=ground.count))
    return frame.labels == surface
