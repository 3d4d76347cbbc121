"""The walking graph as flat arrays, with edge shapes, a local metric frame and a spatial index.

Why not work on the networkx graph directly: routing, snapping, re-planning
and cues all need the same per-edge facts (real shape, length, street name,
bearing at each end, the edge walking the other way), and a point-to-edge
query that is fast.  This module computes them once per map.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np
import shapely
import shapely.ops
from shapely.geometry import Point

from flightstack.local_frame import LocalFrame
from mission.errors import InvalidCoordinateError, MapLoadError
from mission.geodesy import WGS84, check_lat_lon
from mission.osm_map import TAGGED_NODES_ATTR, is_feature_node, node_tags, tag_values

KEPT_TAGS = (
    "highway", "name", "ref", "sidewalk", "sidewalk:both", "sidewalk:left", "sidewalk:right", "footway", "crossing", "service",
    # route features (mission.route_features); ``reversed``: the edge runs against the OSM way (incline, handrail sides)
    "incline", "step_count", "handrail", "handrail:left", "handrail:right", "handrail:center", "ramp",
    "crossing_ref", "crossing:island", "crossing:signals", "crossing:markings", "tactile_paving", "kerb", "reversed",
)


@dataclass(frozen=True)
class TaggedNode:
    """An OSM node on an edge that carries feature tags (a crossing, a kerb): where it is and its tags."""

    osm_id: int
    latitude_deg: float
    longitude_deg: float
    tags: Mapping[str, str] = field(default_factory=dict, hash=False)


@dataclass(frozen=True)
class SnappedPoint:
    """Where a point lands on the walking graph.

    ``edge`` is a directed edge index, ``fraction`` the position along it
    (0 at its tail node, 1 at its head), ``distance_m`` how far the original
    point was from the way, ``latitude_deg``/``longitude_deg`` the point on the way.
    """

    edge: int
    fraction: float
    distance_m: float
    latitude_deg: float
    longitude_deg: float


class WalkNetwork:
    """Per-edge arrays of a walking graph (osmnx MultiDiGraph, WGS84)."""

    def __init__(self, graph: nx.MultiDiGraph) -> None:
        if graph.number_of_edges() == 0:
            raise MapLoadError("the walking graph has no edges")
        self.graph = graph
        self.node_ids: list[int] = list(graph.nodes)
        self.node_index: dict[int, int] = {node: i for i, node in enumerate(self.node_ids)}
        self.node_lat = np.array([float(graph.nodes[n]["y"]) for n in self.node_ids])
        self.node_lon = np.array([float(graph.nodes[n]["x"]) for n in self.node_ids])
        tails, heads, keys, lengths, tags, shapes_lat, shapes_lon = [], [], [], [], [], [], []
        for u, v, k, data in graph.edges(keys=True, data=True):
            tails.append(self.node_index[u])
            heads.append(self.node_index[v])
            keys.append(k)
            lengths.append(float(data.get("length", 0.0)))
            tags.append({t: data[t] for t in KEPT_TAGS if t in data})
            geometry = data.get("geometry")
            if geometry is not None:
                coords = np.asarray(geometry.coords, dtype=float)
                lon, lat = coords[:, 0], coords[:, 1]
            else:
                lat = np.array([self.node_lat[tails[-1]], self.node_lat[heads[-1]]])
                lon = np.array([self.node_lon[tails[-1]], self.node_lon[heads[-1]]])
            shapes_lat.append(lat)
            shapes_lon.append(lon)
        self.edge_tail = np.array(tails, dtype=np.int64)
        self.edge_head = np.array(heads, dtype=np.int64)
        self.edge_key: list[Any] = keys
        self.edge_length_m = np.maximum(np.array(lengths, dtype=float), 0.0)
        self.edge_tags: list[dict[str, Any]] = tags
        self.edge_lat: list[np.ndarray] = shapes_lat
        self.edge_lon: list[np.ndarray] = shapes_lon
        self.n_nodes = len(self.node_ids)
        self._collect_tagged_nodes()
        self.n_edges = len(tails)
        self._name_cache: dict[int, str | None] = {}
        self._compute_bearings()
        self._pair_reverse_edges()
        centre_lat = float((self.node_lat.min() + self.node_lat.max()) / 2)
        centre_lon = float((self.node_lon.min() + self.node_lon.max()) / 2)
        self.frame = LocalFrame(centre_lat, centre_lon, 0.0)
        self._build_spatial_index()

    # -- construction helpers ------------------------------------------------
    def _collect_tagged_nodes(self) -> None:
        """edge_tagged_nodes[e]: the feature nodes on edge e, tail to head (its end nodes and those merged into it)."""
        graph = self.graph
        self.node_tagged: dict[int, TaggedNode] = {}
        for n, data in graph.nodes(data=True):
            tags = node_tags(data)
            if is_feature_node(tags):
                self.node_tagged[n] = TaggedNode(int(n), float(data["y"]), float(data["x"]), tags)
        self.edge_tagged_nodes: list[tuple[TaggedNode, ...]] = []
        for u, v, data in graph.edges(data=True):
            found: list[TaggedNode] = []
            if u in self.node_tagged:
                found.append(self.node_tagged[u])
            found += _merged_tagged_nodes(data.get(TAGGED_NODES_ATTR))
            if v in self.node_tagged and v != u:
                found.append(self.node_tagged[v])
            self.edge_tagged_nodes.append(tuple(found))

    def _compute_bearings(self) -> None:
        """Geodesic azimuth at the start and at the end of every edge shape, degrees (one vectorised Geod call)."""
        counts = np.array([len(lat) for lat in self.edge_lat], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)])
        lat, lon = np.concatenate(self.edge_lat), np.concatenate(self.edge_lon)
        az, _, dist = WGS84.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
        az, dist = np.asarray(az) % 360.0, np.asarray(dist)
        first, last = offsets[:-1], offsets[1:] - 2  # first and last segment of each edge
        start, end = az[first].copy(), az[last].copy()
        # a zero-length first/last segment (duplicate vertex) has no direction: look further in
        for e in np.nonzero((dist[first] <= 1e-6) | (dist[last] <= 1e-6))[0]:
            segments = np.arange(first[e], last[e] + 1)
            moving = segments[dist[segments] > 1e-6]
            if len(moving):
                start[e], end[e] = az[moving[0]], az[moving[-1]]
        self.edge_start_bearing_deg = start
        self.edge_end_bearing_deg = end

    def _pair_reverse_edges(self) -> None:
        """edge_reverse[e]: the edge that walks the same way in the other direction (-1 if none)."""
        by_pair: dict[tuple[int, int], list[int]] = {}
        for e in range(self.n_edges):
            by_pair.setdefault((int(self.edge_tail[e]), int(self.edge_head[e])), []).append(e)
        reverse = np.full(self.n_edges, -1, dtype=np.int64)
        for e in range(self.n_edges):
            candidates = by_pair.get((int(self.edge_head[e]), int(self.edge_tail[e])), [])
            if candidates:
                reverse[e] = min(candidates, key=lambda c: abs(self.edge_length_m[c] - self.edge_length_m[e]))
        self.edge_reverse = reverse
        self.out_edges: list[list[int]] = [[] for _ in range(self.n_nodes)]
        self.in_edges: list[list[int]] = [[] for _ in range(self.n_nodes)]
        for e in range(self.n_edges):
            self.out_edges[int(self.edge_tail[e])].append(e)
            self.in_edges[int(self.edge_head[e])].append(e)

    def _build_spatial_index(self) -> None:
        counts = np.array([len(lat) for lat in self.edge_lat], dtype=np.int64)
        enu = self.frame.to_enu(np.concatenate(self.edge_lat), np.concatenate(self.edge_lon))
        self.edge_lines_enu = shapely.linestrings(enu[:, :2], indices=np.repeat(np.arange(self.n_edges), counts))
        self._line_length_enu = shapely.length(self.edge_lines_enu)
        self._tree = shapely.STRtree(self.edge_lines_enu)

    # -- queries ---------------------------------------------------------------
    def edge_name(self, edge: int) -> str | None:
        """Street name (or ref) of an edge; several names of a merged edge are joined with '/'."""
        cached = self._name_cache.get(edge, self)
        if cached is not self:
            return cached
        names = tag_values(self.edge_tags[edge].get("name")) or tag_values(self.edge_tags[edge].get("ref"))
        name = " / ".join(dict.fromkeys(names)) if names else None
        self._name_cache[edge] = name
        return name

    def edge_highway(self, edge: int) -> str:
        """The OSM highway type of an edge (the first one of a merged edge)."""
        value = self.edge_tags[edge].get("highway")
        if isinstance(value, str) and not value.startswith("["):
            return value
        values = tag_values(value)
        return values[0] if values else "unclassified"

    def edges_between(self, u_osm: int, v_osm: int) -> list[int]:
        """Directed edge indices from OSM node ``u_osm`` to ``v_osm``."""
        u, v = self.node_index.get(u_osm), self.node_index.get(v_osm)
        if u is None or v is None:
            return []
        return [e for e in self.out_edges[u] if int(self.edge_head[e]) == v]

    def _point_enu(self, latitude_deg: float, longitude_deg: float) -> Point:
        check_lat_lon(latitude_deg, longitude_deg)
        east, north, _ = self.frame.to_enu(latitude_deg, longitude_deg)
        return Point(float(east), float(north))

    def edges_within(self, latitude_deg: float, longitude_deg: float, radius_m: float) -> list[int]:
        """Directed edges whose shape passes within ``radius_m`` of a point."""
        if not (math.isfinite(radius_m) and radius_m >= 0):
            raise InvalidCoordinateError(f"radius must be a finite distance >= 0 m, got {radius_m}")
        point = self._point_enu(latitude_deg, longitude_deg)
        hits = self._tree.query(point, predicate="dwithin", distance=radius_m)
        return sorted(int(h) for h in hits)

    def snap(
        self,
        latitude_deg: float,
        longitude_deg: float,
        max_distance_m: float,
        excluded_edges: set[int] | frozenset[int] = frozenset(),
    ) -> SnappedPoint | None:
        """The nearest point on any edge not in ``excluded_edges``, or None when none is within ``max_distance_m``."""
        point = self._point_enu(latitude_deg, longitude_deg)
        hits = self._tree.query(point, predicate="dwithin", distance=max_distance_m)
        hits = np.array([h for h in hits if int(h) not in excluded_edges], dtype=np.int64)
        if len(hits) == 0:
            return None
        distances = shapely.distance(self.edge_lines_enu[hits], point)
        # prefer the lowest edge index among equal distances, so both twins of a way snap the same
        best_dist = distances.min()
        edge = int(hits[np.nonzero(distances <= best_dist + 1e-9)[0]].min())
        line = self.edge_lines_enu[edge]
        along = float(line.project(point))
        total = float(self._line_length_enu[edge])
        fraction = 0.0 if total <= 0 else min(1.0, max(0.0, along / total))
        on_line = line.interpolate(along)
        lat, lon, _ = self.frame.from_enu(on_line.x, on_line.y, 0.0)
        return SnappedPoint(edge, fraction, float(best_dist), float(lat), float(lon))

    def edge_shape(self, edge: int, from_fraction: float = 0.0, to_fraction: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Latitudes and longitudes of the part of an edge between two fractions of its length (from <= to)."""
        if from_fraction <= 0.0 and to_fraction >= 1.0:
            return self.edge_lat[edge].copy(), self.edge_lon[edge].copy()
        line = self.edge_lines_enu[edge]
        total = float(self._line_length_enu[edge])
        part = shapely.ops.substring(line, from_fraction * total, to_fraction * total)
        coords = np.asarray(part.coords if part.geom_type == "LineString" else [part.coords[0], part.coords[0]], dtype=float)
        lla = self.frame.from_enu(coords[:, 0], coords[:, 1], np.zeros(len(coords)))
        lat, lon = lla[:, 0], lla[:, 1]
        # keep the original vertices exactly at the shape's own ends
        if from_fraction <= 0.0:
            lat[0], lon[0] = self.edge_lat[edge][0], self.edge_lon[edge][0]
        if to_fraction >= 1.0:
            lat[-1], lon[-1] = self.edge_lat[edge][-1], self.edge_lon[edge][-1]
        return lat, lon


def _merged_tagged_nodes(value: Any) -> list[TaggedNode]:
    """The ``tagged_nodes`` edge attribute (JSON text, see :data:`mission.osm_map.TAGGED_NODES_ATTR`) as nodes; [] if absent or unreadable."""
    if value is None:
        return []
    try:
        rows = json.loads(value) if isinstance(value, str) else value
        return [TaggedNode(int(n), float(lat), float(lon), {str(k): str(v) for k, v in dict(tags).items()}) for n, lat, lon, tags in rows]
    except (TypeError, ValueError, KeyError):
        return []
