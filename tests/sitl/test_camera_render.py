"""The synthetic camera's shortcuts (sitl/camera.py) give the frames the plain method gives.

Why: the caster keeps ray tables per camera model, recycles them, and ray-tests
a box that straddles the camera plane only where its front part projects;
each must leave every output bit as it was.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.camera import CameraModel
from sitl.camera import SyntheticCamera
from sitl.route_scene import ObstacleMix, RouteScene

FIELDS = ("image_bgr", "depth_m", "labels", "instances")


@pytest.mark.parametrize("model", [CameraModel(), CameraModel(320, 240, 80.0, pitch_down_deg=10.0)])
def test_ray_tables_are_the_camera_models_rays_bit_for_bit(model: CameraModel) -> None:
    camera = SyntheticCamera(RouteScene(np.array([[0.0, 0.0], [30.0, 0.0]]), model).legs[0].world, model)
    for yaw in (0.0, 0.3, -1.2, math.pi, 2.5, 0.3):  # 0.3 twice: the cached table
        expected = np.ascontiguousarray(model.pixel_rays_world(yaw).transpose(2, 0, 1), dtype=np.float32)
        assert np.array_equal(camera._rays(yaw), expected)


def test_a_ray_table_in_use_is_not_recycled() -> None:
    model = CameraModel(160, 120)
    camera = SyntheticCamera(RouteScene(np.array([[0.0, 0.0], [30.0, 0.0]]), model).legs[0].world, model)
    held = camera._rays(0.1)
    copy = held.copy()
    for k in range(6):  # evicts 0.1's table from the cache
        camera._rays(1.0 + k)
    assert np.array_equal(held, copy)


def _scene() -> RouteScene:
    mix = ObstacleMix(cars_per_100_m=20.0, cars_on_footpath_per_100_m=6.0, trees_per_100_m=12.0, low_branch_fraction=0.5,
                      pedestrians_per_100_m=15.0)
    return RouteScene(np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 30.0]]), CameraModel(), seed=3, mix=mix)


def test_straddling_boxes_render_as_if_the_whole_image_were_tested(monkeypatch) -> None:
    scene = _scene()
    leg = scene.legs[0]
    fast = SyntheticCamera(leg.world, scene.camera_model)
    full = SyntheticCamera(leg.world, scene.camera_model)
    w, h = full.camera.width_px, full.camera.height_px
    monkeypatch.setattr(full, "_clipped_rect", lambda *args: (0, 0, w, h))  # the plain method: test every pixel
    clipped = []
    original = SyntheticCamera._clipped_rect

    def counting(self, *args):
        rect = original(self, *args)
        clipped.append(rect)
        return rect

    monkeypatch.setattr(fast, "_clipped_rect", counting.__get__(fast))
    rng = np.random.default_rng(0)
    for _ in range(40):  # low, high and close to things: kerb pieces, cars and tree crowns across the camera plane
        position = (float(rng.uniform(-2.0, 40.0)), float(rng.uniform(-6.0, 5.0)), -float(rng.uniform(0.2, 5.0)))
        yaw = float(rng.uniform(-math.pi, math.pi))
        vip = (position[0] + float(rng.uniform(2.0, 8.0)), float(rng.uniform(-1.0, 2.0)))
        a = fast.render(position, yaw, vip)
        b = full.render(position, yaw, vip)
        for name in FIELDS:
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert a.rects == b.rects
    assert len([r for r in clipped if r != (0, 0, w, h)]) >= 5  # the shortcut was taken
