"""YOLOv8/YOLO11 ``.pt`` weights through the ``ultralytics`` package (optional extra).

Why keep it: a user who retrained YOLOv8 for the hazard vest (as the paper
did) or wants segmentation masks (``-seg`` models, used for the VIP and
road masks) has ``.pt`` weights; ultralytics runs them directly.  It pulls in
torch, so it is never needed by the default install.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from perception.detectors.base import coco_kind, require_file
from perception.types import Detection

HOW_TO_GET = ("download e.g. yolov8n.pt from https://github.com/ultralytics/assets/releases yourself "
              "(nothing downloads at run time) and pass --detector ultralytics:PATH")


class UltralyticsDetector:
    """Runs an ultralytics model; ``-seg`` models also fill ``Detection.mask``."""

    def __init__(self, weights_path: Path | str, score_threshold: float = 0.25, iou_threshold: float = 0.45,
                 keep_all_classes: bool = False, vip_class_names: tuple[str, ...] = ("vip", "hazard vest", "vest")) -> None:
        path = require_file(weights_path, HOW_TO_GET)
        try:
            from ultralytics import YOLO
        except ImportError as exc:
            raise ImportError("the ultralytics detector needs the 'ultralytics' extra: pip install ultralytics") from exc
        self.name = f"ultralytics:{path.name}"
        self.model = YOLO(str(path))
        self.score_threshold = score_threshold
        self.iou_threshold = iou_threshold
        self.keep_all_classes = keep_all_classes
        self.vip_class_names = tuple(n.lower() for n in vip_class_names)

    def detect(self, frame_bgr: np.ndarray) -> list[Detection]:
        result = self.model.predict(frame_bgr, conf=self.score_threshold, iou=self.iou_threshold, verbose=False)[0]
        names = result.names
        boxes = result.boxes
        xyxy = boxes.xyxy.cpu().numpy()
        conf = boxes.conf.cpu().numpy()
        cls = boxes.cls.cpu().numpy().astype(int)
        masks = None
        if getattr(result, "masks", None) is not None:
            import cv2

            # masks.xy: one polygon per instance in the original image's pixels, so the
            # network's letterbox padding is already undone (masks.data is not).
            h, w = frame_bgr.shape[:2]
            masks = []
            for polygon in result.masks.xy:
                canvas = np.zeros((h, w), dtype=np.uint8)
                if len(polygon) >= 3:
                    cv2.fillPoly(canvas, [np.round(polygon).astype(np.int32)], 1)
                masks.append(canvas > 0)
        out = []
        for i, (box, score, cid) in enumerate(zip(xyxy, conf, cls)):
            name = str(names[int(cid)])
            kind = "vip" if name.lower() in self.vip_class_names else coco_kind(name)
            if kind is None and not self.keep_all_classes:
                continue
            out.append(Detection(kind or name, tuple(float(v) for v in box), float(score), name,
                                 mask=None if masks is None else masks[i]))
        return out
