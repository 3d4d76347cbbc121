"""A PNG of the map, the route, the closed ways and the re-planned route.

Why matplotlib with the Agg backend: it draws without a display (servers, CI)
and the figure carries the OSM attribution the ODbL asks for.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from mission.cues import Cue  # noqa: E402
from mission.network import WalkNetwork  # noqa: E402
from mission.osm_map import OSM_ATTRIBUTION  # noqa: E402
from mission.routing import Route  # noqa: E402


def plot_route(
    path: str | Path,
    network: WalkNetwork,
    route: Route,
    *,
    original_route: Route | None = None,
    cues: list[Cue] | None = None,
    title: str | None = None,
    dpi: int = 150,
    tracks: dict[str, tuple[Sequence[float], Sequence[float]]] | None = None,
    view_margin_m: float | None = None,
) -> Path:
    """Draw the walking network (grey), closed ways (red), the original route (dashed) and the route (blue).

    ``tracks``: flown or walked paths to draw over it, label -> (latitudes, longitudes), e.g. the
    VIP's fixes and the drone's positions of a guided walk.  ``view_margin_m``: show only the route
    and tracks with this much of the streets round them (None: the whole map)."""
    path = Path(path)
    fig, ax = plt.subplots(figsize=(8, 8))
    try:
        segments = [list(zip(network.edge_lon[e], network.edge_lat[e])) for e in range(network.n_edges)]
        ax.add_collection(LineCollection(segments, colors="#b0b0b0", linewidths=0.8, zorder=1))
        blocked = sorted(route.blocked_edges)
        if blocked:
            ax.add_collection(LineCollection([segments[e] for e in blocked], colors="#d62728", linewidths=3.0, zorder=3, label="closed"))
        if original_route is not None:
            ax.plot(original_route.longitudes_deg, original_route.latitudes_deg, "--", color="#ff7f0e", linewidth=2.0, zorder=4,
                    label=f"first route ({original_route.length_m:.0f} m)")
        label = "re-planned route" if original_route is not None else "route"
        ax.plot(route.longitudes_deg, route.latitudes_deg, "-", color="#1f77b4", linewidth=2.5, zorder=5, label=f"{label} ({route.length_m:.0f} m)")
        if len(route.latitudes_deg):
            ax.plot(route.longitudes_deg[0], route.latitudes_deg[0], "o", color="#2ca02c", markersize=9, zorder=6, label="start")
            ax.plot(route.longitudes_deg[-1], route.latitudes_deg[-1], "s", color="#9467bd", markersize=9, zorder=6, label="destination")
        for (label, (lats, lons)), colour in zip((tracks or {}).items(), ("#17becf", "#e377c2", "#8c564b")):
            if len(lats):
                ax.plot(lons, lats, "-", color=colour, linewidth=1.2, alpha=0.9, zorder=6, label=label)
        for cue in cues or []:
            if cue.action.startswith(("turn", "bear")):
                ax.annotate(cue.onto, (cue.longitude_deg, cue.latitude_deg), fontsize=6, zorder=7, xytext=(3, 3), textcoords="offset points")
        ax.autoscale_view()
        if view_margin_m is not None and len(route.latitudes_deg):
            lats = np.concatenate([route.latitudes_deg, *[np.asarray(t[0], float) for t in (tracks or {}).values() if len(t[0])]])
            lons = np.concatenate([route.longitudes_deg, *[np.asarray(t[1], float) for t in (tracks or {}).values() if len(t[1])]])
            dlat = view_margin_m / 111_320.0
            dlon = dlat / math.cos(math.radians(float(np.mean(lats))))
            ax.set_xlim(float(lons.min()) - dlon, float(lons.max()) + dlon)
            ax.set_ylim(float(lats.min()) - dlat, float(lats.max()) + dlat)
        mid_lat = float(network.node_lat.mean())
        ax.set_aspect(1.0 / math.cos(math.radians(mid_lat)))
        ax.set_xlabel("longitude (deg)")
        ax.set_ylabel("latitude (deg)")
        ax.set_title(title or f"{route.cost_model} route, {route.length_m:.0f} m")
        ax.legend(loc="upper left", fontsize=8)
        fig.text(0.99, 0.01, f"Map data {OSM_ATTRIBUTION} (ODbL)", ha="right", va="bottom", fontsize=8)
        fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)
    return path
