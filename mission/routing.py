"""Walking routes between two points, with closures that stay closed for the rest of the walk.

Why a planner object: a guided walk plans once, then re-plans from wherever
the VIP is whenever the drone reports a closure.  The planner keeps the map's
search graphs, the chosen cost and the set of blocked edges; each re-plan is
one search on those graphs with the blocked edges' weights set to infinity
(the paper's rule), so a blocked edge is never used again.

Routes start and end at the points given, not at the nearest intersection:
each point is snapped onto the nearest walkable edge and the route begins and
ends part-way along it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np

from mission.errors import InvalidCoordinateError, NoRouteError, PointOffMapError
from mission.geodesy import check_lat_lon, signed_turn_deg
from mission.network import SnappedPoint, TaggedNode, WalkNetwork
from mission.search import CsrSearchGraph, SearchResult
from mission.walkability import CostModel, is_major_road, turn_penalty_m, way_factor
from perception.vip_model import VipModel

ALGORITHMS = ("dijkstra", "astar")
DEFAULT_MAX_SNAP_DISTANCE_M = 50.0
DEFAULT_WALKING_SPEED_M_S = VipModel().walking_speed_m_s
"""The VIP model's nominal speed (perception.vip_model): the time estimate assumes the pace the band is built for."""


@dataclass(frozen=True)
class RouteLeg:
    """One edge of a route (or the part of it that is walked), tail to head in walking order.

    ``tags``: the edge's OSM tags (:data:`mission.network.KEPT_TAGS`); ``tagged_nodes``:
    the crossing and kerb nodes on the whole edge, tail to head (the walked part may be
    shorter: :func:`mission.route_features.route_features` keeps those on it).
    """

    edge: int
    from_node: int
    to_node: int
    name: str | None
    highway: str
    latitudes_deg: np.ndarray
    longitudes_deg: np.ndarray
    length_m: float
    cost: float
    tags: Mapping[str, Any] = field(default_factory=dict)
    tagged_nodes: tuple[TaggedNode, ...] = ()


@dataclass(frozen=True)
class Route:
    """A walkable route: its legs, its length and its cost under ``cost_model``."""

    legs: tuple[RouteLeg, ...]
    length_m: float
    cost: float
    cost_model: str
    algorithm: str
    start: SnappedPoint | None = None
    end: SnappedPoint | None = None
    blocked_edges: frozenset[int] = field(default_factory=frozenset)

    @property
    def edges(self) -> list[int]:
        return [leg.edge for leg in self.legs]

    @property
    def nodes(self) -> list[int]:
        """OSM ids of the intersections passed, in order (the ends of partial legs included)."""
        if not self.legs:
            return []
        return [self.legs[0].from_node] + [leg.to_node for leg in self.legs]

    @property
    def latitudes_deg(self) -> np.ndarray:
        return self._joined()[0]

    @property
    def longitudes_deg(self) -> np.ndarray:
        return self._joined()[1]

    def _joined(self) -> tuple[np.ndarray, np.ndarray]:
        lats: list[np.ndarray] = []
        lons: list[np.ndarray] = []
        for i, leg in enumerate(self.legs):
            skip = 1 if i > 0 else 0  # a leg starts where the previous one ended
            lats.append(leg.latitudes_deg[skip:])
            lons.append(leg.longitudes_deg[skip:])
        if not lats:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(lats), np.concatenate(lons)

    def walking_time_s(self, walking_speed_m_s: float = DEFAULT_WALKING_SPEED_M_S) -> float:
        """Estimated walking time, seconds."""
        if not (math.isfinite(walking_speed_m_s) and walking_speed_m_s > 0):
            raise InvalidCoordinateError(f"walking speed must be > 0 m/s, got {walking_speed_m_s}")
        return self.length_m / walking_speed_m_s


@dataclass(frozen=True)
class _Piece:
    """A partial edge at a route's start or end: which edge, which fractions, what it costs."""

    edge: int
    from_fraction: float
    to_fraction: float
    cost: float


