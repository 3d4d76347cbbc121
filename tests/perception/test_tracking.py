"""ByteTrack (trackers package) through our adapter: ids through occlusions, VIP coasting, approach rates."""

from __future__ import annotations

import pytest

from perception.tracking import ApproachRateEstimator
from perception.types import Detection

pytest.importorskip("trackers")


def walker_box(k: int, x0: float = 100.0, speed_px: float = 6.0):
    x = x0 + speed_px * k
    return (x, 200.0, x + 40.0, 300.0)


def test_bytetrack_keeps_ids_through_a_five_frame_occlusion():
    from perception.tracking import ByteTrackAdapter

    tracker = ByteTrackAdapter(frame_rate=30.0)
    ids_before, ids_after = set(), set()
    for k in range(20):
        dets = [Detection("car", (400.0, 100.0, 480.0, 160.0), 0.9)]
        if not 8 <= k < 13:  # the person is hidden for 5 frames
            dets.append(Detection("person", walker_box(k), 0.85))
        out = tracker.update(dets, k / 30.0)
        person = [d for d in out if d.kind == "person"]
        if 2 <= k < 8:
            ids_before.add(person[0].track_id)
        if k >= 13:
            ids_after.add(person[0].track_id)
    assert len(ids_before) == 1 and None not in ids_before
    assert ids_after == ids_before


def test_vip_tracker_coasts_on_the_prediction_and_keeps_the_id():
    from perception.tracking import VipTracker

    vip = VipTracker(frame_rate=30.0, coast_frames=10)
    seen = []
    for k in range(16):
        candidate = None if 6 <= k < 11 else Detection("vip", walker_box(k), 0.9)
        out = vip.update(candidate, k / 30.0)
        assert out is not None
        seen.append((out.track_id, out.score, out.box[0]))
    ids = {s[0] for s in seen[1:]}
    assert len(ids) == 1
    # During the gap the box keeps moving with the walker (Kalman prediction), flagged by score 0.
    gap = [s for s in seen[6:11]]
    assert all(score == 0.0 for _, score, _ in gap)
    assert gap[-1][2] > gap[0][2]


def test_vip_tracker_gives_up_after_the_coast_limit():
    from perception.tracking import VipTracker

    vip = VipTracker(coast_frames=3)
    vip.update(Detection("vip", walker_box(0), 0.9), 0.0)
    results = [vip.update(None, k / 30.0) for k in range(1, 6)]
    assert results[2] is not None and results[3] is None


def test_approach_rate_of_an_obstacle_closing_at_one_metre_per_second():
    est = ApproachRateEstimator(smoothing=0.5)
    rate = None
    for k in range(20):
        rate = est.update(7, 10.0 - 1.0 * (k * 0.1), k * 0.1)
    assert rate == pytest.approx(1.0, abs=1e-6)
    assert est.update(8, 5.0, 0.0) is None  # a new track has no rate yet


def test_tracked_pipeline_reports_approach_rates_on_rendered_frames():
    from perception.pipeline import PerceptionPipeline, PipelineConfig
    from sitl.camera import SyntheticCamera
    from sitl.world import scenario_parked_cars

    sc = scenario_parked_cars()
    camera = SyntheticCamera(sc.world)
    pipeline = PerceptionPipeline(PipelineConfig(tracker="bytetrack"))
    speed = 1.0  # VIP and drone walk north at 1 m/s towards the parked car
    result = None
    for k in range(12):
        t = k / 10.0
        result = pipeline.process(camera.render((sc.drone_position_ned_m[0] + speed * t, sc.drone_position_ned_m[1], sc.drone_position_ned_m[2]),
                                                0.0, (sc.vip_north_m + speed * t, sc.vip_east_m), 0.0, t))
    near = [a for a in result.decision.obstacles if a.detection.class_name == "near car"][0]
    assert near.detection.track_id is not None
    assert near.approach_rate_m_s == pytest.approx(1.0, abs=0.25)
    assert result.observation.vip.track_id is not None


def test_vip_keeps_its_id_while_a_trolley_passes_in_front_of_the_camera():
    from perception.detectors.vest import HazardVestDetector
    from perception.pipeline import PerceptionPipeline, PipelineConfig
    from sitl.camera import SyntheticCamera
    from sitl.world import Box, Label, Material, SceneObject, scenario_clear_footpath

    sc = scenario_clear_footpath(0.0)
    camera = SyntheticCamera(sc.world)
    pipeline = PerceptionPipeline(PipelineConfig(tracker="bytetrack"))
    static = list(sc.world.objects)
    hidden, ids, boxes = 0, set(), []
    for k in range(24):
        east = -2.4 + 0.2 * k  # a 2.4 m tall trolley crosses between drone and VIP
        trolley = SceneObject(Label.BARRIER, [Box((-1.0, east - 0.5, -2.4), (-0.8, east + 0.5, 0.0), Material((90, 90, 120)))], "trolley")
        sc.world.objects = static + [trolley]
        frame = camera.render(sc.drone_position_ned_m, 0.0, (0.0, 0.0), 0.0, k / 15.0)
        vest_seen = bool(HazardVestDetector().detect(frame.image_bgr))
        vip = pipeline.process(frame).observation.vip
        assert vip is not None, f"VIP lost at frame {k}"
        if k >= 1:
            ids.add(vip.track_id)
        if not vest_seen:
            hidden += 1
            assert vip.score == 0.0
            boxes.append(vip.box)
    assert hidden >= 2  # the vest really was hidden for several frames
    assert len(ids) == 1 and None not in ids
    for x1, y1, x2, y2 in boxes:  # coasted boxes stay sane and near the VIP (image centre)
        assert x2 > x1 and y2 > y1
        assert abs(0.5 * (x1 + x2) - 320) < 60
