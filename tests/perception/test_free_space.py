"""Algorithm 2 against hand-computed widths, and Algorithm 1's choices on hand-made observations."""

from __future__ import annotations

import numpy as np
import pytest

from perception.camera import CameraModel
from perception.local_planner import (
    PlannerConfig,
    exclude_vip_pixels,
    free_space_widths,
    merge_intervals,
    obstacle_avoidance,
    partition_bounds,
    partition_mean_depth,
    walkable_column_share,
)
from perception.types import Detection, Observation

BOUNDS = partition_bounds(600, 3)  # [0,200), [200,400), [400,600)
FX = 500.0


def test_partitions_are_equal_and_odd_counts_only():
    assert BOUNDS == [(0.0, 200.0), (200.0, 400.0), (400.0, 600.0)]
    with pytest.raises(ValueError):
        PlannerConfig(n_partitions=4)


def test_gap_between_two_boxes_in_one_partition():
    # boxes [10,50] and [150,190] in P0, both 5 m away: gap 100 px -> 100*5/500 = 1.0 m
    free = free_space_widths([(10, 50, 5.0), (150, 190, 5.0)], BOUNDS, FX, default_depth_m=5.0)
    assert free.widths_px[0] == pytest.approx(100.0)
    assert free.widths_m[0] == pytest.approx(1.0)
    assert free.occupied == [True, False, False]
    # P1 and P2 are untouched by boxes: full partition widths, 200 px = 2.0 m at 5 m.
    assert free.widths_m[1] == pytest.approx(2.0)
    assert free.widths_m[2] == pytest.approx(2.0)


def test_overlapping_boxes_are_merged_before_measuring():
    merged = merge_intervals([(120, 260, 4.0), (20, 150, 6.0), (250, 300, 5.0)])
    assert merged == [(20, 300, 4.0)]
    free = free_space_widths([(120, 260, 4.0), (20, 150, 6.0), (250, 300, 5.0)], BOUNDS, FX, 5.0)
    # Free: [0,20) at 4 m and [300,600) at 4 m.  P0 best = 20 px, P1 = [300,400) = 100 px, P2 = 200 px.
    assert free.widths_px == pytest.approx([20.0, 100.0, 200.0])
    assert free.widths_m == pytest.approx([20 * 4 / FX, 100 * 4 / FX, 200 * 4 / FX])


def test_gap_spanning_partitions_is_split_at_the_partition_border():
    # One box [0,150] and one [450,600]: gap [150,450] spans P0 end, all of P1, P2 start.
    free = free_space_widths([(0, 150, 5.0), (450, 600, 3.0)], BOUNDS, FX, 5.0)
    assert free.widths_px == pytest.approx([50.0, 200.0, 50.0])
    # Converted at the mean depth of the two bounding boxes, 4 m.
    assert free.widths_m == pytest.approx([50 * 4 / FX, 200 * 4 / FX, 50 * 4 / FX])
    assert free.best_gap_px[1] == (200.0, 400.0)


def test_partition_mean_depth_ignores_vip_pixels_and_clips_far_values():
    depth = np.full((100, 600), 10.0, dtype=np.float32)
    depth[:, 0:200] = 2.0
    depth[:, 400:600] = 50.0  # beyond the clip: counts as 15 m
    vip = Detection("vip", (250, 40, 350, 100))
    depth[40:100, 250:350] = 0.5  # the VIP itself is near, but must not count
    h = partition_mean_depth(exclude_vip_pixels(depth, vip), BOUNDS, clip_m=15.0)
    assert h == pytest.approx([2.0, 10.0, 15.0])


def _observation(obstacles, depth_value=8.0):
    camera = CameraModel(640, 480, pitch_down_deg=30.0)
    depth = np.full((480, 640), depth_value, dtype=np.float32)
    return Observation(np.zeros((480, 640, 3), np.uint8), camera, None, obstacles, None, depth,
                       np.array([0.0, 0.0, -3.5]), 0.0)