class RoutePlanner:
    """Plans and re-plans walking routes on one map under one cost model.

    ``max_snap_distance_m`` is how far a start, destination or VIP position
    may be from the nearest walkable way before it is refused as off the map.
    """

    def __init__(
        self,
        network: WalkNetwork | nx.MultiDiGraph,
        cost_model: CostModel | str = "distance",
        max_snap_distance_m: float = DEFAULT_MAX_SNAP_DISTANCE_M,
    ) -> None:
        self.network = network if isinstance(network, WalkNetwork) else WalkNetwork(network)
        self.cost_model = CostModel.named(cost_model) if isinstance(cost_model, str) else cost_model
        if not (math.isfinite(max_snap_distance_m) and max_snap_distance_m > 0):
            raise InvalidCoordinateError(f"max snap distance must be > 0 m, got {max_snap_distance_m}")
        self.max_snap_distance_m = float(max_snap_distance_m)
        self._blocked: set[int] = set()
        net = self.network
        weights = self.cost_model.weights
        if weights is None:
            self.edge_cost = net.edge_length_m.copy()
        else:
            factors = np.array([way_factor(tags, weights) for tags in net.edge_tags])
            self.edge_cost = net.edge_length_m * factors
        self._build_node_graph()
        self._edge_graph: CsrSearchGraph | None = None
        if self.cost_model.uses_transitions:
            self._build_edge_graph()

    # -- search graphs -------------------------------------------------------
    def _build_node_graph(self) -> None:
        """Intersections as states; parallel edges collapse to the cheapest open one."""
        net = self.network
        pair_codes = net.edge_tail * net.n_nodes + net.edge_head
        unique_codes, self._edge_pair = np.unique(pair_codes, return_inverse=True)
        order = np.argsort(self._edge_pair, kind="stable")
        bounds = np.searchsorted(self._edge_pair[order], np.arange(len(unique_codes) + 1))
        self._pair_edges = [order[bounds[p]:bounds[p + 1]] for p in range(len(unique_codes))]
        by_pair_then_cost = np.lexsort((self.edge_cost, self._edge_pair))
        first_of_pair = np.searchsorted(self._edge_pair[by_pair_then_cost], np.arange(len(unique_codes)))
        pair_best = by_pair_then_cost[first_of_pair].astype(np.int64)
        self._pair_best_edge = pair_best
        self._node_graph = CsrSearchGraph(
            net.n_nodes, unique_codes // net.n_nodes, unique_codes % net.n_nodes, self.edge_cost[pair_best],
            net.node_lat, net.node_lon,
        )

    def transition_penalty(self, arriving_edge: int, leaving_edge: int) -> float:
        """Extra cost (m) of going from one edge onto the next at their shared node: turns and major-road crossings."""
        weights = self.cost_model.weights
        if weights is None:
            return 0.0
        net = self.network
        penalty = turn_penalty_m(signed_turn_deg(net.edge_end_bearing_deg[arriving_edge], net.edge_start_bearing_deg[leaving_edge]), weights)
        if weights.major_road_crossing_penalty_m > 0:
            tags_in, tags_out = net.edge_tags[arriving_edge], net.edge_tags[leaving_edge]
            if not is_major_road(tags_in) and not is_major_road(tags_out):
                node = int(net.edge_head[arriving_edge])
                own = {arriving_edge, leaving_edge, int(net.edge_reverse[arriving_edge]), int(net.edge_reverse[leaving_edge])}
                if any(e not in own and is_major_road(net.edge_tags[e]) for e in net.out_edges[node]):
                    penalty += weights.major_road_crossing_penalty_m
        return penalty

    def _build_edge_graph(self) -> None:
        """Directed edges as states (the line graph), so turn and crossing penalties can be costed exactly."""
        net = self.network
        tails, heads, weights = [], [], []
        for node in range(net.n_nodes):
            for arriving in net.in_edges[node]:
                for leaving in net.out_edges[node]:
                    if leaving == net.edge_reverse[arriving]:
                        continue  # no U-turn onto the way just walked
                    tails.append(arriving)
                    heads.append(leaving)
                    weights.append(self.edge_cost[leaving] + self.transition_penalty(arriving, leaving))
        heads_arr = np.array(heads, dtype=np.int64)
        self._transition_penalty = np.array(weights) - self.edge_cost[heads_arr] if weights else np.zeros(0)
        self._transition_head = heads_arr
        order = np.argsort(heads_arr, kind="stable")
        bounds = np.searchsorted(heads_arr[order], np.arange(net.n_edges + 1))
        self._arcs_into_edge = [order[bounds[e]:bounds[e + 1]] for e in range(net.n_edges)]
        self._edge_graph = CsrSearchGraph(
            net.n_edges, np.array(tails, dtype=np.int64), heads_arr, np.array(weights, dtype=float),
            net.node_lat[net.edge_head], net.node_lon[net.edge_head],
        )

    # -- closures --------------------------------------------------------------
    @property
    def blocked_edges(self) -> frozenset[int]:
        return frozenset(self._blocked)

    def block_edges(self, edges: Sequence[int]) -> list[int]:
        """Close edges (and the same ways walked the other way) for every later route; returns the newly closed edges."""
        net = self.network
        new: set[int] = set()
        for edge in edges:
            for e in (int(edge), int(net.edge_reverse[int(edge)])):
                if e >= 0 and e not in self._blocked:
                    new.add(e)
        if not new:
            return []
        self._blocked |= new
        touched_pairs = sorted({int(self._edge_pair[e]) for e in new})
        pair_weights = []
        for pair in touched_pairs:
            open_edges = [e for e in self._pair_edges[pair] if int(e) not in self._blocked]
            if open_edges:
                best = min(open_edges, key=lambda e: self.edge_cost[e])
                self._pair_best_edge[pair] = best
                pair_weights.append(self.edge_cost[best])
            else:
                pair_weights.append(math.inf)
        self._node_graph.set_arc_weights(touched_pairs, pair_weights)
        if self._edge_graph is not None:
            arcs = np.concatenate([self._arcs_into_edge[e] for e in new])
            self._edge_graph.set_arc_weights(arcs, np.full(len(arcs), math.inf))
        return sorted(new)

    def block_edge(self, u_osm: int, v_osm: int) -> list[int]:
        """Close every edge between two OSM nodes, both directions."""
        edges = self.network.edges_between(u_osm, v_osm) + self.network.edges_between(v_osm, u_osm)
        if not edges:
            raise InvalidCoordinateError(f"there is no walkable edge between OSM nodes {u_osm} and {v_osm}")
        return self.block_edges(edges)

    def block_near(self, latitude_deg: float, longitude_deg: float, radius_m: float) -> list[int]:
        """Close every edge passing within ``radius_m`` of a point (a closure seen by the drone)."""
        check_lat_lon(latitude_deg, longitude_deg, "closure")
        return self.block_edges(self.network.edges_within(latitude_deg, longitude_deg, radius_m))

    # -- snapping ----------------------------------------------------------------
    def snap(self, latitude_deg: float, longitude_deg: float, what: str = "point") -> SnappedPoint:
        """Snap a point onto the nearest open walkable edge, or raise :class:`PointOffMapError`."""
        check_lat_lon(latitude_deg, longitude_deg, what)
        snapped = self.network.snap(latitude_deg, longitude_deg, self.max_snap_distance_m, self._blocked)
        if snapped is None:
            raise PointOffMapError(
                f"{what} ({latitude_deg:.6f}, {longitude_deg:.6f}) is more than {self.max_snap_distance_m:g} m "
                "from every open walkable way on this map"
            )
        return snapped

    # -- routes ------------------------------------------------------------------
    def route(
        self,
        start: tuple[float, float],
        destination: tuple[float, float],
        algorithm: str = "dijkstra",
    ) -> Route:
        """The cheapest route from ``start`` to ``destination`` (each (lat_deg, lon_deg)) avoiding closed edges."""
        self._check_algorithm(algorithm)
        start_point = self.snap(*start, what="start")
        end_point = self.snap(*destination, what="destination")
        return self._route_between_points(start_point, end_point, algorithm)

    def replan(self, current: tuple[float, float], previous: Route, algorithm: str | None = None) -> Route:
        """Plan again from the VIP's current position to the previous route's destination, avoiding every closed edge."""
        if previous.end is None:
            raise NoRouteError("the previous route has no destination point to re-plan to")
        algorithm = algorithm or previous.algorithm
        self._check_algorithm(algorithm)
        start_point = self.snap(*current, what="current position")
        end_point = self.snap(previous.end.latitude_deg, previous.end.longitude_deg, what="destination")
        return self._route_between_points(start_point, end_point, algorithm)

    def route_between_nodes(self, source_osm: int, target_osm: int, algorithm: str = "dijkstra") -> Route:
        """The cheapest route between two intersections (OSM node ids)."""
        self._check_algorithm(algorithm)
        net = self.network
        if source_osm not in net.node_index or target_osm not in net.node_index:
            raise PointOffMapError(f"OSM node {source_osm if source_osm not in net.node_index else target_osm} is not on the walking graph")
        a, b = net.node_index[source_osm], net.node_index[target_osm]
        goal = (float(net.node_lat[b]), float(net.node_lon[b]))
        if a == b:
            return Route((), 0.0, 0.0, self.cost_model.name, algorithm, blocked_edges=self.blocked_edges)
        if self._edge_graph is None:
            result = self._search(self._node_graph, [(a, 0.0)], [(b, 0.0)], goal, algorithm)
            self._raise_if_none(result)
            legs = [self._full_leg(self._pair_best_edge[self._node_graph.arc_between(x, y)]) for x, y in zip(result.states, result.states[1:])]
        else:
            sources = [(f, self.edge_cost[f]) for f in net.out_edges[a] if f not in self._blocked]
            targets = [(e, 0.0) for e in net.in_edges[b]]
            result = self._search(self._edge_graph, sources, targets, goal, algorithm)
            self._raise_if_none(result)
            legs = [self._full_leg(e) for e in result.states]
        return self._make_route(legs, result.cost, algorithm, None, None)

    # -- internals ---------------------------------------------------------------
    @staticmethod
    def _check_algorithm(algorithm: str) -> None:
        if algorithm not in ALGORITHMS:
            raise InvalidCoordinateError(f"unknown routing algorithm {algorithm!r} (choose {', '.join(ALGORITHMS)})")

    @staticmethod
    def _raise_if_none(result: SearchResult | None) -> None:
        if result is None:
            raise NoRouteError("no walkable route joins the start and the destination (closed ways or separate networks)")

    def _search(
        self,
        graph: CsrSearchGraph,
        sources: Sequence[tuple[int, float]],
        targets: Sequence[tuple[int, float]],
        goal: tuple[float, float],
        algorithm: str,
    ) -> SearchResult | None:
        if algorithm == "astar":
            return graph.astar(sources, targets, goal[0], goal[1])
        return graph.dijkstra(sources, targets, goal[0], goal[1])

    def _start_pieces(self, point: SnappedPoint) -> list[_Piece]:
        """The two ways to leave a start point: on along its edge, or back along the reverse edge."""
        net, e = self.network, point.edge
        pieces = [_Piece(e, point.fraction, 1.0, self.edge_cost[e] * (1.0 - point.fraction))]
        rev = int(net.edge_reverse[e])
        if rev >= 0 and rev not in self._blocked:
            pieces.append(_Piece(rev, 1.0 - point.fraction, 1.0, self.edge_cost[rev] * point.fraction))
        return pieces

    def _end_pieces(self, point: SnappedPoint) -> list[_Piece]:
        """The two ways to reach a destination point: along its edge from the tail, or along the reverse edge."""
        net, e = self.network, point.edge
        pieces = [_Piece(e, 0.0, point.fraction, self.edge_cost[e] * point.fraction)]
        rev = int(net.edge_reverse[e])
        if rev >= 0 and rev not in self._blocked:
            pieces.append(_Piece(rev, 0.0, 1.0 - point.fraction, self.edge_cost[rev] * (1.0 - point.fraction)))
        return pieces

    def _direct_piece(self, start: SnappedPoint, end: SnappedPoint) -> _Piece | None:
        """Start and destination on the same way: walk straight along it."""
        net = self.network
        if end.edge == start.edge:
            target = end.fraction
        elif end.edge == int(net.edge_reverse[start.edge]):
            target = 1.0 - end.fraction
        else:
            return None
        if target >= start.fraction:
            return _Piece(start.edge, start.fraction, target, self.edge_cost[start.edge] * (target - start.fraction))
        rev = int(net.edge_reverse[start.edge])
        if rev < 0 or rev in self._blocked:
            return None
        return _Piece(rev, 1.0 - start.fraction, 1.0 - target, self.edge_cost[rev] * (start.fraction - target))

    def _route_between_points(self, start: SnappedPoint, end: SnappedPoint, algorithm: str) -> Route:
        net = self.network
        goal = (end.latitude_deg, end.longitude_deg)
        starts, ends = self._start_pieces(start), self._end_pieces(end)
        best_cost, best_legs = math.inf, None
        if self._edge_graph is None:
            # states are nodes: a start piece ends at its edge's head, an end piece begins at its edge's tail
            first_by_node: dict[int, _Piece] = {}
            for piece in starts:
                node = int(net.edge_head[piece.edge])
                if node not in first_by_node or piece.cost < first_by_node[node].cost:
                    first_by_node[node] = piece
            last_by_node: dict[int, _Piece] = {}
            for piece in ends:
                node = int(net.edge_tail[piece.edge])
                if node not in last_by_node or piece.cost < last_by_node[node].cost:
                    last_by_node[node] = piece
            result = self._search(
                self._node_graph, [(n, p.cost) for n, p in first_by_node.items()], [(n, p.cost) for n, p in last_by_node.items()], goal, algorithm
            )
            if result is not None:
                best_cost = result.cost
                middle = [self._full_leg(self._pair_best_edge[self._node_graph.arc_between(x, y)]) for x, y in zip(result.states, result.states[1:])]
                best_legs = [self._partial_leg(first_by_node[result.states[0]]), *middle, self._partial_leg(last_by_node[result.states[-1]])]
        else:
            # states are directed edges: a start piece is the state of its edge; the end piece adds the turn onto it
            sources = [(p.edge, p.cost) for p in starts]
            first_by_state = {p.edge: p for p in starts}
            last_by_state: dict[int, tuple[_Piece, float]] = {}
            for piece in ends:
                node = int(net.edge_tail[piece.edge])
                for arriving in net.in_edges[node]:
                    if arriving == net.edge_reverse[piece.edge] or arriving in self._blocked:
                        continue
                    final = self.transition_penalty(arriving, piece.edge) + piece.cost
                    if arriving not in last_by_state or final < last_by_state[arriving][1]:
                        last_by_state[arriving] = (piece, final)
            result = self._search(self._edge_graph, sources, [(s, c) for s, (_, c) in last_by_state.items()], goal, algorithm)
            if result is not None:
                best_cost = result.cost
                middle = [self._full_leg(e) for e in result.states[1:]]
                best_legs = [self._partial_leg(first_by_state[result.states[0]]), *middle, self._partial_leg(last_by_state[result.states[-1]][0])]
        direct = self._direct_piece(start, end)
        if direct is not None and direct.cost <= best_cost:
            best_cost, best_legs = direct.cost, [self._partial_leg(direct)]
        if best_legs is None:
            raise NoRouteError(
                f"no walkable route from ({start.latitude_deg:.6f}, {start.longitude_deg:.6f}) to "
                f"({end.latitude_deg:.6f}, {end.longitude_deg:.6f}): the ways between them are closed or not connected"
            )
        legs = [leg for leg in best_legs if leg.length_m > 1e-9] or best_legs[:1]
        return self._make_route(legs, best_cost, algorithm, start, end)

    def _full_leg(self, edge: int) -> RouteLeg:
        return self._partial_leg(_Piece(int(edge), 0.0, 1.0, float(self.edge_cost[edge])))

    def _partial_leg(self, piece: _Piece) -> RouteLeg:
        net, e = self.network, piece.edge
        lat, lon = net.edge_shape(e, piece.from_fraction, piece.to_fraction)
        span = piece.to_fraction - piece.from_fraction
        return RouteLeg(
            edge=e,
            from_node=net.node_ids[int(net.edge_tail[e])],
            to_node=net.node_ids[int(net.edge_head[e])],
            name=net.edge_name(e),
            highway=net.edge_highway(e),
            latitudes_deg=lat,
            longitudes_deg=lon,
            length_m=float(net.edge_length_m[e] * span),
            cost=float(piece.cost),
            tags=net.edge_tags[e],
            tagged_nodes=net.edge_tagged_nodes[e],
        )

    def _make_route(self, legs: list[RouteLeg], cost: float, algorithm: str, start: SnappedPoint | None, end: SnappedPoint | None) -> Route:
        length = float(sum(leg.length_m for leg in legs))
        return Route(tuple(legs), length, float(cost), self.cost_model.name, algorithm, start, end, self.blocked_edges)
