"""Depth: the polynomial calibration, the calibrate-depth command, the ground plane, the real PyDNet."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mission.cli import main
from perception.camera import CameraModel
from perception.depth.calibration import CalibrationError, DepthCalibration, fit_depth_calibration
from perception.depth.ground_plane import GroundPlaneDepth


def test_calibration_recovers_known_coefficients_from_noisy_samples():
    rng = np.random.default_rng(7)
    rev = rng.uniform(-0.3, -0.02, 400)
    true = (120.0, 95.0, 22.0)
    metres = np.polyval(true, rev) + rng.normal(0.0, 0.3, rev.size)
    calib = fit_depth_calibration(rev, metres)
    np.testing.assert_allclose(calib.coefficients, true, rtol=0.1, atol=0.5)
    assert calib.rmse_m == pytest.approx(0.3, abs=0.05)
    assert calib.samples == 400


@pytest.mark.parametrize("rev,metres", [([1, 2], [1, 2]), ([1, 1, 1], [1, 2, 3]), ([1, 2, np.nan], [1, 2, 3]), ([1, 2, 3], [1, -2, 3])])
def test_calibration_refuses_unusable_data(rev, metres):
    with pytest.raises(CalibrationError):
        fit_depth_calibration(np.array(rev, float), np.array(metres, float))


def test_calibrate_depth_command_prints_coefficients_and_writes_json(tmp_path, capsys):
    csv = tmp_path / "measured.csv"
    rev = np.linspace(0.1, 1.0, 30)
    metres = 3.0 * rev**2 - 1.0 * rev + 2.0
    csv.write_text("rev,metres\n" + "\n".join(f"{r},{m}" for r, m in zip(rev, metres)) + "\n")
    out = tmp_path / "calib.json"
    assert main(["calibrate-depth", str(csv), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "RMSE 0.000 m over 30 samples" in printed
    data = json.loads(out.read_text())
    assert data["a"] == pytest.approx(3.0) and data["b"] == pytest.approx(-1.0) and data["c"] == pytest.approx(2.0)
    assert out.with_suffix(".png").is_file()
    assert DepthCalibration.load(out).to_metres(np.array([0.5]))[0] == pytest.approx(2.25, abs=1e-4)


def test_calibrate_depth_bad_csv_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("rev,metres\n0.1,abc\n")
    assert main(["calibrate-depth", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "not numbers" in err and "Traceback" not in err
    assert main(["calibrate-depth", str(tmp_path / "missing.csv")]) == 3


def test_ground_plane_depth_matches_the_geometry():
    cam = CameraModel(640, 480, pitch_down_deg=30.0)
    depth = GroundPlaneDepth(cam).depth(3.5)
    # The optical axis meets the ground at range h / sin(pitch) = 7 m, which is its depth (z).
    assert depth[240, 320] == pytest.approx(7.0, rel=0.01)
    assert depth[0, 320] > depth[479, 320]  # farther up the image
    with pytest.raises(ValueError):
        GroundPlaneDepth(cam).depth(float("nan"))


def test_pydnet_ranks_near_ground_below_far_background(bus_image):
    pytest.importorskip("ai_edge_litert")
    from perception.depth.pydnet import PydnetDepth

    rel = PydnetDepth().relative(bus_image)
    assert rel.shape == bus_image.shape[:2]
    h = rel.shape[0]
    near = float(rel[int(0.9 * h):].mean())  # pavement in front of the camera
    far = float(rel[: int(0.1 * h)].mean())  # buildings and sky behind the bus
    assert near < far  # lower = nearer for this model


def test_pydnet_on_a_rendered_frame_orders_depths_like_the_ground_truth():
    pytest.importorskip("ai_edge_litert")
    from perception.depth.pydnet import PydnetDepth
    from sitl.camera import SyntheticCamera
    from sitl.world import scenario_parked_cars

    sc = scenario_parked_cars()
    frame = SyntheticCamera(sc.world).render(sc.drone_position_ned_m, 0.0, (sc.vip_north_m, sc.vip_east_m))
    rel = PydnetDepth().relative(frame.image_bgr)
    rows = [int(r) for r in np.linspace(200, 470, 10)]
    model = [float(np.nanmedian(rel[r])) for r in rows]
    truth = [float(np.nanmedian(frame.depth_m[r])) for r in rows]
    # Rank correlation between the model's row medians and the true depths is positive and strong.
    rank = lambda v: np.argsort(np.argsort(v))
    rho = np.corrcoef(rank(model), rank(truth))[0, 1]
    assert rho > 0.6
