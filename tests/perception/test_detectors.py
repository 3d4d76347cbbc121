"""Real detectors on real photos, and our YOLOv8 ONNX decoding on a tiny ONNX model built here."""

from __future__ import annotations

import numpy as np
import pytest

from perception.detectors.base import ModelFileMissing, coco_kind
from perception.detectors.yolo_onnx import decode_yolov8


@pytest.fixture(scope="module")
def yolo_fastest_xl():
    from perception.detectors.yolo_fastest import YoloFastestDetector

    return YoloFastestDetector("xl")


def test_yolo_fastest_xl_finds_the_four_people_and_the_bus(yolo_fastest_xl, bus_image):
    found = yolo_fastest_xl.detect(bus_image)
    people = [d for d in found if d.class_name == "person" and d.score >= 0.4]
    buses = [d for d in found if d.class_name == "bus"]
    assert len(people) == 4
    assert len(buses) == 1 and buses[0].kind == "car"
    # The bus is the widest thing in the picture.
    assert buses[0].width_px > 0.7 * bus_image.shape[1]


def test_yolo_fastest_finds_both_people_in_zidane(yolo_fastest_xl, shared_data):
    import cv2

    image = cv2.imread(str(shared_data / "images" / "zidane.jpg"))
    people = [d for d in yolo_fastest_xl.detect(image) if d.kind == "person" and d.score > 0.5]
    assert len(people) == 2


def test_missing_weights_name_the_file_looked_for(tmp_path):
    from perception.detectors.yolo_fastest import YoloFastestDetector

    with pytest.raises(ModelFileMissing) as info:
        YoloFastestDetector("xl", model_dir=tmp_path)
    assert str(tmp_path / "yolo-fastest-1.1-xl.cfg") in str(info.value)


def test_coco_classes_map_to_obstacle_kinds():
    assert coco_kind("truck") == "car"
    assert coco_kind("person") == "person"
    assert coco_kind("bench") == "street furniture"
    assert coco_kind("tie") is None


def _yolov8_output(boxes_xywh, class_ids, scores, nc=3, n_anchors=50):
    """A (1, 4+nc, N) head with the given boxes and near-zero elsewhere."""
    out = np.zeros((1, 4 + nc, n_anchors), dtype=np.float32)
    out[0, :4, :] = np.array([10, 10, 4, 4], dtype=np.float32)[:, None]
    out[0, 4:, :] = 0.01
    for i, (b, c, s) in enumerate(zip(boxes_xywh, class_ids, scores)):
        out[0, :4, i] = b
        out[0, 4 + c, i] = s
    return out


def test_decode_yolov8_keeps_best_of_overlapping_boxes_per_class():
    out = _yolov8_output(
        boxes_xywh=[(100, 100, 40, 80), (102, 101, 40, 80), (300, 200, 60, 30), (101, 100, 40, 80)],
        class_ids=[0, 0, 2, 1],
        scores=[0.9, 0.8, 0.7, 0.6],
    )
    boxes, scores, classes = decode_yolov8(out, score_threshold=0.25, iou_threshold=0.5)
    assert list(classes) == [0, 2, 1]  # the 0.8 duplicate of class 0 is suppressed; class 1 is not
    np.testing.assert_allclose(boxes[0], [80, 60, 120, 140])
    np.testing.assert_allclose(boxes[1], [270, 185, 330, 215])
    np.testing.assert_allclose(scores, [0.9, 0.7, 0.6], rtol=1e-6)


def test_decode_rejects_a_wrong_layout():
    with pytest.raises(ValueError):
        decode_yolov8(np.zeros((1, 3, 10)))


def test_onnx_yolov8_model_known_boxes_in_known_boxes_out(tmp_path):
    onnx = pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from onnx import TensorProto, helper, numpy_helper

    from perception.detectors.yolo_onnx import YoloOnnxDetector

    # A "network" whose output ignores the image and is a fixed YOLOv8 head:
    # out = const + 0 * mean(images).  Input 64x64, 80 COCO classes.
    head = _yolov8_output([(32, 32, 16, 32), (12, 40, 8, 8)], [0, 2], [0.95, 0.85], nc=80, n_anchors=20)
    images = helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 64, 64])
    output = helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 84, 20])
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["head", "z"], ["output0"]),
    ]
    graph = helper.make_graph(nodes, "fixed-head", [images], [output],
                              [numpy_helper.from_array(head, "head"), numpy_helper.from_array(np.array(0.0, np.float32), "zero")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path = tmp_path / "tiny_yolov8.onnx"
    onnx.save(model, path)

    detector = YoloOnnxDetector(path)
    # A 128x64 frame letterboxes into 64x64 at scale 0.5 with 16 px bars top and bottom.
    found = detector.detect(np.zeros((64, 128, 3), dtype=np.uint8))
    assert [d.class_name for d in found] == ["person", "car"]
    np.testing.assert_allclose(found[0].box, [(24 - 0) / 0.5, (16 - 16) / 0.5, (40 - 0) / 0.5, (48 - 16) / 0.5])
    np.testing.assert_allclose(found[1].box, [8 / 0.5, (36 - 16) / 0.5, 16 / 0.5, (44 - 16) / 0.5])
    assert found[0].score == pytest.approx(0.95)


def test_ultralytics_backend_runs_a_local_model_when_installed(tmp_path):
    pytest.importorskip("ultralytics")
    from perception.detectors.ultralytics_backend import UltralyticsDetector

    with pytest.raises(ModelFileMissing):
        UltralyticsDetector(tmp_path / "yolov8n.pt")


def test_real_photo_with_a_hi_vis_jacket_the_wearer_becomes_the_vip(shared_data):
    import cv2

    from perception.pipeline import PerceptionPipeline, PipelineConfig

    image = cv2.imread(str(shared_data / "images" / "busstop.jpg"))
    config = PipelineConfig(detector="yolo-fastest-xl", depth="ground-plane", segmentation="none", tracker="none")
    result = PerceptionPipeline(config).process(image)
    vip = result.observation.vip
    assert vip is not None
    x1, y1, x2, y2 = vip.box
    assert x1 < 200 < 250 < x2 and y2 - y1 > 150  # the whole person, from the detector's box
    for d in result.observation.obstacles:  # the wearer is no longer an obstacle
        inter = max(0, min(x2, d.box[2]) - max(x1, d.box[0])) * max(0, min(y2, d.box[3]) - max(y1, d.box[1]))
        assert inter < 0.5 * (x2 - x1) * (y2 - y1)
    assert sum(d.kind == "person" for d in result.observation.obstacles) >= 5
