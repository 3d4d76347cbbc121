"""``buddydrone perceive SOURCE``: run the local planner on images, video, a camera or a synthetic scene.

SOURCE is an image file, a folder of images, a video file (anything
``cv2.VideoCapture`` reads, GIF included), a camera index (``0``), or
``synthetic:SCENARIO`` (one of ``sitl.world.SCENARIOS``; the VIP walks
forward through it).  Writes into ``--out``: annotated frames (PNG for images,
``annotated.mp4`` for video, camera and synthetic sources) and
``decisions.jsonl``, one JSON object per frame with the detections (class,
score, box), the VIP box and the decision.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mission.cli import UserError

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", help="image, folder of images, video file, camera index, or synthetic:SCENARIO")
    parser.add_argument("--detector", default=None,
                        help="synthetic, yolo-fastest, yolo-fastest-xl, onnx:PATH, ultralytics:PATH or none "
                             "(default: synthetic for synthetic sources, else yolo-fastest-xl)")
    parser.add_argument("--vip", default="hazard-vest", help="hazard-vest (default), synthetic, detector or none")
    parser.add_argument("--depth", default=None, help="ground-truth, ground-plane, pydnet or midas:PATH "
                                                       "(default: ground-truth for synthetic sources, else ground-plane)")
    parser.add_argument("--depth-calibration", default=None, metavar="JSON", help="from buddydrone calibrate-depth")
    parser.add_argument("--segmentation", default=None, help="synthetic, onnx-seg:PATH or none")
    parser.add_argument("--tracker", default="bytetrack", help="bytetrack (default) or none")
    parser.add_argument("--out", default="perceive-out", help="output folder (default ./perceive-out)")
    parser.add_argument("--height-m", type=float, default=3.5, help="drone height above ground for real footage")
    parser.add_argument("--pitch-deg", type=float, default=30.0, help="camera pitch below the horizon for real footage")
    parser.add_argument("--hfov-deg", type=float, default=69.0, help="camera horizontal field of view")
    parser.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    parser.add_argument("--fps", type=float, default=None, help="frame rate for synthetic/camera sources (default 15)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import cv2
    from tqdm import tqdm

    from perception.annotate import annotate
    from perception.camera import CameraModel
    from perception.depth.calibration import CalibrationError
    from perception.detectors.base import ModelFileMissing
    from perception.pipeline import PerceptionPipeline, PipelineConfig, PipelineConfigError

    synthetic = args.source.startswith("synthetic:")
    for name in ("height_m", "pitch_deg", "hfov_deg"):
        if not math.isfinite(getattr(args, name)):
            raise UserError(f"--{name.replace('_', '-')} must be a finite number")
    if args.height_m <= 0:
        raise UserError("--height-m must be positive")
    if args.max_frames is not None and args.max_frames < 1:
        raise UserError("--max-frames must be at least 1")
    try:
        camera = CameraModel(hfov_deg=args.hfov_deg, pitch_down_deg=args.pitch_deg)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    fps = args.fps or 15.0
    if not (math.isfinite(fps) and fps > 0):
        raise UserError("--fps must be positive")

    frames, total, kind, native_fps = _open_source(args.source, camera, args.height_m, fps, args.max_frames)
    config = PipelineConfig(
        detector=args.detector or ("synthetic" if synthetic else "yolo-fastest-xl"),
        vip=args.vip,
        depth=args.depth or ("ground-truth" if synthetic else "ground-plane"),
        segmentation=args.segmentation or ("synthetic" if synthetic else "none"),
        tracker=args.tracker,
        depth_calibration=args.depth_calibration,
        frame_rate_hz=native_fps or fps,
    )
    try:
        pipeline = PerceptionPipeline(config, camera)
    except ModelFileMissing as exc:
        raise UserError(str(exc), 3) from None
    except (PipelineConfigError, CalibrationError, ValueError) as exc:
        raise UserError(str(exc)) from None
    except ImportError as exc:
        raise UserError(str(exc)) from None

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output folder {out}: {exc.strerror}", 3) from None
    writer = None
    counts = {"frames": 0, "left": 0, "straight": 0, "right": 0, "reroute": 0, "other": 0}
    position = np.array([0.0, 0.0, -args.height_m])
    try:
        with (out / "decisions.jsonl").open("w") as log, tqdm(total=total, unit="frame", disable=args.no_progress, desc="perceive") as bar:
            for index, (name, frame) in enumerate(frames):
                try:
                    result = pipeline.process(frame) if synthetic else pipeline.process(frame, position, 0.0)
                except PipelineConfigError as exc:
                    raise UserError(str(exc)) from None
                decision = result.decision
                image = annotate(result.observation, decision)
                if kind == "images":
                    cv2.imwrite(str(out / f"{Path(name).stem}_annotated.png"), image)
                else:
                    if writer is None:
                        writer = cv2.VideoWriter(str(out / "annotated.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), native_fps or fps,
                                                 (image.shape[1], image.shape[0]))
                    writer.write(image)
                obs = result.observation
                record = {
                    "frame": index,
                    "source": name,
                    "detections": [d.to_json() for d in obs.obstacles],
                    "vip": None if obs.vip is None else obs.vip.to_json(),
                    "decision": decision.to_json(),
                    "timings_ms": {k: round(v * 1e3, 2) for k, v in result.timings_s.items()},
                }
                log.write(json.dumps(record) + "\n")
                counts["frames"] += 1
                key = "reroute" if decision.reroute else (decision.heading.name if decision.heading and decision.heading.name in counts else "other")
                counts[key] += 1
                bar.update(1)
    finally:
        if writer is not None:
            writer.release()  # also on Ctrl-C, so the video of a camera run stays playable
    if counts["frames"] == 0:
        raise UserError(f"no frame could be read from {args.source}", 3)
    summary = ", ".join(f"{k} {v}" for k, v in counts.items() if v or k == "frames")
    print(f"{summary}; wrote {out / 'decisions.jsonl'}" + (f" and {out / 'annotated.mp4'}" if writer is not None else f" and annotated PNGs in {out}"))
    return 0


def _open_source(source: str, camera, height_m: float, fps: float, max_frames: int | None
                 ) -> tuple[Iterator[tuple[str, object]], int | None, str, float | None]:
    """(frames as (name, image) pairs, total or None, 'images' or 'video', native fps or None)."""
    import cv2

    if source.startswith("synthetic:"):
        from sitl.world import SCENARIOS

        name = source.split(":", 1)[1]
        if name not in SCENARIOS:
            raise UserError(f"unknown synthetic scenario {name!r}; choose from {', '.join(SCENARIOS)}")
        n = max_frames or 60
        return _synthetic_frames(SCENARIOS[name](), camera, fps, n), n, "video", fps
    if source.isdigit():
        cap = cv2.VideoCapture(int(source))
        if not cap.isOpened():
            raise UserError(f"cannot open camera {source}", 3)
        return _video_frames(cap, f"camera{source}", max_frames), max_frames, "video", None
    path = Path(source)
    if not path.exists():
        raise UserError(f"source not found: {path}", 3)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise UserError(f"no images ({', '.join(sorted(IMAGE_SUFFIXES))}) in folder {path}", 3)
        files = files[:max_frames] if max_frames else files
        return _image_frames(files), len(files), "images", None
    if path.suffix.lower() in IMAGE_SUFFIXES:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise UserError(f"cannot read image {path} (not an image or corrupt)", 3)
        return iter([(path.name, image)]), 1, "images", None
    cap = cv2.VideoCapture(str(path))
    ok = cap.isOpened()
    first = cap.read() if ok else (False, None)
    if not first[0]:
        cap.release()
        raise UserError(f"cannot read video {path} (unsupported format or corrupt)", 3)
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    native = cap.get(cv2.CAP_PROP_FPS) or None
    total = min(count, max_frames) if count > 0 and max_frames else (count or max_frames or None)
    return _video_frames(cap, path.name, max_frames, first[1]), total, "video", native


def _image_frames(files: list[Path]) -> Iterator[tuple[str, object]]:
    import cv2

    for f in files:
        image = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if image is None:
            raise UserError(f"cannot read image {f} (not an image or corrupt)", 3)
        yield f.name, image


def _video_frames(cap, name: str, max_frames: int | None, first=None) -> Iterator[tuple[str, object]]:
    index = 0
    try:
        if first is not None:
            yield f"{name}#{index}", first
            index += 1
        while max_frames is None or index < max_frames:
            ok, frame = cap.read()
            if not ok:
                break
            yield f"{name}#{index}", frame
            index += 1
    finally:
        cap.release()


def _synthetic_frames(scenario, camera, fps: float, n: int) -> Iterator[tuple[str, object]]:
    """The scenario with the VIP walking north at 0.4 m/s and the drone keeping station behind."""
    from sitl.camera import SyntheticCamera

    cam = SyntheticCamera(scenario.world, camera)
    north0, east = scenario.vip_north_m, scenario.vip_east_m
    dn, de, dd = (np.asarray(scenario.drone_position_ned_m) - np.array([north0, east, 0.0])).tolist()
    for i in range(n):
        t = i / fps
        north = north0 + 0.4 * t
        frame = cam.render((north + dn, east + de, dd), scenario.drone_yaw_rad, (north, east), 0.0, t)
        yield f"{scenario.name}#{i}", frame
