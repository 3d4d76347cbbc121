"""A real camera for the guided walk: :class:`OpenCvCamera`, a :class:`mission.ports.FrameSource` over ``cv2.VideoCapture``.

SOURCE is a device index (``0``), a device path (``/dev/video2``), a stream URL
(``rtsp://``, ``http(s)://``, ``udp://``, ...) or a video file.

* Live sources (devices, URLs) are read by a daemon thread that keeps only the
  newest frame.  Why: the walk asks for a frame twice a second, a camera gives
  30; read on demand, OpenCV's and FFmpeg's buffers would hand back a picture
  seconds old, and a read would block the perception worker until the next
  frame.  A frame older than ``max_age_s`` is not returned at all (None: the
  walk goes on by GPS).  A dropped stream is logged once; the thread reopens
  it with a growing pause (0.5 s to 5 s) until it is back or the camera is closed.
* Files are replayed at their own frame rate on the walk's clock: the frame of
  ``time_s`` is ``(time_s - first time_s) * fps``, so a recording plays as it
  was filmed however fast perception runs.  At the end of the file capture
  returns None (no loop: a replayed street would warn of obstacles that are not there).
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from mission.errors import CameraError

__all__ = ["CameraError", "OpenCvCamera"]

log = logging.getLogger("mission.camera_source")

# 1 s: two perception periods at 2 Hz; the VIP walks 1.2 m in it, under half the 2.7 m lookahead (VipModel.lookahead_m)
MAX_FRAME_AGE_S = 1.0
_URL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*://")
_FILE_FPS_FALLBACK = 25.0  # a file that states no rate (some GIFs, raw streams): PAL's


class OpenCvCamera:
    """A device, stream or file as the walk's camera; 8-bit BGR frames (H, W, 3), or None.

    Opening reads the first frame, so a camera that opens but gives nothing is refused here, not mid-walk.
    ``open_timeout_s`` and ``read_timeout_s`` bound a stream URL's connection and each read (FFmpeg's);
    ``reopen_max_s`` is the longest pause between attempts to reopen a dropped live source.
    """

    def __init__(self, source: str, *, max_age_s: float = MAX_FRAME_AGE_S, open_timeout_s: float = 5.0,
                 read_timeout_s: float = 2.0, reopen_max_s: float = 5.0) -> None:
        self.source = source
        self.max_age_s = max_age_s
        self.open_timeout_s = open_timeout_s
        self.read_timeout_s = read_timeout_s
        self.reopen_max_s = reopen_max_s
        self.live = source.isdigit() or bool(_URL.match(source)) or source.startswith("/dev/")
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._closed = False
        if not self.live and not Path(source).is_file():
            raise CameraError(f"camera {source}: no such file (give a device index, a file or a URL)")
        cap, first = self._open()
        if cap is None or first is None:
            raise CameraError(f"camera {source}: {self._why_not()}")
        self._newest: tuple[np.ndarray, float] | None = (first, time.monotonic())  # live: frame, monotonic stamp
        self._cap: cv2.VideoCapture | None = cap
        self._thread: threading.Thread | None = None
        if self.live:
            self._cap = None  # the reader thread owns it from here: VideoCapture is not safe across threads
            self._thread = threading.Thread(target=self._read_live, args=(cap,), name=f"camera {source}", daemon=True)
            self._thread.start()
        else:
            fps = cap.get(cv2.CAP_PROP_FPS)
            self.fps = fps if math.isfinite(fps) and 0 < fps <= 1000 else _FILE_FPS_FALLBACK
            self._index, self._ended = 0, False  # the frame in _newest, and whether the file is over
            self._t0: float | None = None  # the walk time of the first capture: frame 0

    # --- the port ---------------------------------------------------------------------------
    def capture(self, time_s: float) -> np.ndarray | None:
        """The frame for walk time ``time_s`` (files) or the newest one (live; None when older than ``max_age_s``)."""
        if self.live:
            newest = None if self._closed else self._newest
            return newest[0] if newest is not None and time.monotonic() - newest[1] <= self.max_age_s else None
        with self._lock:
            if self._closed or self._ended or self._cap is None or self._newest is None:
                return None
            self._t0 = time_s if self._t0 is None else self._t0
            wanted = math.floor((time_s - self._t0) * self.fps + 1e-6)
            if wanted <= self._index:
                return self._newest[0]
            while self._index < wanted:  # grab: the frames skipped are never converted to BGR
                if not self._cap.grab():
                    self._ended = True
                    log.warning("camera %s: end of the file after %d frames; guiding by GPS from here", self.source, self._index + 1)
                    return None
                self._index += 1
            ok, frame = self._cap.retrieve()
            if not ok or frame is None:
                self._ended = True
                return None
            self._newest = (_as_bgr(frame), time.monotonic())
            return self._newest[0]

    def close(self) -> None:
        """Stop the reader and release the device, stream or file; safe to call again."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._stop.set()
            if self._cap is not None:
                self._cap.release()
                self._cap = None
        if self._thread is not None:
            self._thread.join(timeout=self.read_timeout_s + 1.0)  # a read in progress ends within its timeout

    def __enter__(self) -> OpenCvCamera:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # --- opening and the live reader ----------------------------------------------------------
    def _open(self) -> tuple[cv2.VideoCapture | None, np.ndarray | None]:
        """A capture and its first frame, or (None, None); OpenCV's own warnings silenced (our error says it once)."""
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        try:
            if self.source.isdigit():
                cap = cv2.VideoCapture(int(self.source))
            elif _URL.match(self.source):  # FFmpeg alone honours both timeouts: a dead host must not hang the open
                cap = cv2.VideoCapture(self.source, cv2.CAP_FFMPEG, [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(self.open_timeout_s * 1000),
                                                                     cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(self.read_timeout_s * 1000)])
            else:
                cap = cv2.VideoCapture(self.source)
            ok, frame = cap.read() if cap.isOpened() else (False, None)
        finally:
            cv2.utils.logging.setLogLevel(level)
        if not ok or frame is None:
            cap.release()
            return None, None
        return cap, _as_bgr(frame)

    def _why_not(self) -> str:
        if self.source.isdigit() or self.source.startswith("/dev/"):
            return "cannot open the device (not connected, busy, or no permission)"
        if _URL.match(self.source):
            return f"the stream did not open and give a frame within {self.open_timeout_s + self.read_timeout_s:g} s"
        return "cannot read a frame from the file (not a video OpenCV reads, or corrupt)"

    def _read_live(self, cap: cv2.VideoCapture | None) -> None:
        """Read as fast as the camera gives frames, keeping the newest; reopen a dropped stream with a growing pause."""
        pause_s = 0.5
        while not self._stop.is_set():
            if cap is None:
                if self._stop.wait(pause_s):
                    break
                pause_s = min(2 * pause_s, self.reopen_max_s)
                cap, frame = self._open()
                if cap is None:
                    continue
                log.warning("camera %s: frames again", self.source)
            else:
                ok, frame = cap.read()
                if not ok or frame is None:
                    log.warning("camera %s: the stream dropped; guiding by GPS while it reopens", self.source)
                    cap.release()
                    cap = None
                    continue
                frame = _as_bgr(frame)
            pause_s = 0.5
            self._newest = (frame, time.monotonic())  # one reference swap: capture() reads it without the lock
        if cap is not None:
            cap.release()


def _as_bgr(frame: np.ndarray) -> np.ndarray:
    """Grey or BGRA frames (some cameras, some files) as the 3-channel BGR the pipeline takes."""
    if frame.ndim == 2:
        return cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    if frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
    return frame
