"""Walkable-surface masks from a semantic segmentation network exported to ONNX.

Why: Algorithm 3 needs to know which pixels are the surface the VIP walks
on (the paper uses Detectron2's panoptic "road"/"pavement" classes).  Any
semantic model with an output of per-class scores (1, C, h, w) works: e.g.
a Cityscapes model, whose class 1 is "sidewalk".  ``walkable_classes``
names the class ids that count as walkable.  In simulation the synthetic
camera's labels stand in (``sitl.ground_truth.walkable_mask``).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from perception.detectors.base import open_onnx_session, require_file

HOW_TO_GET = "export a semantic segmentation model (output 1 x C x h x w class scores) to ONNX and pass --segmentation onnx-seg:PATH"
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


class OnnxSemanticSegmenter:
    """Per-pixel argmax of an ONNX model's class scores; ``normalise`` applies ImageNet mean/std."""

    name = "onnx-seg"

    def __init__(self, model_path: Path | str, walkable_classes: tuple[int, ...] = (1,), normalise: bool = True) -> None:
        path = require_file(model_path, HOW_TO_GET)
        self.session, self._input_name, self.input_size = open_onnx_session(path, "ONNX segmentation", 512)
        self.walkable_classes = np.array(walkable_classes, dtype=int)
        self.normalise = normalise

    def class_map(self, frame_bgr: np.ndarray) -> np.ndarray:
        """Class id per pixel, at the frame's size."""
        rgb = cv2.cvtColor(cv2.resize(frame_bgr, self.input_size, interpolation=cv2.INTER_LINEAR), cv2.COLOR_BGR2RGB)
        x = rgb.astype(np.float32) / 255.0
        if self.normalise:
            x = (x - IMAGENET_MEAN) / IMAGENET_STD
        scores = self.session.run(None, {self._input_name: np.ascontiguousarray(x.transpose(2, 0, 1)[None])})[0]
        classes = np.argmax(np.asarray(scores)[0], axis=0).astype(np.uint8)
        h, w = frame_bgr.shape[:2]
        return cv2.resize(classes, (w, h), interpolation=cv2.INTER_NEAREST)

    def walkable_mask(self, frame_bgr: np.ndarray) -> np.ndarray:
        return np.isin(self.class_map(frame_bgr), self.walkable_classes)
