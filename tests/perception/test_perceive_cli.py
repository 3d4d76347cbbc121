"""``buddydrone perceive``: real photos, a real GIF, a synthetic scene, and clear errors."""

from __future__ import annotations

import json
import shutil

import cv2
import pytest

from mission.cli import main


def read_jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_perceive_on_a_photo_writes_annotated_png_and_decisions(shared_data, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["perceive", str(shared_data / "images" / "bus.jpg"), "--out", str(out), "--no-progress"]) == 0
    records = read_jsonl(out / "decisions.jsonl")
    assert len(records) == 1
    classes = [d["class"] for d in records[0]["detections"]]
    assert classes.count("person") >= 4 and "bus" in classes
    assert set(records[0]["decision"]) >= {"heading", "reroute", "obstacles", "road_edge_warning", "reasons"}
    annotated = cv2.imread(str(out / "bus_annotated.png"))
    assert annotated is not None and annotated.shape[:2] == (1080, 810)


def test_perceive_on_a_folder_and_the_base_detector(shared_data, tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    for name in ("bus.jpg", "zidane.jpg"):
        shutil.copy(shared_data / "images" / name, folder / name)
    out = tmp_path / "out"
    assert main(["perceive", str(folder), "--detector", "yolo-fastest", "--out", str(out), "--no-progress"]) == 0
    assert len(read_jsonl(out / "decisions.jsonl")) == 2
    assert (out / "zidane_annotated.png").is_file()


def test_perceive_on_the_drone_like_gif_writes_a_video(shared_data, tmp_path):
    out = tmp_path / "out"
    gif = shared_data / "video" / "person-bicycle-car-detection.gif"
    assert main(["perceive", str(gif), "--out", str(out), "--max-frames", "12", "--no-progress"]) == 0
    records = read_jsonl(out / "decisions.jsonl")
    assert len(records) == 12
    assert any(d["kind"] == "person" for r in records for d in r["detections"])
    cap = cv2.VideoCapture(str(out / "annotated.mp4"))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 12


def test_perceive_on_a_synthetic_scenario_tracks_and_decides(tmp_path):
    out = tmp_path / "out"
    assert main(["perceive", "synthetic:parked-cars", "--out", str(out), "--max-frames", "8", "--no-progress"]) == 0
    records = read_jsonl(out / "decisions.jsonl")
    assert [r["decision"]["heading"]["name"] for r in records] == ["right"] * 8
    assert records[-1]["vip"] is not None


@pytest.mark.parametrize(
    "argv,code,needle",
    [
        (["perceive", "no/such/file.jpg"], 3, "source not found: no/such/file.jpg"),
        (["perceive", "synthetic:moon"], 2, "unknown synthetic scenario 'moon'"),
        (["perceive", "synthetic:crowd", "--detector", "onnx:/nowhere/y8.onnx"], 3, "model file not found: /nowhere/y8.onnx"),
        (["perceive", "synthetic:crowd", "--detector", "magic"], 2, "unknown detector 'magic'"),
        (["perceive", "synthetic:crowd", "--height-m", "nan"], 2, "--height-m must be a finite number"),
        (["perceive", "97"], 3, "cannot open camera 97"),
        (["perceive", "synthetic:crowd", "--depth", "midas-hub:/no/clone,/no/w.pt"], 3, "model file not found: /no/clone/hubconf.py"),
        (["perceive", "synthetic:crowd", "--depth", "pydnet", "--depth-calibration", "/no/calib.json"], 2, "calibration file not found: /no/calib.json"),
    ],
)
def test_bad_input_is_a_one_line_error(argv, code, needle, tmp_path, capsys):
    assert main(argv + ["--out", str(tmp_path / "o"), "--no-progress"]) == code
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_unreadable_video_and_empty_folder(tmp_path, capsys):
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"not a video at all")
    assert main(["perceive", str(broken), "--out", str(tmp_path / "o"), "--no-progress"]) == 3
    assert "cannot read video" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["perceive", str(empty), "--out", str(tmp_path / "o"), "--no-progress"]) == 3
    assert "no images" in capsys.readouterr().err
    corrupt = tmp_path / "corrupt.jpg"
    corrupt.write_bytes(b"\xff\xd8garbage")
    assert main(["perceive", str(corrupt), "--out", str(tmp_path / "o"), "--no-progress"]) == 3
    assert "cannot read image" in capsys.readouterr().err


def test_synthetic_backends_refuse_real_images(shared_data, tmp_path, capsys):
    code = main(["perceive", str(shared_data / "images" / "bus.jpg"), "--detector", "synthetic", "--out", str(tmp_path / "o"), "--no-progress"])
    assert code == 2
    assert "needs simulated frames" in capsys.readouterr().err
