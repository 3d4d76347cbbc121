"""A PNG of the walk's map: OSM streets, planned and re-planned routes, closures, tracks and cues.

Why osmnx draws the streets: the walking graph *is* an osmnx graph (WGS84,
node ``x``/``y`` in degrees, edge ``geometry`` on simplified edges), and
``osmnx.plot_graph`` draws every edge along its real shape, as the map's own
library would; we only add what belongs to the walk on top.

Why matplotlib's object API on an Agg canvas (not pyplot): it draws without a
display (servers, CI), keeps no global figure state to leak or close, and
never switches the backend of a process that imports this module.  The figure
carries the OSM attribution the ODbL asks for.

Coordinates stay in degrees (longitude on x, latitude on y) with the axes'
aspect set to ``1 / cos(latitude)``, so a metre east and a metre north have
the same length on the picture; a scale bar gives metres.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import networkx as nx
import numpy as np
import osmnx as ox
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from mission.network import WalkNetwork
from mission.osm_map import OSM_ATTRIBUTION
from mission.routing import Route

if TYPE_CHECKING:
    from mission.cues import Cue

METRES_PER_DEG_LAT = 111_320.0
"""Metres per degree of latitude (mean); a degree of longitude is this times cos(latitude)."""

MAP_ATTRIBUTION = f"Map data {OSM_ATTRIBUTION} (ODbL)"
"""The line every map picture carries (ODbL 1.0 attribution)."""

STREET_COLOUR = "#c4c4c4"
CLOSED_COLOUR = "#d62728"
FIRST_ROUTE_COLOUR = "#ff7f0e"
ROUTE_COLOUR = "#1f77b4"
REPLAN_COLOURS = ("#9467bd", "#8c564b", "#bcbd22", "#17a589")
TRACK_COLOURS = ("#17becf", "#e377c2", "#555555", "#7f3fbf")

Track = tuple[Sequence[float], Sequence[float]]
"""(latitudes_deg, longitudes_deg) of a walked or flown path."""


def plot_route(
    path: str | Path,
    network: WalkNetwork,
    route: Route,
    *,
    original_route: Route | None = None,
    routes: Mapping[str, Route] | None = None,
    closures: Sequence[tuple[float, float]] | None = None,
    cues: Sequence[Cue] | None = None,
    title: str | None = None,
    dpi: int = 150,
    tracks: Mapping[str, Track] | None = None,
    view_margin_m: float | None = None,
) -> Path:
    """Draw the OSM streets (light grey, by osmnx) and the walk over them; write a PNG and return its path.

    ``route``: the route in force at the end (solid blue; "re-planned route" once anything was
    re-planned).  ``original_route``: the first route planned (dashed orange).  ``routes``: the
    routes planned in between, label -> route, each in its own colour (a route that is ``route``
    or ``original_route`` itself is not drawn twice).  ``closures``: (lat_deg, lon_deg) where a
    closure was reported (red X); the ways the planner closed (every route's ``blocked_edges``)
    are drawn as thick red lines.  ``tracks``: flown or walked paths, label -> (latitudes,
    longitudes), e.g. the VIP's fixes and the drone's positions; NaN fixes are skipped (a gap).
    ``cues``: turn-by-turn cues; turns and bears are marked and named.  Start (green circle) is
    the first route's start, destination (black square) the final route's end.

    ``view_margin_m``: show only the walk (routes, tracks, closures) with this many metres of
    streets round it; None shows the whole map.  Only the streets that reach into the view are
    handed to osmnx, so a big downloaded map costs no more than the part on the picture.
    """
    path = Path(path)
    drawn_routes = _routes_to_draw(route, original_route, routes)
    view = _view_bbox(network, drawn_routes, tracks, closures, view_margin_m)
    fig = Figure(figsize=_figure_size(view), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    _draw_streets(ax, network, view)
    _draw_closed_ways(ax, network, drawn_routes)
    for label, drawn, style in drawn_routes:
        if len(drawn.latitudes_deg):
            ax.plot(drawn.longitudes_deg, drawn.latitudes_deg, label=f"{label} ({drawn.length_m:.0f} m)", **style)
    _draw_tracks(ax, tracks)
    _draw_closures(ax, closures)
    _draw_cues(ax, cues)
    _draw_ends(ax, original_route or route, route)
    _finish_axes(ax, view)
    ax.set_title(title or f"{route.cost_model} route, {route.length_m:.0f} m")
    fig.text(0.99, 0.01, MAP_ATTRIBUTION, ha="right", va="bottom", fontsize=8)
    fig.savefig(path, dpi=dpi)
    return path


def _routes_to_draw(route: Route, original_route: Route | None, routes: Mapping[str, Route] | None) -> list[tuple[str, Route, dict]]:
    """(label, route, line style) in drawing order: first route, the re-plans in between, the final route on top."""
    out: list[tuple[str, Route, dict]] = []
    if original_route is not None and original_route is not route:
        out.append(("first route", original_route, {"ls": "--", "color": FIRST_ROUTE_COLOUR, "lw": 2.0, "zorder": 4}))
    middle = [(label, r) for label, r in (routes or {}).items() if r is not route and r is not original_route]
    for (label, r), colour in zip(middle, _cycle(REPLAN_COLOURS, len(middle))):
        out.append((label, r, {"ls": "-.", "color": colour, "lw": 2.0, "zorder": 4}))
    final = "re-planned route" if out else "route"
    out.append((final, route, {"ls": "-", "color": ROUTE_COLOUR, "lw": 2.5, "zorder": 5}))
    return out


def _cycle(colours: Sequence[str], n: int) -> list[str]:
    return [colours[i % len(colours)] for i in range(n)]


def _finite_pairs(lats: Sequence[float], lons: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """The (lat, lon) pairs with both values finite."""
    lat, lon = np.asarray(lats, dtype=float).ravel(), np.asarray(lons, dtype=float).ravel()
    if lat.shape != lon.shape:
        raise ValueError(f"a track needs as many latitudes as longitudes, got {lat.size} and {lon.size}")
    keep = np.isfinite(lat) & np.isfinite(lon)
    return lat[keep], lon[keep]


def _view_bbox(
    network: WalkNetwork,
    drawn_routes: list[tuple[str, Route, dict]],
    tracks: Mapping[str, Track] | None,
    closures: Sequence[tuple[float, float]] | None,
    view_margin_m: float | None,
) -> tuple[float, float, float, float]:
    """(west, south, east, north) in degrees: the walk plus ``view_margin_m``, or the whole map when None or nothing to show."""
    lats = [r.latitudes_deg for _, r, _ in drawn_routes]
    lons = [r.longitudes_deg for _, r, _ in drawn_routes]
    for track in (tracks or {}).values():
        lat, lon = _finite_pairs(*track)
        lats.append(lat)
        lons.append(lon)
    if closures:
        lat, lon = _finite_pairs([c[0] for c in closures], [c[1] for c in closures])
        lats.append(lat)
        lons.append(lon)
    lat_all, lon_all = np.concatenate(lats), np.concatenate(lons)
    if view_margin_m is None or lat_all.size == 0:
        lat_all = np.concatenate([lat_all, network.node_lat])
        lon_all = np.concatenate([lon_all, network.node_lon])
        margin_m = 0.02 * (float(lat_all.max() - lat_all.min()) * METRES_PER_DEG_LAT)
    else:
        if not (math.isfinite(view_margin_m) and view_margin_m >= 0):
            raise ValueError(f"view_margin_m must be a finite distance >= 0 m, got {view_margin_m}")
        margin_m = view_margin_m
    dlat = margin_m / METRES_PER_DEG_LAT
    dlon = dlat / math.cos(math.radians(float(lat_all.mean())))
    return (float(lon_all.min()) - dlon, float(lat_all.min()) - dlat, float(lon_all.max()) + dlon, float(lat_all.max()) + dlat)


def street_graph_in_view(network: WalkNetwork, view: tuple[float, float, float, float]) -> nx.MultiDiGraph:
    """The walking graph's edges whose shape's bounding box reaches into ``view`` (west, south, east, north, degrees).

    A view of the network's own osmnx graph (no copy); it carries the graph's ``crs``
    (EPSG:4326 is filled in for a graph built without one), which ``osmnx.plot_graph`` needs.
    """
    west, south, east, north = view
    keys = []
    for e in range(network.n_edges):
        lat, lon = network.edge_lat[e], network.edge_lon[e]
        if lon.max() >= west and lon.min() <= east and lat.max() >= south and lat.min() <= north:
            keys.append((network.node_ids[network.edge_tail[e]], network.node_ids[network.edge_head[e]], network.edge_key[e]))
    graph = network.graph.edge_subgraph(keys)
    if "crs" not in graph.graph:
        graph = nx.MultiDiGraph(graph)
        graph.graph["crs"] = "epsg:4326"
    return graph


def _draw_streets(ax: Axes, network: WalkNetwork, view: tuple[float, float, float, float]) -> None:
    streets = street_graph_in_view(network, view)
    if streets.number_of_edges() == 0:
        return
    ox.plot_graph(streets, ax=ax, show=False, close=False, save=False, bgcolor="white", node_size=0,
                  edge_color=STREET_COLOUR, edge_linewidth=0.8, bbox=view)
    ax.plot([], [], color=STREET_COLOUR, lw=0.8, label="OSM walkable ways")  # legend entry for osmnx's collection


def _draw_closed_ways(ax: Axes, network: WalkNetwork, drawn_routes: list[tuple[str, Route, dict]]) -> None:
    blocked = sorted(set().union(*(r.blocked_edges for _, r, _ in drawn_routes)))
    if blocked:
        segments = [np.column_stack([network.edge_lon[e], network.edge_lat[e]]) for e in blocked]
        ax.add_collection(LineCollection(segments, colors=CLOSED_COLOUR, linewidths=3.0, zorder=3, label="closed way"))


def _draw_tracks(ax: Axes, tracks: Mapping[str, Track] | None) -> None:
    items = list((tracks or {}).items())
    for (label, (lats, lons)), colour in zip(items, _cycle(TRACK_COLOURS, len(items))):
        lat, lon = np.asarray(lats, dtype=float).ravel(), np.asarray(lons, dtype=float).ravel()
        if lat.shape != lon.shape:
            raise ValueError(f"track {label!r} needs as many latitudes as longitudes, got {lat.size} and {lon.size}")
        if np.any(np.isfinite(lat) & np.isfinite(lon)):
            ax.plot(lon, lat, "-", color=colour, lw=1.2, alpha=0.9, zorder=6, label=label)  # NaN: a gap in the line


def _draw_closures(ax: Axes, closures: Sequence[tuple[float, float]] | None) -> None:
    if not closures:
        return
    lat, lon = _finite_pairs([c[0] for c in closures], [c[1] for c in closures])
    if lat.size:
        ax.plot(lon, lat, "X", color=CLOSED_COLOUR, markeredgecolor="black", markersize=13, ls="none", zorder=8,
                label=f"closure reported ({lat.size})")


def _draw_cues(ax: Axes, cues: Sequence[Cue] | None) -> None:
    turns = [c for c in cues or [] if c.action.startswith(("turn", "bear"))]
    if not turns:
        return
    ax.plot([c.longitude_deg for c in turns], [c.latitude_deg for c in turns], "^", color="black", markersize=5, ls="none",
            zorder=7, label="turn cue")
    for cue in turns:
        ax.annotate(f"{cue.action} onto {cue.onto}", (cue.longitude_deg, cue.latitude_deg), fontsize=6, zorder=7,
                    xytext=(4, 4), textcoords="offset points")


def _draw_ends(ax: Axes, first: Route, last: Route) -> None:
    if len(first.latitudes_deg):
        ax.plot(first.longitudes_deg[0], first.latitudes_deg[0], "o", color="#2ca02c", markeredgecolor="black",
                markersize=10, zorder=9, label="start")
    if len(last.latitudes_deg):
        ax.plot(last.longitudes_deg[-1], last.latitudes_deg[-1], "s", color="black", markersize=9, zorder=9, label="destination")


def _figure_size(view: tuple[float, float, float, float], width_in: float = 9.0) -> tuple[float, float]:
    """Inches: 9 wide, as tall as the view's north-south : east-west extent in metres asks (4 to 12), plus title and labels."""
    west, south, east, north = view
    width_m = (east - west) * METRES_PER_DEG_LAT * math.cos(math.radians((south + north) / 2.0))
    height_m = (north - south) * METRES_PER_DEG_LAT
    return width_in, min(12.0, max(4.0, 0.85 * width_in * height_m / max(width_m, 1e-9) + 1.3))


def _scale_bar_m(width_m: float) -> float:
    """The largest round length within a quarter of the view's width, metres (at least 1 m)."""
    lengths = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10_000, 20_000, 50_000)
    return float(max([length for length in lengths if length <= width_m / 4.0], default=1))


def _finish_axes(ax: Axes, view: tuple[float, float, float, float]) -> None:
    """Limits, equal-metre aspect, axes labels, scale bar and legend (osmnx hides the axes; a report wants them)."""
    west, south, east, north = view
    ax.set_xlim(west, east)
    ax.set_ylim(south, north)
    cos_lat = math.cos(math.radians((south + north) / 2.0))
    ax.set_aspect(1.0 / cos_lat)
    ax.get_xaxis().set_visible(True)
    ax.get_yaxis().set_visible(True)
    for spine in ax.spines.values():
        spine.set_visible(True)
    ax.tick_params(which="both", direction="out", labelsize=7)
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.set_xlabel("longitude (deg)")
    ax.set_ylabel("latitude (deg)")
    metres_per_deg_lon = METRES_PER_DEG_LAT * cos_lat
    bar_m = _scale_bar_m((east - west) * metres_per_deg_lon)
    ax.add_artist(AnchoredSizeBar(ax.transData, bar_m / metres_per_deg_lon, f"{bar_m:.0f} m", "lower right",
                                  pad=0.5, frameon=True, size_vertical=0.0, fontproperties={"size": 8}))
    ax.legend(loc="best", fontsize=7, framealpha=0.9)
