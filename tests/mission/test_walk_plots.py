"""The guided walk's report pictures: real map, real routes, real matplotlib output.

Each picture is written as a PNG and read back; the figure that was saved is
kept (by wrapping ``Figure.savefig``) so a test can look at what was drawn.
"""

from __future__ import annotations

import time

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from controllers.geometry import CameraModel, VipModel, derive_band
from mission.cues import turn_by_turn
from mission.plot import MAP_ATTRIBUTION, plot_route, street_graph_in_view
from mission.walk_plots import (
    COLLISIONS_GID,
    NO_SAMPLES,
    OUTSIDE_BAND_GID,
    WARNINGS_GID,
    allowed_interval,
    collision_runs,
    plot_band_over_time,
    plot_clearance_over_time,
)

START = (57.147814, -2.102293)  # Schoolhill
DESTINATION = (57.14916, -2.09757)  # Upperkirkgate


@pytest.fixture
def saved_figures(monkeypatch):
    """The figures saved during a test, in order."""
    figures: list[Figure] = []
    original = Figure.savefig

    def keep(self, *args, **kwargs):
        figures.append(self)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    return figures


def _png_shape(path):
    image = mpimg.imread(path)
    assert image.ndim == 3 and image.shape[2] in (3, 4)
    return image.shape


def _texts(fig):
    return [t.get_text() for t in fig.findobj(lambda a: hasattr(a, "get_text"))]


def _gid_points(fig, gid):
    return sum(len(a.get_xdata()) for a in fig.findobj(lambda a: a.get_gid() == gid and hasattr(a, "get_xdata")))


# --- the map --------------------------------------------------------------------------------------------
@pytest.fixture
def walk(distance_planner):
    """A first route, a closure half-way, and the route re-planned from just before it."""
    first = distance_planner.route(START, DESTINATION)
    lat, lon = first.latitudes_deg, first.longitudes_deg
    mid = len(lat) // 2
    closure = (float(lat[mid]), float(lon[mid]))
    assert distance_planner.block_near(*closure, 4.0)
    second = distance_planner.replan((float(lat[mid - 1]), float(lon[mid - 1])), first)
    return first, second, closure


def test_the_map_draws_the_osm_streets_with_osmnx_under_the_walk(tmp_path, network, walk, saved_figures):
    first, second, closure = walk
    lat, lon = first.latitudes_deg, first.longitudes_deg
    vip = (np.r_[lat, np.nan, lat[-1]], np.r_[lon, np.nan, lon[-1]])  # a lost fix is a gap, not a failure
    started = time.perf_counter()
    out = plot_route(tmp_path / "walk.png", network, second, original_route=first, routes={"re-plan 1": second},
                     closures=[closure], cues=turn_by_turn(second), tracks={"VIP": vip, "drone": (lat + 2e-5, lon)},
                     title="guided walk", view_margin_m=40.0)
    elapsed = time.perf_counter() - started
    assert out == tmp_path / "walk.png"
    height, width, _ = _png_shape(out)
    assert width >= 1000 and height >= 500
    assert elapsed < 5.0

    fig = saved_figures[-1]
    ax = fig.axes[0]
    streets = [c for c in ax.collections if isinstance(c, LineCollection) and c.get_label() != "closed way"]
    assert streets, "osmnx's street collection is missing"
    n_streets = len(streets[0].get_segments())
    assert n_streets > 50  # many more ways than the route's dozen edges
    assert n_streets < network.n_edges  # cropped to the view, not the whole map
    labels = ax.get_legend_handles_labels()[1]
    assert {"start", "destination", "VIP", "drone", "turn cue", "closed way"} <= set(labels)
    assert any(label.startswith("first route") for label in labels)
    assert any(label.startswith("re-planned route") for label in labels)
    assert "closure reported (1)" in labels
    assert not any(label.startswith("re-plan 1") for label in labels)  # the final route is not drawn twice
    assert MAP_ATTRIBUTION in _texts(fig) and "© OpenStreetMap contributors" in MAP_ATTRIBUTION
    west, east = ax.get_xlim()
    south, north = ax.get_ylim()
    assert west < min(lon) and east > max(lon) and south < min(lat) and north > max(lat)
    assert (east - west) < 0.02  # a few hundred metres, not the whole city centre
    assert ax.get_aspect() == pytest.approx(1.0 / np.cos(np.radians((south + north) / 2.0)))


def test_several_replanned_routes_each_get_a_labelled_line(tmp_path, network, walk, distance_planner, saved_figures):
    first, second, closure = walk
    third = distance_planner.route(START, DESTINATION)  # planned round the closure from the start
    plot_route(tmp_path / "walk.png", network, third, original_route=first, routes={"re-plan 1": second, "re-plan 2": third},
               closures=[closure], view_margin_m=30.0)
    labels = saved_figures[-1].axes[0].get_legend_handles_labels()[1]
    assert sum(label.startswith("re-plan 1") for label in labels) == 1
    assert not any(label.startswith("re-plan 2") for label in labels)  # it is the final route