def test_no_obstacles_means_straight_ahead():
    d = obstacle_avoidance(_observation([]))
    assert d.heading.name == "straight" and not d.reroute
    assert not d.vip_visible


def test_an_obstacle_wall_across_every_partition_requests_reroute():
    # A box across the whole width whose bottom is on the ground about 2 m ahead of the VIP stand-in.
    wall = Detection("barrier", (0, 250, 640, 330), mask=None)
    obs = _observation([wall])
    obs.depth_m = None  # ground-plane geometry places the box by its bottom edge
    d = obstacle_avoidance(obs, PlannerConfig())
    assert d.reroute and d.heading is None


def test_garbage_boxes_are_ignored_with_a_reason_and_the_heading_stays_finite():
    import math

    bad = [Detection("car", (float("nan"), 10, 50, 60)), Detection("person", (100, 100, 90, 200)),
           Detection("car", (0, 0, float("inf"), 10))]
    obs = _observation(bad)
    obs.vip = Detection("vip", (300, 200, float("nan"), 400))
    obs.depth_m[:10] = np.nan  # holes in the depth map too
    d = obstacle_avoidance(obs)
    assert d.heading is not None and math.isfinite(d.heading.angle_rad)
    assert d.obstacles == [] and not d.vip_visible
    assert any("invalid boxes" in r for r in d.reasons)


def test_gaps_off_the_walkable_ground_are_no_way_past_an_obstacle():
    # walkable ground in columns [150,450), a box [250,350] in P1: P1's pieces [200,250) and [350,400) are on
    # it; P0 and P2 are a quarter walkable, but hold no obstacle: the paper's rule, whole widths
    share = np.zeros(600)
    share[150:450] = 1.0
    free = free_space_widths([(250, 350, 5.0)], BOUNDS, FX, 5.0, share)
    assert free.off_path == [False, False, False] and free.occupied == [False, True, False]
    assert free.widths_px == pytest.approx([200.0, 50.0, 200.0])
    # a box in P2 [450,520]: its gap [520,600) is off the ground, [400,450) on it
    free = free_space_widths([(250, 350, 5.0), (450, 520, 5.0)], BOUNDS, FX, 5.0, share)
    assert free.off_path == [False, False, True]
    assert free.widths_px[2] == pytest.approx(50.0) and free.best_gap_px[2] == (400.0, 450.0)
    # half on it counts whole
    share[450:560] = 1.0
    free = free_space_widths([(250, 350, 5.0), (450, 520, 5.0)], BOUNDS, FX, 5.0, share)
    assert free.off_path == [False, False, False] and free.widths_px[2] == pytest.approx(80.0)
    # unknown ground (NaN: all hidden) is not ruled out
    free = free_space_widths([(250, 350, 5.0), (450, 520, 5.0)], BOUNDS, FX, 5.0, np.full(600, np.nan))
    assert free.off_path == [False, False, False] and free.widths_px[2] == pytest.approx(80.0)


def test_walkable_column_share_reads_bands_at_the_feet_and_skips_hidden_pixels():
    road = np.zeros((100, 60), dtype=bool)
    road[:, 10:40] = True  # footpath in columns 10-39
    road[60:, 25:30] = False  # a drain at the bottom
    share = walkable_column_share(road, [50.0], hidden_boxes=[(20.0, 0.0, 30.0, 100.0)], band_px=5)
    assert share[:10] == pytest.approx(np.zeros(10)) and share[10:20] == pytest.approx(np.ones(10))
    assert np.isnan(share[20:30]).all()  # hidden by a box
    assert share[30:40] == pytest.approx(np.ones(10))
    # band rows 45-55 only: the drain at rows 60+ does not count; a band there does
    low = walkable_column_share(road, [70.0], hidden_boxes=[], band_px=5)
    assert low[26] == pytest.approx(0.0) and low[20] == pytest.approx(1.0)
    assert np.isnan(walkable_column_share(road, [float("nan")], [], 5)).all()
