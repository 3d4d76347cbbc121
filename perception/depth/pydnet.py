"""mobile-PyDNet (pruned 35 %) through the LiteRT interpreter: a real 2 MB depth network.

Input 1x3x192x640 float32 NCHW, RGB in [0, 1]; output 1x1x96x320 relative
depth where lower means nearer (trained self-supervised on KITTI).  The
``litert`` extra (``ai-edge-litert``) provides the interpreter; OpenCV and
onnxruntime cannot read this model.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from perception.depth.calibration import DepthCalibration
from perception.detectors.base import DATA_DIR, require_file

HOW_TO_GET = ("it ships in perception/data/depth; a copy is in zshn25/Pydnet-Pytorch at commit "
              "c541e37d1280b3e33a751e7c5baebce6912d2306")


class PydnetDepth:
    """Relative depth per pixel at the frame's size; metric with a ``DepthCalibration``."""

    name = "pydnet"

    def __init__(self, model_path: Path | str | None = None, calibration: DepthCalibration | None = None, threads: int = 2) -> None:
        path = require_file(model_path or DATA_DIR / "depth" / "mobile_pydnet_pruned35.tflite", HOW_TO_GET)
        try:
            from ai_edge_litert.interpreter import Interpreter
        except ImportError as exc:
            raise ImportError("the PyDNet depth model needs the 'litert' extra: pip install ai-edge-litert") from exc
        self.interpreter = Interpreter(model_path=str(path), num_threads=threads)
        self.interpreter.allocate_tensors()
        self._in = self.interpreter.get_input_details()[0]
        self._out = self.interpreter.get_output_details()[0]
        _, _, self.input_h, self.input_w = (int(v) for v in self._in["shape"])
        self.calibration = calibration

    def relative(self, frame_bgr: np.ndarray) -> np.ndarray:
        """The network's relative depth (lower = nearer), resized to the frame."""
        rgb = cv2.cvtColor(cv2.resize(frame_bgr, (self.input_w, self.input_h), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
        blob = (rgb.astype(np.float32) / 255.0).transpose(2, 0, 1)[None]
        self.interpreter.set_tensor(self._in["index"], np.ascontiguousarray(blob))
        self.interpreter.invoke()
        out = self.interpreter.get_tensor(self._out["index"])[0, 0]
        h, w = frame_bgr.shape[:2]
        return cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)

    def depth(self, frame_bgr: np.ndarray) -> np.ndarray:
        if self.calibration is None:
            raise ValueError("PyDNet gives relative depth; metres need a calibration (buddydrone calibrate-depth)")
        return self.calibration.to_metres(self.relative(frame_bgr))
