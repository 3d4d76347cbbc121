"""Yolo-Fastest 1.1 (darknet) through OpenCV's DNN module: a real COCO detector on a CPU.

Why this one: at 0.35 M (XL: 0.93 M) parameters it runs in a few
milliseconds on a laptop CPU and ships inside the package (perception/data,
public domain), so ``buddydrone perceive`` works on real footage without a
download.  ``cv2.dnn.readNetFromDarknet`` exists in OpenCV 4.x only.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from perception.detectors.base import DATA_DIR, coco_kind, load_names, nms_xyxy, require_file
from perception.types import Detection

HOW_TO_GET = ("it ships in perception/data/yolo-fastest; a copy is in dog-qiuqiu/Yolo-Fastest "
              "ModelZoo/yolo-fastest-1.1_coco")


class YoloFastestDetector:
    """COCO objects mapped to obstacle kinds; non-obstacle classes are dropped.

    ``variant`` is "xl" (default, more accurate) or "base".  The class score
    reported by OpenCV's region layer is already objectness x class
    probability.
    """

    def __init__(self, variant: str = "xl", model_dir: Path | str | None = None, input_size_px: int = 320,
                 score_threshold: float = 0.25, iou_threshold: float = 0.45, keep_all_classes: bool = False) -> None:
        if variant not in ("xl", "base"):
            raise ValueError(f"variant must be 'xl' or 'base', got {variant!r}")
        folder = Path(model_dir) if model_dir is not None else DATA_DIR / "yolo-fastest"
        stem = "yolo-fastest-1.1-xl" if variant == "xl" else "yolo-fastest-1.1"
        cfg = require_file(folder / f"{stem}.cfg", HOW_TO_GET)
        weights = require_file(folder / f"{stem}.weights", HOW_TO_GET)
        names = require_file(folder / "coco.names", HOW_TO_GET)
        if not hasattr(cv2.dnn, "readNetFromDarknet"):
            raise RuntimeError(f"OpenCV {cv2.__version__} has no readNetFromDarknet; install opencv-python-headless<5")
        self.name = f"yolo-fastest-{variant}"
        self.net = cv2.dnn.readNetFromDarknet(str(cfg), str(weights))
        self.net.setPreferableBackend(cv2.dnn.DNN_BACKEND_OPENCV)
        self.net.setPreferableTarget(cv2.dnn.DNN_TARGET_CPU)
        self.output_names = self.net.getUnconnectedOutLayersNames()
        self.class_names = load_names(names)
        self.input_size_px = input_size_px
        self.score_threshold = score_threshold
        self.iou_threshold = iou_threshold
        self.keep_all_classes = keep_all_classes

    def detect(self, frame_bgr: np.ndarray) -> list[Detection]:
        h, w = frame_bgr.shape[:2]
        blob = cv2.dnn.blobFromImage(frame_bgr, 1 / 255.0, (self.input_size_px, self.input_size_px), swapRB=True, crop=False)
        self.net.setInput(blob)
        rows = np.concatenate([o.reshape(-1, o.shape[-1]) for o in self.net.forward(self.output_names)], axis=0)
        scores_all = rows[:, 5:]
        class_ids = np.argmax(scores_all, axis=1)
        scores = scores_all[np.arange(len(rows)), class_ids]
        keep = scores >= self.score_threshold
        rows, class_ids, scores = rows[keep], class_ids[keep], scores[keep]
        cx, cy, bw, bh = rows[:, 0] * w, rows[:, 1] * h, rows[:, 2] * w, rows[:, 3] * h
        boxes = np.column_stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2])
        boxes = np.clip(boxes, 0, [w, h, w, h])
        out = []
        for i in nms_xyxy(boxes, scores, class_ids, self.score_threshold, self.iou_threshold):
            name = self.class_names[int(class_ids[i])]
            kind = coco_kind(name)
            if kind is None and not self.keep_all_classes:
                continue
            out.append(Detection(kind or name, tuple(float(v) for v in boxes[i]), float(scores[i]), name))
        return out
