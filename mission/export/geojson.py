"""GeoJSON (RFC 7946) of a route, its waypoints, cues, closures and the route it replaced.

Why one FeatureCollection with a ``kind`` property: any GIS viewer (QGIS,
geojson.io) shows the whole situation of a re-plan at once and can style by kind.
Coordinates are [longitude, latitude] as RFC 7946 requires.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mission.cues import Cue
from mission.network import WalkNetwork
from mission.osm_map import OSM_ATTRIBUTION, OSM_LICENCE
from mission.routing import DEFAULT_WALKING_SPEED_M_S, Route
from mission.waypoints import Waypoints


def _line(lat, lon) -> dict[str, Any]:
    return {"type": "LineString", "coordinates": [[float(x), float(y)] for y, x in zip(lat, lon)]}


def route_geojson(
    route: Route,
    *,
    waypoints: Waypoints | None = None,
    cues: list[Cue] | None = None,
    network: WalkNetwork | None = None,
    original_route: Route | None = None,
    walking_speed_m_s: float = DEFAULT_WALKING_SPEED_M_S,
) -> dict[str, Any]:
    """A FeatureCollection: the route, optional waypoints/cues, blocked edges (needs ``network``) and the original route."""
    features: list[dict[str, Any]] = [{
        "type": "Feature",
        "geometry": _line(route.latitudes_deg, route.longitudes_deg),
        "properties": {
            "kind": "route",
            "length_m": route.length_m,
            "cost": route.cost,
            "cost_model": route.cost_model,
            "algorithm": route.algorithm,
            "walking_time_s": route.walking_time_s(walking_speed_m_s),
            "streets": [leg.name for leg in route.legs if leg.name],
        },
    }]
    if original_route is not None:
        features.append({
            "type": "Feature",
            "geometry": _line(original_route.latitudes_deg, original_route.longitudes_deg),
            "properties": {"kind": "original_route", "length_m": original_route.length_m, "cost": original_route.cost},
        })
    if waypoints is not None:
        for i in range(len(waypoints)):
            features.append({
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [float(waypoints.longitudes_deg[i]), float(waypoints.latitudes_deg[i])]},
                "properties": {
                    "kind": "waypoint", "index": i, "along_m": float(waypoints.along_m[i]),
                    "north_m": float(waypoints.north_m[i]), "east_m": float(waypoints.east_m[i]), "down_m": float(waypoints.down_m[i]),
                },
            })
    for cue in cues or []:
        features.append({
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [cue.longitude_deg, cue.latitude_deg]},
            "properties": {"kind": "cue", "along_m": cue.along_m, "turn_deg": cue.turn_deg, "action": cue.action, "onto": cue.onto, "text": cue.text()},
        })
    if network is not None:
        shown: set[int] = set()
        for edge in sorted(route.blocked_edges):
            reverse = int(network.edge_reverse[edge])
            if reverse in shown:
                continue  # one feature per closed way, not per direction
            shown.add(edge)
            features.append({
                "type": "Feature",
                "geometry": _line(network.edge_lat[edge], network.edge_lon[edge]),
                "properties": {
                    "kind": "blocked", "edge": edge, "name": network.edge_name(edge),
                    "u": network.node_ids[int(network.edge_tail[edge])], "v": network.node_ids[int(network.edge_head[edge])],
                },
            })
    return {
        "type": "FeatureCollection",
        "features": features,
        "attribution": OSM_ATTRIBUTION,
        "license": OSM_LICENCE,
    }


def write_geojson(path: str | Path, document: dict[str, Any]) -> Path:
    path = Path(path)
    path.write_text(json.dumps(document, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return path
