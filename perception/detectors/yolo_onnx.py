"""YOLOv8/YOLO11 exported to ONNX, run by onnxruntime (or OpenCV DNN), with our own decoding.

Why our own decoding: an exported YOLOv8 detection head is one tensor of
shape (1, 4 + nc, N): per anchor the box centre, width and height in input
pixels, then nc class scores (already sigmoid, no objectness), and no NMS.
Decoding it is a transpose, an argmax, a threshold and class-aware NMS, so
we own those few lines instead of depending on ultralytics at run time.

The ``onnx`` extra provides onnxruntime; ``runtime="opencv"`` uses
``cv2.dnn.readNetFromONNX`` instead (no extra needed, fewer ops supported).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from perception.detectors.base import coco_kind, letterbox, nms_xyxy, open_onnx_session, require_file
from perception.types import Detection

HOW_TO_GET = ("export one with ultralytics: `yolo export model=yolov8n.pt format=onnx` "
              "and pass its path as --detector onnx:PATH")

COCO80 = (
    "person bicycle car motorcycle airplane bus train truck boat traffic_light fire_hydrant stop_sign parking_meter bench "
    "bird cat dog horse sheep cow elephant bear zebra giraffe backpack umbrella handbag tie suitcase frisbee skis snowboard "
    "sports_ball kite baseball_bat baseball_glove skateboard surfboard tennis_racket bottle wine_glass cup fork knife spoon "
    "bowl banana apple sandwich orange broccoli carrot hot_dog pizza donut cake chair couch potted_plant bed dining_table "
    "toilet tv laptop mouse remote keyboard cell_phone microwave oven toaster sink refrigerator book clock vase scissors "
    "teddy_bear hair_drier toothbrush"
).replace("_", "\0").split()
COCO80 = tuple(n.replace("\0", " ") for n in COCO80)


def decode_yolov8(output: np.ndarray, score_threshold: float = 0.25, iou_threshold: float = 0.45,
                  max_detections: int = 300) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decode a YOLOv8 head (1, 4 + nc, N) into boxes (K, 4) xyxy, scores (K,), class ids (K,).

    Boxes are in the network's input pixels; NMS is per class.
    """
    out = np.asarray(output, dtype=np.float32)
    if out.ndim == 3:
        if out.shape[0] != 1:
            raise ValueError(f"expected batch size 1, got output shape {out.shape}")
        out = out[0]
    if out.ndim != 2 or out.shape[0] < 5:
        raise ValueError(f"expected a (1, 4+nc, N) YOLOv8 output, got shape {np.shape(output)}")
    preds = out.T  # (N, 4 + nc)
    class_scores = preds[:, 4:]
    class_ids = np.argmax(class_scores, axis=1)
    scores = class_scores[np.arange(len(preds)), class_ids]
    keep = scores >= score_threshold
    preds, class_ids, scores = preds[keep], class_ids[keep], scores[keep]
    cx, cy, w, h = preds[:, 0], preds[:, 1], preds[:, 2], preds[:, 3]
    boxes = np.column_stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
    kept = nms_xyxy(boxes, scores, class_ids, score_threshold, iou_threshold)[:max_detections]
    return boxes[kept], scores[kept], class_ids[kept]


class YoloOnnxDetector:
    """A YOLOv8-layout ONNX detector; class names default to COCO's 80."""

    def __init__(self, model_path: Path | str, class_names: tuple[str, ...] | list[str] = COCO80, runtime: str = "onnxruntime",
                 score_threshold: float = 0.25, iou_threshold: float = 0.45, keep_all_classes: bool = False) -> None:
        path = require_file(model_path, HOW_TO_GET)
        self.name = f"onnx:{path.name}"
        self.class_names = tuple(class_names)
        self.score_threshold = score_threshold
        self.iou_threshold = iou_threshold
        self.keep_all_classes = keep_all_classes
        self.runtime = runtime
        if runtime == "onnxruntime":
            self._session, self._input_name, self.input_size = open_onnx_session(path, "the ONNX detector", 640)
        elif runtime == "opencv":
            import cv2

            self._net = cv2.dnn.readNetFromONNX(str(path))
            self.input_size = (640, 640)
        else:
            raise ValueError(f"runtime must be 'onnxruntime' or 'opencv', got {runtime!r}")

    def infer(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, float, tuple[float, float]]:
        """Raw network output plus the letterbox scale and padding."""
        image, scale, pad = letterbox(frame_bgr, self.input_size)
        blob = image[:, :, ::-1].transpose(2, 0, 1)[None].astype(np.float32) / 255.0
        if self.runtime == "onnxruntime":
            output = self._session.run(None, {self._input_name: np.ascontiguousarray(blob)})[0]
        else:
            self._net.setInput(np.ascontiguousarray(blob))
            output = self._net.forward()
        return output, scale, pad

    def detect(self, frame_bgr: np.ndarray) -> list[Detection]:
        output, scale, (pad_x, pad_y) = self.infer(frame_bgr)
        boxes, scores, class_ids = decode_yolov8(output, self.score_threshold, self.iou_threshold)
        h, w = frame_bgr.shape[:2]
        boxes = (boxes - np.array([pad_x, pad_y, pad_x, pad_y])) / scale
        boxes = np.clip(boxes, 0, [w, h, w, h])
        out = []
        for box, score, cid in zip(boxes, scores, class_ids):
            name = self.class_names[int(cid)] if int(cid) < len(self.class_names) else str(int(cid))
            kind = coco_kind(name)
            if kind is None and not self.keep_all_classes:
                continue
            out.append(Detection(kind or name, tuple(float(v) for v in box), float(score), name))
        return out
