"""The ONNX depth (MiDaS layout) and segmentation backends, on tiny ONNX models built here."""

from __future__ import annotations

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
from onnx import TensorProto, helper  # noqa: E402


def save_model(path, nodes, inputs, outputs):
    graph = helper.make_graph(nodes, "tiny", inputs, outputs)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return path


def test_midas_layout_model_gives_a_frame_sized_map_and_metres_with_calibration(tmp_path):
    from perception.depth.calibration import DepthCalibration
    from perception.depth.midas import MidasOnnxDepth

    # "Inverse depth" = mean over colour channels: brighter = nearer.
    path = save_model(
        tmp_path / "midas_tiny.onnx",
        [helper.make_node("ReduceMean", ["x"], ["y"], axes=[1], keepdims=0)],
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 32, 32])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 32, 32])],
    )
    frame = np.zeros((48, 64, 3), dtype=np.uint8)
    frame[24:] = 220  # bright bottom half
    midas = MidasOnnxDepth(path, DepthCalibration((0.0, -2.0, 10.0)))
    rel = midas.relative(frame)
    assert rel.shape == (48, 64)
    assert rel[40].mean() > rel[5].mean()
    metres = midas.depth(frame)
    assert metres[40].mean() < metres[5].mean()
    with pytest.raises(ValueError):
        MidasOnnxDepth(path).depth(frame)


def test_onnx_segmentation_walkable_class_mask(tmp_path):
    from perception.segmentation import OnnxSemanticSegmenter

    # Class scores = the RGB channels themselves: class 1 (green) wins on green pixels.
    path = save_model(
        tmp_path / "seg_tiny.onnx",
        [helper.make_node("Identity", ["x"], ["scores"])],
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 40, 40])],
        [helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, 3, 40, 40])],
    )
    frame = np.zeros((80, 120, 3), dtype=np.uint8)
    frame[:, :60] = (0, 200, 0)  # BGR green on the left: walkable
    frame[:, 60:] = (0, 0, 200)  # red on the right
    seg = OnnxSemanticSegmenter(path, walkable_classes=(1,), normalise=False)
    mask = seg.walkable_mask(frame)
    assert mask.shape == (80, 120)
    assert mask[:, :55].all() and not mask[:, 65:].any()


def test_missing_onnx_files_name_the_path(tmp_path):
    from perception.depth.midas import MidasOnnxDepth
    from perception.detectors.base import ModelFileMissing
    from perception.segmentation import OnnxSemanticSegmenter

    for cls in (MidasOnnxDepth, OnnxSemanticSegmenter):
        with pytest.raises(ModelFileMissing, match="nothing.onnx"):
            cls(tmp_path / "nothing.onnx")
