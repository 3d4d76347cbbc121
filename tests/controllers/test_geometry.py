"""The (h', d) band, checked independently by projecting 3-D points through CameraModel."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.geometry import (
    PAPER_T_DETECT_S,
    BandConfig,
    VipModel,
    derive_band,
    paper_segment,
    plot_band,
)
from perception.camera import CameraModel

VIP = VipModel(height_m=1.7, walking_speed_m_s=1.2, t_react_s=1.5)  # the paper's numbers
MARGIN = BandConfig().margin_px
SAFETY = {"d_min_safe", "d_max_safe", "clearance_above_head", "max_height"}


def _visible_by_projection(cam: CameraModel, vip: VipModel, cfg: BandConfig, d: float, hp: float) -> bool:
    """Place the vehicle d behind a VIP walking north at the origin, facing it, and project."""
    hh = vip.height_m
    drone = np.array([-d, 0.0, -(hh + hp)])
    look = vip.view_ahead_m()
    head = [0.0, 0.0, -hh]
    body = [0.0, 0.0, -hh * (1.0 - cfg.body_fraction)]
    far = [look, 0.0, 0.0]
    near = [cfg.near_ground_ahead_m, 0.0, 0.0]
    w = vip.required_width_m / 2.0 + cfg.view_side_margin_m
    widths = [[look, -w, 0.0], [look, w, 0.0], [cfg.near_ground_ahead_m, -w, 0.0], [cfg.near_ground_ahead_m, w, 0.0]]
    uv, z = cam.project(np.array([head, body, far, near, *widths]), drone, 0.0)
    return bool(np.all(z > 0) and np.all(cam.in_image(uv, margin_px=cfg.margin_px)))


def _safe(cfg: BandConfig, vip: VipModel, d: float, hp: float) -> bool:
    return cfg.d_min_safe_m <= d <= cfg.d_max_safe_m and hp >= cfg.min_clearance_above_head_m and hp + vip.height_m <= cfg.max_height_m


@pytest.mark.parametrize("pitch_deg,offset", [(30.0, (0.0, 0.0, 0.0)), (45.0, (0.0, 0.0, 0.0)), (20.0, (0.15, 0.0, 0.08))])
def test_band_matches_projection_of_head_body_and_ground(pitch_deg, offset):
    cam = CameraModel(pitch_down_deg=pitch_deg, offset_body_m=offset)
    cfg = BandConfig()
    band = derive_band(cam, VIP, cfg)
    rng = np.random.default_rng(1)
    checked = 0
    for d, hp in rng.uniform([0.2, -1.0], [12.0, 10.0], size=(3000, 2)):
        if abs(band.margin_m(d, hp)) < 0.01:
            continue  # on an edge: rounding decides
        expected = _visible_by_projection(cam, VIP, cfg, d, hp) and _safe(cfg, VIP, d, hp)
        assert band.contains(d, hp) == expected, (d, hp, band.violated(d, hp))
        checked += 1
    assert checked > 2500


def test_lookahead_follows_eq2_with_the_papers_timings():
    assert PAPER_T_DETECT_S == pytest.approx(0.161)
    d_prime = 1.2 * (0.161 + 1.5)
    assert VIP.safety_distance_m() == pytest.approx(d_prime)
    assert VIP.lookahead_m() == pytest.approx(d_prime * 1.05)
    assert VIP.lookahead_m(walking_speed_m_s=0.0) == 0.0


def test_the_band_keeps_the_planners_whole_danger_zone_in_view():
    # One VIP model: the ground the band keeps in view ahead is the planner's danger distance.
    from perception.local_planner import PlannerConfig

    assert derive_band(CameraModel()).lookahead_m == pytest.approx(PlannerConfig().danger_distance_m)
    assert BandConfig().view_side_margin_m * 2 + VipModel().required_width_m == pytest.approx(2.0)


def test_target_point_has_the_largest_margin_and_sees_everything():
    cam = CameraModel()
    band = derive_band(cam, VIP)
    target = band.largest_margin_point()
    assert target is not None and target.margin_m > 1.0
    assert _visible_by_projection(cam, VIP, BandConfig(), target.distance_m, target.height_above_head_m)
    rng = np.random.default_rng(2)
    for d, hp in rng.uniform([0, 0], [12, 10], size=(500, 2)):
        assert band.margin_m(d, hp) <= target.margin_m + 1e-6
    for v in band.vertices():
        assert band.margin_m(*v) == pytest.approx(0.0, abs=1e-6)


def test_paper_line_keeps_the_head_on_one_row_and_ends_where_two_thirds_leave_the_image():
    cam = CameraModel()
    band = derive_band(cam, VIP)
    seg = paper_segment(band)
    assert seg is not None
    assert seg.near_limit == "body_above_bottom_edge"
    # eq. 1: along h' = d tan(f/2) the head projects to the same row
    rows = []
    for d in np.linspace(seg.d_min_m, seg.d_max_m, 7):
        uv, _ = cam.project(np.array([[0.0, 0.0, -1.7]]), np.array([-d, 0.0, -(1.7 + seg.slope * d)]), 0.0)
        rows.append(uv[0, 1])
    assert np.ptp(rows) < 1e-6
    assert rows[0] == pytest.approx(seg.head_row_px)
    # at the paper's d_min the 2/3-body point sits on the bottom edge (minus the margin)
    drone = np.array([-seg.d_min_m, 0.0, -(1.7 + seg.h_at_d_min_m)])
    uv, _ = cam.project(np.array([[0.0, 0.0, -1.7 / 3.0]]), drone, 0.0)
    assert uv[0, 1] == pytest.approx(cam.height_px - MARGIN, abs=1e-6)
    # both ends lie on eq. 1, so the near end has the smaller offset (the paper's interval, ends swapped)
    assert seg.h_at_d_min_m / seg.d_min_m == pytest.approx(seg.h_at_d_max_m / seg.d_max_m)
    assert seg.h_at_d_min_m < seg.h_at_d_max_m


def test_eq1_is_the_top_edge_only_when_the_camera_is_pitched_by_the_full_fov():
    cam0 = CameraModel()
    cam = CameraModel(pitch_down_deg=cam0.vertical_fov_deg)
    seg = paper_segment(derive_band(cam, VIP, BandConfig(margin_px=0.0)))
    assert seg is not None
    assert seg.head_row_px == pytest.approx(0.0, abs=1e-6)
    centred = CameraModel(pitch_down_deg=cam0.vertical_fov_deg / 2.0)
    seg_c = paper_segment(derive_band(centred, VIP))
    assert seg_c.head_row_px == pytest.approx(centred.cy, abs=1e-6)


def test_a_camera_looking_up_has_no_band():
    band = derive_band(CameraModel(pitch_down_deg=-40.0), VIP)
    assert band.largest_margin_point() is None
    assert band.is_empty


def test_camera_past_straight_down_is_refused_with_a_message():
    with pytest.raises(ValueError, match="straight down"):
        derive_band(CameraModel(pitch_down_deg=80.0), VIP)


def test_bad_vip_numbers_are_refused():
    with pytest.raises(ValueError, match="height_m"):
        VipModel(height_m=float("nan"))
    with pytest.raises(ValueError, match="walking_speed"):
        VipModel(walking_speed_m_s=-1.0)


def test_nearest_point_moves_a_request_into_the_band():
    band = derive_band(CameraModel(), VIP)
    d, hp = band.nearest_point(0.3, 0.0, margin_m=0.3)
    assert band.margin_m(d, hp) >= 0.3 - 1e-6
    inside = band.largest_margin_point()
    assert band.nearest_point(inside.distance_m, inside.height_above_head_m) == pytest.approx(
        (inside.distance_m, inside.height_above_head_m))


def test_band_plot_is_written(tmp_path):
    band = derive_band(CameraModel(), VIP)
    out = tmp_path / "band.png"
    plot_band(band, str(out), band.largest_margin_point())
    assert out.stat().st_size > 10_000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_faster_walking_needs_more_ground_ahead():
    cam = CameraModel(pitch_down_deg=45.0)
    slow = derive_band(cam, VIP, walking_speed_m_s=0.5)
    fast = derive_band(cam, VIP, walking_speed_m_s=2.0)
    assert fast.lookahead_m > slow.lookahead_m
    # a point valid at walking pace but too low/close to see far enough ahead at a run
    far_row = slow.names.index("far_ground_below_top_edge")
    assert fast.b[far_row] < slow.b[far_row]
    assert math.isfinite(fast.b[far_row])
