"""Depth backends: each turns a frame into metric depth (camera z, metres).

* ``GroundPlaneDepth``: flat ground from the drone's height and camera pitch; needs no model.
* ``PydnetDepth``: the tiny mobile-PyDNet (LiteRT runtime, 'litert' extra).
* ``MidasOnnxDepth``: MiDaS exported to ONNX ('onnx' extra).
The learned ones give relative values (REV) that ``DepthCalibration`` maps to metres.
"""

from perception.depth.calibration import DepthCalibration, fit_depth_calibration
from perception.depth.ground_plane import GroundPlaneDepth

__all__ = ["DepthCalibration", "GroundPlaneDepth", "fit_depth_calibration"]
