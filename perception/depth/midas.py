"""MiDaS (the paper's depth network) exported to ONNX, run by onnxruntime.

MiDaS predicts relative *inverse* depth (larger = nearer); the paper maps it
to metres with a second-order polynomial, which ``DepthCalibration`` is.
Get an ONNX export from the isl-org/MiDaS releases (e.g.
``midas_v21_small_256.onnx``) and pass ``--depth midas:PATH``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from perception.depth.calibration import DepthCalibration
from perception.detectors.base import open_onnx_session, require_file

HOW_TO_GET = "download an ONNX export from https://github.com/isl-org/MiDaS/releases yourself and pass --depth midas:PATH"
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


class MidasOnnxDepth:
    """Relative inverse depth at the frame's size; metres with a calibration."""

    name = "midas"

    def __init__(self, model_path: Path | str, calibration: DepthCalibration | None = None) -> None:
        path = require_file(model_path, HOW_TO_GET)
        self.session, self._input_name, self.input_size = open_onnx_session(path, "MiDaS ONNX", 256)
        self.calibration = calibration

    def relative(self, frame_bgr: np.ndarray) -> np.ndarray:
        rgb = cv2.cvtColor(cv2.resize(frame_bgr, self.input_size, interpolation=cv2.INTER_CUBIC), cv2.COLOR_BGR2RGB)
        x = ((rgb.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)[None]
        out = np.asarray(self.session.run(None, {self._input_name: np.ascontiguousarray(x)})[0], dtype=np.float32)
        out = out.reshape(out.shape[-2], out.shape[-1])
        h, w = frame_bgr.shape[:2]
        return cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)

    def depth(self, frame_bgr: np.ndarray) -> np.ndarray:
        if self.calibration is None:
            raise ValueError("MiDaS gives relative inverse depth; metres need a calibration (buddydrone calibrate-depth)")
        return self.calibration.to_metres(self.relative(frame_bgr))


class MidasTorchHubDepth:
    """MiDaS through ``torch.hub`` from a local clone of isl-org/MiDaS and a local weights file.

    ``pretrained=False`` and an explicit ``load_state_dict`` keep torch hub
    from downloading anything: the clone and the ``.pt`` file must already be
    on disk.  Needs torch (``pip install torch==2.13.0``) and the clone's
    own requirements (timm for the larger models).
    """

    name = "midas-hub"

    def __init__(self, repo_dir: Path | str, weights_path: Path | str, model_type: str = "MiDaS_small",
                 calibration: DepthCalibration | None = None) -> None:
        repo = Path(repo_dir).expanduser()
        require_file(repo / "hubconf.py", "clone https://github.com/isl-org/MiDaS and pass --depth midas-hub:CLONE,WEIGHTS")
        weights = require_file(weights_path, HOW_TO_GET)
        try:
            import torch
        except ImportError as exc:
            raise ImportError("MiDaS through torch hub needs torch: pip install torch==2.13.0") from exc
        self._torch = torch
        self.model = torch.hub.load(str(repo), model_type, source="local", pretrained=False)
        self.model.load_state_dict(torch.load(str(weights), map_location="cpu"))
        self.model.eval()
        transforms = torch.hub.load(str(repo), "transforms", source="local")
        self.transform = transforms.small_transform if model_type == "MiDaS_small" else transforms.dpt_transform
        self.calibration = calibration

    def relative(self, frame_bgr: np.ndarray) -> np.ndarray:
        rgb = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB)
        with self._torch.no_grad():
            prediction = self.model(self.transform(rgb))
            prediction = self._torch.nn.functional.interpolate(
                prediction.unsqueeze(1), size=rgb.shape[:2], mode="bicubic", align_corners=False
            ).squeeze()
        return prediction.cpu().numpy().astype(np.float32)

    def depth(self, frame_bgr: np.ndarray) -> np.ndarray:
        if self.calibration is None:
            raise ValueError("MiDaS gives relative inverse depth; metres need a calibration (buddydrone calibrate-depth)")
        return self.calibration.to_metres(self.relative(frame_bgr))
