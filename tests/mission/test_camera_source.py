"""``mission.camera_source.OpenCvCamera``: a real video file paced by the walk's clock, a real local MJPEG stream
read by the live reader, and one-line errors for what cannot be opened.

Every frame carries its index in six black/white blocks along its top edge, so a test can tell which
frame it got after lossy compression.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import cv2
import numpy as np
import pytest

from mission.camera_source import CameraError, OpenCvCamera
from mission.cli import main
from mission.ports import FrameSource

SHARED_DATA = Path(os.environ.get("BUDDYDRONE_SHARED_DATA", Path(__file__).resolve().parents[3] / "shared" / "data"))
SIZE = (416, 206)  # width, height: the bus stop photo's aspect, even sides for the codecs
BITS, BLOCK_W, BLOCK_H = 6, 24, 16
FPS, N_FRAMES = 10.0, 40
END = (57.14786, -2.10072)  # on the bundled map


@pytest.fixture(scope="module")
def photo() -> np.ndarray:
    path = SHARED_DATA / "images" / "busstop.jpg"
    if not path.is_file():
        pytest.skip(f"shared data not found at {SHARED_DATA} (set BUDDYDRONE_SHARED_DATA)")
    return cv2.resize(cv2.imread(str(path)), SIZE, interpolation=cv2.INTER_AREA)


def stamped(photo: np.ndarray, index: int) -> np.ndarray:
    frame = photo.copy()
    for bit in range(BITS):
        frame[:BLOCK_H, bit * BLOCK_W:(bit + 1) * BLOCK_W] = 255 if index >> bit & 1 else 0
    return frame


def index_of(frame: np.ndarray) -> int:
    assert frame is not None and frame.dtype == np.uint8 and frame.shape == (SIZE[1], SIZE[0], 3)
    blocks = [frame[2:BLOCK_H - 2, bit * BLOCK_W + 2:(bit + 1) * BLOCK_W - 2].mean() for bit in range(BITS)]
    return sum(1 << bit for bit, level in enumerate(blocks) if level > 128)


@pytest.fixture(scope="module")
def street_video(photo, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("video")
    for fourcc, name in (("mp4v", "street.mp4"), ("MJPG", "street.avi")):
        writer = cv2.VideoWriter(str(folder / name), cv2.VideoWriter_fourcc(*fourcc), FPS, SIZE)
        if writer.isOpened():
            for i in range(N_FRAMES):
                writer.write(stamped(photo, i))
            writer.release()
            return folder / name
    pytest.skip("this OpenCV build writes neither mp4v nor MJPG")


def test_a_file_plays_at_its_own_rate_on_the_walks_clock_and_ends_with_none(street_video, caplog):
    camera = OpenCvCamera(str(street_video))
    assert isinstance(camera, FrameSource) and not camera.live and camera.fps == pytest.approx(FPS)
    # the walk's first request is frame 0 whatever its time; then (t - t0) * fps, skipped frames never decoded
    got = [index_of(camera.capture(100.0 + dt)) for dt in (0.0, 0.05, 0.5, 0.52, 1.25, 3.9)]
    assert got == [0, 0, 5, 5, 12, 39]
    with caplog.at_level(logging.WARNING, logger="mission.camera_source"):
        assert camera.capture(104.0) is None  # frame 40 of 40: the file is over
        assert camera.capture(110.0) is None
    assert sum("end of the file" in r.getMessage() for r in caplog.records) == 1
    camera.close()
    camera.close()  # idempotent
    assert camera.capture(100.0) is None


def test_what_cannot_be_opened_is_refused_in_one_line_and_quickly(tmp_path):
    not_a_video = tmp_path / "notes.mp4"
    not_a_video.write_text("not a video")
    closed = socket.socket()
    closed.bind(("127.0.0.1", 0))
    refused_port = closed.getsockname()[1]
    closed.close()
    silent = socket.socket()  # accepts connections (the kernel's backlog) and never answers
    silent.bind(("127.0.0.1", 0))
    silent.listen(4)
    try:
        cases = [(str(tmp_path / "missing.mp4"), "no such file"), (str(not_a_video), "cannot read a frame"),
                 ("97", "cannot open the device"), (f"http://127.0.0.1:{refused_port}/video.mjpg", "did not open"),
                 (f"http://127.0.0.1:{silent.getsockname()[1]}/video.mjpg", "did not open")]
        for source, why in cases:
            started = time.monotonic()
            with pytest.raises(CameraError) as caught:
                OpenCvCamera(source, open_timeout_s=1.0, read_timeout_s=1.0)
            message = str(caught.value)
            assert why in message and source in message and "\n" not in message
            assert time.monotonic() - started < 4.0, source
    finally:
        silent.close()


class MjpegStream:
    """A local HTTP MJPEG camera (multipart/x-mixed-replace, as IP cameras serve) at 25 fps; pausable."""

    def __init__(self, photo: np.ndarray) -> None:
        self.sent = -1
        self.streaming = threading.Event()
        self.streaming.set()
        stream = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                if not stream.streaming.is_set():  # the camera is down: no frames, the connection ends
                    self.send_error(503)
                    return
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                try:
                    while stream.streaming.is_set():
                        jpeg = cv2.imencode(".jpg", stamped(photo, (stream.sent + 1) % (1 << BITS)))[1].tobytes()
                        self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n%s\r\n" % (len(jpeg), jpeg))
                        stream.sent += 1
                        time.sleep(0.04)
                except OSError:
                    pass

            def log_message(self, *_args) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/video.mjpg"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.streaming.clear()
        self.server.shutdown()
        self.server.server_close()


def test_a_live_stream_gives_its_newest_frame_none_when_dropped_and_comes_back(photo, caplog):
    stream = MjpegStream(photo)
    camera = OpenCvCamera(stream.url)
    try:
        assert camera.live
        time.sleep(1.0)  # 25 frames sent meanwhile: a plain VideoCapture would now read frame 1 from its buffer
        newest = index_of(camera.capture(0.0))
        assert (stream.sent - newest) % (1 << BITS) <= 5  # within 0.2 s of the camera, not 1 s behind
        with caplog.at_level(logging.WARNING, logger="mission.camera_source"):
            stream.streaming.clear()  # the camera goes down; reopen attempts fail meanwhile
            time.sleep(1.0 + camera.max_age_s)
            assert camera.capture(1.0) is None  # the last frame is stale: the walk goes on by GPS
            assert sum("dropped" in r.getMessage() for r in caplog.records) == 1  # said once, however many retries
            stream.streaming.set()
            deadline = time.monotonic() + 8.0
            while camera.capture(2.0) is None and time.monotonic() < deadline:
                time.sleep(0.1)
        assert camera.capture(2.0) is not None
        assert any("frames again" in r.getMessage() for r in caplog.records)
    finally:
        camera.close()
        stream.close()
    camera.close()
    assert camera.capture(3.0) is None and not camera._thread.is_alive()


def test_guide_refuses_a_missing_camera_in_one_line_before_any_vehicle(tmp_path, capsys):
    code = main(["guide", "--connect", "udpin://0.0.0.0:15990", "--vip", "udpin://0.0.0.0:15991", "--to", f"{END[0]},{END[1]}",
                 "--out", str(tmp_path / "out"), "--camera", str(tmp_path / "missing.mp4")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip().count("\n") == 0 and "missing.mp4" in err and "Traceback" not in err


def test_the_guides_local_planner_decides_on_a_frame_from_the_camera(street_video):
    from mission.cli.guide import _open_camera

    camera, pipeline = _open_camera(str(street_video), perception_rate_hz=2.0)  # GuideConfig's default
    try:
        image = camera.capture(0.0)
        result = pipeline.process(image, drone_position_ned_m=np.array([0.0, 0.0, -3.5]), drone_yaw_rad=0.0, time_s=0.0)
    finally:
        camera.close()
    assert any(d.kind == "person" for d in result.observation.obstacles)  # the bus stop's pedestrians
    assert result.decision.heading is not None or result.decision.reroute
