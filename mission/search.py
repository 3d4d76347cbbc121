"""Shortest paths on a fixed graph whose arc weights change (closures), asked many times.

Why our own thin layer instead of calling networkx each time: a live walk
re-plans whenever the drone sees a closure, and on a city-scale graph a
networkx search in pure Python takes a few hundred milliseconds.  We keep the
graph as CSR arrays, write ``inf`` into the weights of blocked arcs in place,
and search with SciPy's compiled Dijkstra (``scipy.sparse.csgraph``) or with
a heapq A* whose heuristic is a haversine lower bound.  Both accept several
start states with their own initial cost and several goal states with their
own final cost, which is how a route starts and ends part-way along an edge.

States are integers ``0..n_states-1``: intersections for a plain route, or
directed edges for a route with turn penalties (the line graph).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra as csgraph_dijkstra

HEURISTIC_EARTH_RADIUS_M = 6_300_000.0
"""Sphere radius of the A* heuristic, deliberately below every WGS84 radius of curvature.

The smallest radius of curvature of the WGS84 ellipsoid is 6,335,439 m (the
meridian at the equator) and osmnx measures edges on a 6,371,009 m sphere, so a
great-circle distance on a 6,300 km sphere never exceeds the length of any
walkable path between two points, whichever of those lengths the graph uses:
the heuristic is admissible (and consistent), so A* returns the same cost as
Dijkstra.
"""


SEARCH_BOUND_FACTOR = 2.0
SEARCH_BOUND_MARGIN_M = 200.0
"""First bound of the Dijkstra search: this factor times the lower bound, plus this margin (then unbounded)."""


def haversine_lower_bound_m(lat1_rad: float, lon1_rad: float, lat2_rad: float, lon2_rad: float) -> float:
    """Great-circle distance on a sphere smaller than the Earth: an admissible A* heuristic, metres.

    This is the only hand-written spherical formula in the package, on
    purpose: it must be a cheap, guaranteed *lower bound* of the walking
    distance (see :data:`HEURISTIC_EARTH_RADIUS_M`), not an accurate distance
    (use :func:`mission.geodesy.distance_m` for that).
    """
    a = math.sin((lat2_rad - lat1_rad) * 0.5) ** 2 + math.cos(lat1_rad) * math.cos(lat2_rad) * math.sin((lon2_rad - lon1_rad) * 0.5) ** 2
    return 2.0 * HEURISTIC_EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(a)))


@dataclass(frozen=True)
class SearchResult:
    """The cheapest path: states from a start state to a goal state, and its total cost (initial + arcs + final)."""

    cost: float
    states: list[int]


class CsrSearchGraph:
    """A directed graph as CSR arrays with weights that can be changed in place.

    ``tails``/``heads``/``weights`` list the arcs (at most one arc per ordered
    pair of states; the caller keeps the cheapest of parallel edges).
    ``state_lat_deg``/``state_lon_deg`` place each state for the A* heuristic.
    """

    def __init__(
        self,
        n_states: int,
        tails: np.ndarray,
        heads: np.ndarray,
        weights: np.ndarray,
        state_lat_deg: np.ndarray,
        state_lon_deg: np.ndarray,
    ) -> None:
        tails = np.asarray(tails, dtype=np.int64)
        heads = np.asarray(heads, dtype=np.int64)
        weights = np.asarray(weights, dtype=float)
        if not (len(tails) == len(heads) == len(weights)):
            raise ValueError("tails, heads and weights must have the same length")
        if len(weights) and (np.any(weights < 0) or np.any(np.isnan(weights))):
            raise ValueError("arc weights must be non-negative (inf marks a blocked arc)")
        order = np.lexsort((heads, tails))
        self.n_states = int(n_states)
        self.indptr = np.zeros(self.n_states + 1, dtype=np.int64)
        np.cumsum(np.bincount(tails, minlength=self.n_states), out=self.indptr[1:])
        self.indices = heads[order].astype(np.int32)
        self.data = weights[order].copy()
        self.arc_position = np.empty(len(order), dtype=np.int64)
        self.arc_position[order] = np.arange(len(order))
        """arc_position[arc] is the arc's slot in ``indices``/``data``."""
        self.position_arc = order
        """position_arc[slot] is the input arc id stored in that slot."""
        self._lat_rad = np.radians(np.asarray(state_lat_deg, dtype=float)).tolist()
        self._lon_rad = np.radians(np.asarray(state_lon_deg, dtype=float)).tolist()
        self._lists_stale = True
        self.searches_run = 0
        """How many SciPy runs :meth:`dijkstra` made (a widened bound costs a second run)."""

    # -- weights ---------------------------------------------------------
    def set_arc_weights(self, arcs: Sequence[int] | np.ndarray, weights: Sequence[float] | np.ndarray) -> None:
        """Change arc weights in place (``inf`` blocks an arc)."""
        positions = self.arc_position[np.asarray(arcs, dtype=np.int64)]
        values = np.broadcast_to(np.asarray(weights, dtype=float), positions.shape)
        self.data[positions] = values
        if not self._lists_stale:  # the structure never changes: patch the Python copy of the weights in place
            for position, value in zip(positions.tolist(), values.tolist()):
                self._data_list[position] = value

    def arc_weight(self, arc: int) -> float:
        return float(self.data[self.arc_position[arc]])

    def arc_between(self, tail: int, head: int) -> int:
        """The input arc id from ``tail`` to ``head`` (raises KeyError when there is none)."""
        indptr, indices, _ = self._adjacency_lists()
        for slot in range(indptr[tail], indptr[tail + 1]):
            if indices[slot] == head:
                return int(self.position_arc[slot])
        raise KeyError((tail, head))

    # -- searches --------------------------------------------------------
    @staticmethod
    def _best(entries: Sequence[tuple[int, float]]) -> dict[int, float]:
        best: dict[int, float] = {}
        for state, cost in entries:
            if math.isfinite(cost) and cost < best.get(state, math.inf):
                best[int(state)] = float(cost)
        return best

    def heuristic_m(self, state: int, goal_lat_deg: float, goal_lon_deg: float) -> float:
        """The haversine lower bound from a state to a goal point, metres."""
        return haversine_lower_bound_m(self._lat_rad[state], self._lon_rad[state], math.radians(goal_lat_deg), math.radians(goal_lon_deg))

    def dijkstra(
        self,
        sources: Sequence[tuple[int, float]],
        targets: Sequence[tuple[int, float]],
        goal_lat_deg: float | None = None,
        goal_lon_deg: float | None = None,
    ) -> SearchResult | None:
        """Cheapest path from any (state, initial cost) to any (state, final cost), by SciPy's Dijkstra.

        A virtual super-source joined to every start state by an arc of its
        initial cost turns the multi-start search into one compiled run.
        Given the goal point, the search is first bounded to a cost a little
        above the haversine lower bound (SciPy's ``limit``: it then settles only
        the states inside that ball), and widened only when no goal lies
        within it: a walk's re-plan touches its neighbourhood, not the whole
        city.  An answer whose cost is within the bound is exact, because any
        goal outside the ball costs more than the bound.  Returns None when no
        goal is reachable.
        """
        starts, goals = self._best(sources), self._best(targets)
        if not starts or not goals:
            return None
        n = self.n_states
        start_states = np.fromiter(starts.keys(), dtype=np.int32, count=len(starts))
        start_costs = np.fromiter(starts.values(), dtype=float, count=len(starts))
        indptr = np.append(self.indptr, self.indptr[-1] + len(starts))
        indices = np.concatenate([self.indices, start_states])
        data = np.concatenate([self.data, start_costs])
        matrix = csr_matrix((data, indices, indptr), shape=(n + 1, n + 1))
        goal_states = np.fromiter(goals.keys(), dtype=np.int64, count=len(goals))
        goal_costs = np.fromiter(goals.values(), dtype=float, count=len(goals))
        limits = [math.inf]
        if goal_lat_deg is not None and goal_lon_deg is not None:
            lower = min(cost + self.heuristic_m(state, goal_lat_deg, goal_lon_deg) for state, cost in starts.items())
            # street networks rarely make a walker go more than twice the straight-line distance
            limits = [SEARCH_BOUND_FACTOR * lower + SEARCH_BOUND_MARGIN_M, math.inf]
        for limit in limits:
            self.searches_run += 1
            dist, pred = csgraph_dijkstra(matrix, directed=True, indices=n, return_predecessors=True, limit=limit)
            totals = dist[goal_states] + goal_costs
            best = int(np.argmin(totals))
            if totals[best] <= limit:
                break
        if not math.isfinite(totals[best]):
            return None
        path = [int(goal_states[best])]
        while True:
            previous = int(pred[path[-1]])
            if previous == n or previous < 0:
                break
            path.append(previous)
        path.reverse()
        return SearchResult(float(totals[best]), path)

    def _adjacency_lists(self) -> tuple[list[int], list[int], list[float]]:
        if self._lists_stale:
            self._indptr_list = self.indptr.tolist()
            self._indices_list = self.indices.tolist()
            self._data_list = self.data.tolist()
            self._lists_stale = False
        return self._indptr_list, self._indices_list, self._data_list

    def astar(
        self,
        sources: Sequence[tuple[int, float]],
        targets: Sequence[tuple[int, float]],
        goal_lat_deg: float,
        goal_lon_deg: float,
    ) -> SearchResult | None:
        """Cheapest path by A* with the haversine lower bound to the goal point as heuristic.

        Needs every arc weight and every final cost to be at least the
        distance it covers (true for lengths and for the walkability cost,
        whose factors are >= 1 and penalties >= 0), so the result costs the
        same as :meth:`dijkstra`.  Returns None when no goal is reachable.
        """
        starts, goals = self._best(sources), self._best(targets)
        if not starts or not goals:
            return None
        indptr, indices, data = self._adjacency_lists()
        lat_rad, lon_rad = self._lat_rad, self._lon_rad
        goal_lat, goal_lon = math.radians(goal_lat_deg), math.radians(goal_lon_deg)
        cos_goal = math.cos(goal_lat)
        sin, asin, sqrt, cos = math.sin, math.asin, math.sqrt, math.cos
        two_r = 2.0 * HEURISTIC_EARTH_RADIUS_M

        def heuristic(state: int) -> float:
            lat = lat_rad[state]
            a = sin((goal_lat - lat) * 0.5) ** 2 + cos(lat) * cos_goal * sin((goal_lon - lon_rad[state]) * 0.5) ** 2
            return two_r * asin(min(1.0, sqrt(a)))

        g: dict[int, float] = {}
        pred: dict[int, int] = {}
        heap: list[tuple[float, float, int]] = []
        push, pop = heapq.heappush, heapq.heappop
        for state, cost in starts.items():
            g[state] = cost
            pred[state] = -1
            push(heap, (cost + heuristic(state), cost, state))
        best_total, best_goal = math.inf, -1
        while heap:
            f, g_state, state = pop(heap)
            if f >= best_total:
                break
            if g_state > g[state]:
                continue  # stale heap entry
            final = goals.get(state)
            if final is not None and g_state + final < best_total:
                best_total, best_goal = g_state + final, state
            for slot in range(indptr[state], indptr[state + 1]):
                nxt = indices[slot]
                cand = g_state + data[slot]
                if cand < g.get(nxt, math.inf):
                    g[nxt] = cand
                    pred[nxt] = state
                    push(heap, (cand + heuristic(nxt), cand, nxt))
        if best_goal < 0:
            return None
        path = [best_goal]
        while pred[path[-1]] >= 0:
            path.append(pred[path[-1]])
        path.reverse()
        return SearchResult(best_total, path)