def test_the_plan_picture_without_a_margin_shows_the_whole_map(tmp_path, network, distance_planner, saved_figures):
    route = distance_planner.route(START, DESTINATION)
    plot_route(tmp_path / "route.png", network, route)  # the `buddydrone plan` call
    ax = saved_figures[-1].axes[0]
    streets = next(c for c in ax.collections if isinstance(c, LineCollection))
    assert len(streets.get_segments()) == network.n_edges
    assert ax.get_title() == f"distance route, {route.length_m:.0f} m"


def test_the_street_crop_keeps_the_graph_crs_osmnx_needs(network):
    lat, lon = float(network.node_lat.mean()), float(network.node_lon.mean())
    view = (lon - 0.001, lat - 0.001, lon + 0.001, lat + 0.001)
    streets = street_graph_in_view(network, view)
    assert 0 < streets.number_of_edges() < network.n_edges
    assert streets.graph["crs"] == network.graph.graph["crs"]


# --- the band -------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def band():
    return derive_band(CameraModel(), VipModel())


def test_the_band_plot_highlights_the_samples_outside_the_band(tmp_path, band, saved_figures):
    target = band.largest_margin_point()
    t = np.arange(0.0, 60.0, 0.1)
    d = np.full(t.size, target.distance_m)
    h = np.full(t.size, target.height_above_head_m)
    d[(t >= 30.0) & (t < 32.0)] = 0.5  # 20 samples nearer than d_min_safe
    h[(t >= 2.0) & (t < 3.0)] = 20.0  # 10 samples too high, but before settling: not judged
    d[100] = np.nan  # skipped
    out = plot_band_over_time(tmp_path / "band.png", t, d, h, band, settled_at_s=5.0)
    height, width, _ = _png_shape(out)
    assert width >= 1000 and height >= 500
    fig = saved_figures[-1]
    assert _gid_points(fig, OUTSIDE_BAND_GID) == 3 * 20  # the d panel, the h' panel and the (d, h') plane
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert "outside the band: 20 of 549 (3.6 %)" in labels
    assert "d_min_safe: 20" in "\n".join(_texts(fig))
    assert "96.4 % of 549 samples in the band after settling" in fig.get_suptitle()


def test_the_shaded_range_agrees_with_band_contains(band):
    rng = np.random.default_rng(3)
    d, h = rng.uniform(0.0, 12.0, 300), rng.uniform(-1.0, 10.0, 300)
    d_low, d_high = allowed_interval(band, h, free_axis=0)
    h_low, h_high = allowed_interval(band, d, free_axis=1)
    for i in range(d.size):
        inside = band.contains(d[i], h[i], tol_m=1e-7)
        assert inside == bool(d_low[i] - 1e-7 <= d[i] <= d_high[i] + 1e-7)
        assert inside == bool(h_low[i] - 1e-7 <= h[i] <= h_high[i] + 1e-7)


def test_the_band_plot_of_no_samples_says_so(tmp_path, band, saved_figures):
    out = plot_band_over_time(tmp_path / "band.png", [], [], [], band)
    _png_shape(out)
    assert NO_SAMPLES in _texts(saved_figures[-1])
    with pytest.raises(ValueError, match="one value per sample"):
        plot_band_over_time(tmp_path / "bad.png", [0.0, 1.0], [5.0], [3.0, 3.0], band)


# --- the clearance --------------------------------------------------------------------------------------
def test_the_clearance_plot_marks_collisions_and_warnings(tmp_path, saved_figures):
    t = np.arange(0.0, 40.0, 0.1)
    clearance = 1.5 + np.sin(t / 3.0)
    clearance[100:105] = 0.0  # touching: one collision
    clearance[250:260] = -0.1  # inside the obstacle: another
    clearance[252] = np.nan  # a lost sample does not split it
    clearance[300:320] = np.inf  # nothing measured
    out = plot_clearance_over_time(tmp_path / "clearance.png", t, clearance, warnings_s=[8.0, 24.5, np.nan])
    height, width, _ = _png_shape(out)
    assert width >= 1000 and height >= 400
    fig = saved_figures[-1]
    ax = fig.axes[0]
    assert _gid_points(fig, COLLISIONS_GID) == 2
    assert "collision (2)" in ax.get_legend_handles_labels()[1]
    assert any(line.get_ydata()[0] == 0.0 and line.get_color() == "#d62728" for line in ax.get_lines()
               if line.get_label() == "touching (0 m)")
    warnings = [c for c in ax.collections if c.get_gid() == WARNINGS_GID]
    assert len(warnings) == 1 and len(warnings[0].get_segments()) == 2
    notes = _texts(fig)
    assert "warned 2.0 s before" in notes and "warned 0.5 s before" in notes
    assert "2 collision(s), 2 warning(s)" in ax.get_title()


def test_a_collision_threshold_above_zero_counts_near_misses():
    clearance = np.array([1.0, 0.2, 0.1, 0.5, 0.25, 1.0])
    assert collision_runs(clearance, 0.0) == []
    assert collision_runs(clearance, 0.3) == [(1, 2), (4, 4)]


def test_the_clearance_plot_of_no_samples_says_so(tmp_path, saved_figures):
    out = plot_clearance_over_time(tmp_path / "clearance.png", [0.0, 1.0], [np.nan, np.nan])
    _png_shape(out)
    assert NO_SAMPLES in _texts(saved_figures[-1])
