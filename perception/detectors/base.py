"""What every detector shares: the interface, COCO-to-obstacle mapping, NMS, missing weights.

Why a tiny protocol: the pipeline swaps Yolo-Fastest, ONNX YOLOv8,
ultralytics and the synthetic ground truth by a config string; each only has
to implement ``detect(frame_bgr) -> list[Detection]``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from perception.types import Detection

DATA_DIR = Path(__file__).resolve().parent.parent / "data"


class ModelFileMissing(FileNotFoundError):
    """A backend's weights are not where it looked; the message says where and how to get them."""

    def __init__(self, path: Path | str, how_to_get: str) -> None:
        super().__init__(f"model file not found: {path} ({how_to_get})")
        self.path = Path(path)


def require_file(path: Path | str, how_to_get: str) -> Path:
    p = Path(path).expanduser()
    if not p.is_file():
        raise ModelFileMissing(p, how_to_get)
    return p


def open_onnx_session(path: Path, what: str, default_size: int) -> tuple[Any, str, tuple[int, int]]:
    """An onnxruntime CPU session, its input's name and (width, height) (``default_size``
    for a dynamic axis).  Why here: every ONNX backend (detector, depth, segmentation)
    needs the same opening and the same message when the 'onnx' extra is missing."""
    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise ImportError(f"{what} needs the 'onnx' extra: pip install onnxruntime") from exc
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    inp = session.get_inputs()[0]
    h, w = inp.shape[2], inp.shape[3]
    return session, inp.name, (int(w) if isinstance(w, int) else default_size, int(h) if isinstance(h, int) else default_size)


class Detector(Protocol):
    """Finds obstacles in one frame."""

    name: str

    def detect(self, frame_bgr: np.ndarray) -> list[Detection]: ...


# COCO class name -> obstacle kind the planner reasons about.  Classes not
# listed are not obstacles for a pedestrian (e.g. "tie", "cell phone").
COCO_TO_KIND: dict[str, str] = {
    "person": "person",
    "bicycle": "bicycle",
    "motorbike": "motorcycle",
    "motorcycle": "motorcycle",
    "car": "car",
    "bus": "car",
    "truck": "car",
    "train": "car",
    "fire hydrant": "street furniture",
    "stop sign": "street furniture",
    "parking meter": "street furniture",
    "bench": "street furniture",
    "chair": "street furniture",
    "potted plant": "street furniture",
    "pottedplant": "street furniture",
    "suitcase": "object",
    "umbrella": "object",
    "dog": "animal",
    "cat": "animal",
    "horse": "animal",
    "cow": "animal",
    "sheep": "animal",
    "bird": "animal",
}


def coco_kind(class_name: str) -> str | None:
    """Obstacle kind of a COCO class name, or None if it is no obstacle."""
    return COCO_TO_KIND.get(class_name.strip().lower())


def load_names(path: Path) -> list[str]:
    return [line.strip() for line in path.read_text().splitlines() if line.strip()]


def nms_xyxy(boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray, score_threshold: float,
             iou_threshold: float) -> np.ndarray:
    """Class-aware non-maximum suppression; indices of kept boxes, best first.

    Uses OpenCV's ``NMSBoxesBatched`` (boxes as x, y, w, h).
    """
    if len(boxes) == 0:
        return np.zeros(0, dtype=int)
    xywh = np.column_stack([boxes[:, 0], boxes[:, 1], boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]])
    keep = cv2.dnn.NMSBoxesBatched(xywh.tolist(), scores.astype(float).tolist(), class_ids.astype(int).tolist(),
                                   score_threshold, iou_threshold)
    keep = np.asarray(keep, dtype=int).reshape(-1)
    return keep[np.argsort(-scores[keep])]


def letterbox(frame_bgr: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Resize keeping aspect ratio and pad to ``size`` (w, h) with grey, as YOLOv8 exports expect.

    Returns the image, the scale and the (x, y) padding, to map boxes back.
    """
    h, w = frame_bgr.shape[:2]
    tw, th = size
    scale = min(tw / w, th / h)
    nw, nh = int(round(w * scale)), int(round(h * scale))
    resized = cv2.resize(frame_bgr, (nw, nh), interpolation=cv2.INTER_LINEAR)
    pad_x, pad_y = (tw - nw) / 2.0, (th - nh) / 2.0
    out = np.full((th, tw, 3), 114, dtype=np.uint8)
    top, left = int(round(pad_y - 0.1)), int(round(pad_x - 0.1))
    out[top:top + nh, left:left + nw] = resized
    return out, scale, (float(left), float(top))
