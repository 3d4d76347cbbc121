"""Steps, crossings and kerbs along a route, from the map's OSM tags, and what to say about them.

Why from the route and not from the whole map: what matters is what the VIP
will *meet*, in the order and at the distance they meet it.  A flight of
steps is a way (``highway=steps``) the route walks; a crossing is a way
(``footway=crossing``) or a node (``highway=crossing``, ``crossing=*``) the
route passes; a kerb is a node (``kerb=*``, ``barrier=kerb``).  A crossing
way and the crossing nodes on it are one crossing; a kerb at the start of a
crossing is part of that crossing ("..., lowered kerb").

On a map drawn with road centre-lines (the bundled extract), a crossing node
sits on the road.  A route that walks *along* that road passes the node
without crossing anything (the VIP is on the pavement), so a crossing node
counts only where the route is off the roads on both sides of it: footway,
crossing, footway.  Kerbs count wherever the route is on a footway next to
them.

Distances are metres along the route from its start, like
:attr:`mission.cues.Cue.along_m`, so a feature compares directly with
:attr:`mission.cues.Progress.along_track_m`.  When to say them is the cue
policy's (:meth:`mission.cue_policy.CueScheduler.route_cues`, which reads a
:class:`RouteFeature` through :class:`mission.cue_policy.RouteFeatureLike`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mission.osm_map import tag_values
from mission.routing import Route, RouteLeg

__all__ = ["FEATURE_KINDS", "PASSED_M", "RouteFeature", "route_features"]

FEATURE_KINDS = ("steps", "crossing", "kerb")
PASSED_M = 1.0
"""A feature stays the next one until the VIP is this far past its start (on the steps: still the steps)."""

ROAD_HIGHWAYS = frozenset({
    "motorway", "motorway_link", "trunk", "trunk_link", "primary", "primary_link", "secondary", "secondary_link",
    "tertiary", "tertiary_link", "unclassified", "residential", "service", "living_street", "road", "busway",
})
"""Ways that carry traffic: walking along one is walking on its pavement; a crossing node on it is not crossed."""

_ON_ROUTE_M = 0.75  # a tagged node this close to the walked shape is on it (nodes are shape vertices: ~0 m)
_SAME_PLACE_M = 1.0  # two passes of one node (the end of one leg, the start of the next) closer than this are one
_MERGE_M = 3.0  # crossing nodes, kerbs this close together along the route are one feature
_KERB_BEFORE_CROSSING_M = 3.0  # a kerb up to this far before a crossing (or at it) is that crossing's kerb
_EARTH_RADIUS_M = 6_371_008.8
_SIGNAL_REFS = {"pelican", "puffin", "toucan", "pegasus", "traffic_signals"}


# -- the feature --------------------------------------------------------------------------------
@dataclass(frozen=True)
class RouteFeature:
    """Something on the route the VIP must know about before reaching it.

    ``kind``: "steps", "crossing" or "kerb".  ``along_m``: metres from the
    route's start to where it begins; ``latitude_deg``/``longitude_deg``: that
    point.  ``length_m``: how far it runs along the route (a flight of steps, a
    crossing way; 0 for a node).  ``details``: what the tags say, in the VIP's
    walking direction where that matters, only the keys that are known:

    * steps: ``incline`` ("up"/"down"), ``step_count`` (int), ``handrail``
      ("left", "right", "both", "centre", "yes" side unknown, "no"), ``ramp`` (bool);
    * crossing: ``type`` ("traffic_signals", "zebra", "marked", "uncontrolled",
      "unmarked", "unknown"), ``signals`` (bool), ``island``, ``sound``,
      ``vibration``, ``button``, ``tactile_paving`` (bools), ``kerb`` (the kerb at
      its start: "lowered", ...), ``osm_nodes`` (ids);
    * kerb: ``kerb`` ("lowered", "raised", "flush", "rolled", "regular", "yes"),
      ``height_m``, ``tactile_paving``, ``osm_nodes``;

    and ``tags``: the raw OSM tags it was read from.
    """

    kind: str
    along_m: float
    latitude_deg: float
    longitude_deg: float
    details: Mapping[str, Any] = field(default_factory=dict, hash=False)
    length_m: float = 0.0

    @property
    def end_along_m(self) -> float:
        """Where it ends along the route (its start for a node)."""
        return self.along_m + self.length_m

    def text(self, distance_m: float | None = None) -> str:
        """The first announcement: "Steps down in 10 m, 12 steps, handrail on the right"; "... ahead" without a distance."""
        when = f"in {max(1.0, distance_m):.0f} m" if distance_m is not None and math.isfinite(distance_m) and distance_m >= 0.5 else "ahead"
        extras = self._extras()
        return f"{self._name()} {when}" + "".join(f", {e}" for e in extras)

    def final_text(self) -> str | None:
        """The second announcement, just before them: "Steps down now" for steps, None for the rest (one announcement)."""
        if self.kind != "steps":
            return None
        return f"{self._name()} now"

    # -- wording ---------------------------------------------------------------------------
    def _name(self) -> str:
        d = self.details
        if self.kind == "steps":
            return "Steps" + (f" {d['incline']}" if d.get("incline") in ("up", "down") else "")
        if self.kind == "crossing":
            return {
                "traffic_signals": "Crossing with traffic lights",
                "zebra": "Zebra crossing",
                "marked": "Marked crossing",
                "uncontrolled": "Crossing without traffic lights",
                "unmarked": "Unmarked crossing",
            }.get(str(d.get("type")), "Crossing")
        if self.kind == "kerb":
            return {"lowered": "Lowered kerb", "raised": "Raised kerb", "flush": "Flush kerb", "rolled": "Rolled kerb"}.get(str(d.get("kerb")), "Kerb")
        return self.kind[:1].upper() + self.kind[1:]

    def _extras(self) -> list[str]:
        d, out = self.details, []
        if self.kind == "steps":
            if isinstance(d.get("step_count"), int):
                out.append(f"{d['step_count']} step" + ("s" if d["step_count"] != 1 else ""))
            handrail = d.get("handrail")
            out += {"left": ["handrail on the left"], "right": ["handrail on the right"], "both": ["handrails on both sides"],
                    "centre": ["handrail in the middle"], "yes": ["with a handrail"], "no": ["no handrail"]}.get(str(handrail), [])
            if d.get("ramp") is True:
                out.append("ramp beside them")
        elif self.kind == "crossing":
            if d.get("island") is True:
                out.append("traffic island in the middle")
            if d.get("sound") is True:
                out.append("with a sound signal")
            if d.get("kerb") in ("lowered", "raised", "flush", "rolled"):
                out.append(f"{d['kerb']} kerb")
        elif self.kind == "kerb":
            if d.get("kerb") == "flush":
                out.append("level with the road")
            if d.get("tactile_paving") is True:
                out.append("tactile paving")
        return out


# -- finding them -------------------------------------------------------------------------------
def _is_road(leg: RouteLeg) -> bool:
    return any(h in ROAD_HIGHWAYS for h in [leg.highway, *tag_values(leg.tags.get("highway"))])


def _is_steps(leg: RouteLeg) -> bool:
    return leg.highway == "steps" or "steps" in tag_values(leg.tags.get("highway"))


def _is_crossing_way(leg: RouteLeg) -> bool:
    if "crossing" in tag_values(leg.tags.get("footway")) or "crossing" in tag_values(leg.tags.get("highway")):
        return True
    crossing = [v for v in tag_values(leg.tags.get("crossing")) if v != "no"]
    return bool(crossing) and not _is_road(leg) and not _is_steps(leg)


def _reversed(leg: RouteLeg) -> bool | None:
    """Whether the leg runs against its OSM way's node order (None: unknown, or mixed on a merged edge)."""
    values = {v.lower() for v in tag_values(leg.tags.get("reversed"))}
    if values == {"true"}:
        return True
    if values == {"false"}:
        return False
    return None


def _walking_incline(leg: RouteLeg) -> str | None:
    """"up"/"down" in the walking direction from ``incline`` (up, down, 10%, -10%, 5°), None when unknown."""
    values = set(tag_values(leg.tags.get("incline")))
    if len(values) != 1:
        return None
    value = values.pop().strip().lower()
    if value in ("up", "down"):
        way = value
    else:
        match = re.fullmatch(r"([+-]?\d+(?:\.\d+)?)\s*(%|°)?", value)
        if match is None or float(match.group(1)) == 0.0:
            return None
        way = "up" if float(match.group(1)) > 0 else "down"
    backwards = _reversed(leg)
    if backwards is None:
        return None
    return {"up": "down", "down": "up"}[way] if backwards else way


def _yes(value: Any) -> bool | None:
    values = {v.lower() for v in tag_values(value)}
    if not values:
        return None
    if values & {"yes", "true", "1"}:
        return True
    if values <= {"no", "false", "0", "none"}:
        return False
    return None


def _handrail(leg: RouteLeg) -> str | None:
    """Which side the handrail is on in the walking direction: "left", "right", "both", "centre", "yes", "no"; None unknown."""
    tags = leg.tags
    left, right, centre, any_rail = (_yes(tags.get(k)) for k in ("handrail:left", "handrail:right", "handrail:center", "handrail"))
    if _reversed(leg) is True:
        left, right = right, left
    elif _reversed(leg) is None and (left or right) and not (left and right):
        return "yes"  # one side, but which side of the VIP is unknown
    if left and right:
        return "both"
    if left:
        return "left"
    if right:
        return "right"
    if centre:
        return "centre"
    if any_rail is True:
        return "yes"
    if any_rail is False or (left is False and right is False):
        return "no"
    return None


def _step_count(leg: RouteLeg) -> int | None:
    values = set(tag_values(leg.tags.get("step_count")))
    if len(values) != 1:
        return None
    try:
        count = int(float(values.pop()))
    except ValueError:
        return None
    return count if count > 0 else None


def _partial_ends(route: Route) -> tuple[bool, bool]:
    """Whether the route's first leg starts, and its last leg ends, part-way along their edges."""
    def inside(point: Any) -> bool:
        return point is not None and 0.02 < float(point.fraction) < 0.98
    return inside(route.start), inside(route.end)


def _steps_details(route: Route, run: Sequence[int]) -> dict[str, Any]:
    legs = route.legs
    details: dict[str, Any] = {}
    inclines = {_walking_incline(legs[i]) for i in run}
    if len(inclines) == 1 and None not in inclines:
        details["incline"] = inclines.pop()
    first_partial, last_partial = _partial_ends(route)
    whole = not ((run[0] == 0 and first_partial) or (run[-1] == len(legs) - 1 and last_partial))
    counts = [_step_count(legs[i]) for i in run]
    if whole and all(c is not None for c in counts):
        details["step_count"] = int(sum(c for c in counts if c is not None))
    rails = {_handrail(legs[i]) for i in run}
    if len(rails) == 1 and None not in rails:
        details["handrail"] = rails.pop()
    ramp = {_yes(legs[i].tags.get("ramp")) for i in run}
    if True in ramp:
        details["ramp"] = True
    details["tags"] = _merged_tags(legs[i].tags for i in run)
    return details


def _merged_tags(tag_sets: Iterable[Mapping[str, Any]]) -> dict[str, str]:
    out: dict[str, str] = {}
    for tags in tag_sets:
        for key, value in tags.items():
            if key not in ("name", "ref", "reversed"):
                out.setdefault(str(key), " / ".join(tag_values(value)))
    return out


def _crossing_details(tags: Mapping[str, str]) -> dict[str, Any]:
    """Normalised facts of a crossing from its OSM tags (way or node, merged)."""
    crossing = tags.get("crossing", "").lower()
    ref = tags.get("crossing_ref", "").lower()
    markings = tags.get("crossing:markings", "").lower()
    signals = _yes(tags.get("crossing:signals"))
    if crossing == "traffic_signals" or ref in _SIGNAL_REFS:
        signals = True
    elif signals is None and (crossing in ("zebra", "marked", "uncontrolled", "unmarked", "no") or ref == "zebra"):
        signals = False
    if signals:
        kind = "traffic_signals"
    elif "zebra" in (crossing, ref, markings):
        kind = "zebra"
    elif crossing == "uncontrolled":
        kind = "uncontrolled"
    elif crossing == "marked" or markings not in ("", "no"):
        kind = "marked"
    elif crossing == "unmarked" or markings == "no":
        kind = "unmarked"
    else:
        kind = "unknown"
    details: dict[str, Any] = {"type": kind}
    if signals is not None:
        details["signals"] = signals
    for key, tag in (("island", "crossing:island"), ("sound", "traffic_signals:sound"), ("vibration", "traffic_signals:vibration"),
                     ("button", "button_operated"), ("tactile_paving", "tactile_paving")):
        value = _yes(tags.get(tag))
        if value is not None:
            details[key] = value
    kerb = tags.get("kerb", "").lower()
    if kerb and kerb != "no":
        details["kerb"] = kerb
    return details


def _kerb_details(tags: Mapping[str, str]) -> dict[str, Any]:
    kerb = tags.get("kerb", "").lower() or "yes"
    details: dict[str, Any] = {"kerb": kerb}
    height = tags.get("kerb:height", "")
    match = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*(m|cm)?\s*", height)
    if match is not None:
        details["height_m"] = float(match.group(1)) / (100.0 if match.group(2) == "cm" else 1.0)
    paving = _yes(tags.get("tactile_paving"))
    if paving is not None:
        details["tactile_paving"] = paving
    return details


def _is_crossing_node(tags: Mapping[str, str]) -> bool:
    return "crossing" in tag_values(tags.get("highway")) or tags.get("crossing", "no") != "no"


def _is_kerb_node(tags: Mapping[str, str]) -> bool:
    return tags.get("kerb", "no") != "no" or "kerb" in tag_values(tags.get("barrier"))


def _project(leg: RouteLeg, latitude_deg: float, longitude_deg: float) -> tuple[float, float]:
    """(metres along the leg, metres off it) of a point: a local plane about the leg's start, scaled to the leg's length."""
    lat, lon = np.asarray(leg.latitudes_deg, dtype=float), np.asarray(leg.longitudes_deg, dtype=float)
    k = math.radians(1.0) * _EARTH_RADIUS_M
    cos0 = math.cos(math.radians(float(lat[0])))
    x, y = (lon - lon[0]) * k * cos0, (lat - lat[0]) * k
    px, py = (longitude_deg - float(lon[0])) * k * cos0, (latitude_deg - float(lat[0])) * k
    if len(x) < 2:
        return 0.0, math.hypot(px - float(x[0]), py - float(y[0]))
    dx, dy = np.diff(x), np.diff(y)
    seg = np.hypot(dx, dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(seg > 0, ((px - x[:-1]) * dx + (py - y[:-1]) * dy) / np.where(seg > 0, seg**2, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    off = np.hypot(x[:-1] + t * dx - px, y[:-1] + t * dy - py)
    best = int(np.argmin(off))
    total = float(seg.sum())
    along_plane = float(seg[:best].sum() + t[best] * seg[best])
    scale = leg.length_m / total if total > 0 else 0.0
    return along_plane * scale, float(off[best])


@dataclass
class _Pass:
    """The route passing one tagged node: where, and on which legs (two at a junction)."""

    node_id: int
    along_m: float
    latitude_deg: float
    longitude_deg: float
    tags: Mapping[str, str]
    legs: set[int]


def _node_passes(route: Route, leg_start_m: Sequence[float]) -> list[_Pass]:
    passes: list[_Pass] = []
    for i, leg in enumerate(route.legs):
        for node in leg.tagged_nodes:
            offset, off = _project(leg, node.latitude_deg, node.longitude_deg)
            if off > _ON_ROUTE_M:
                continue  # on the edge but not on the part walked (a partial leg)
            along = leg_start_m[i] + offset
            same = next((p for p in passes if p.node_id == node.osm_id and abs(p.along_m - along) <= _SAME_PLACE_M), None)
            if same is not None:
                same.legs.add(i)
            else:
                passes.append(_Pass(node.osm_id, along, node.latitude_deg, node.longitude_deg, node.tags, {i}))
    passes.sort(key=lambda p: p.along_m)
    return passes


def _runs(route: Route, predicate: Any) -> list[list[int]]:
    runs: list[list[int]] = []
    for i, leg in enumerate(route.legs):
        if predicate(leg):
            if runs and runs[-1][-1] == i - 1:
                runs[-1].append(i)
            else:
                runs.append([i])
    return runs


def route_features(route: Route) -> list[RouteFeature]:
    """The steps, crossings and kerbs on a route, in route order (by ``along_m``), each once.

    Read from the route's legs: their ways' tags (``RouteLeg.tags``) and the
    tagged nodes on them (``RouteLeg.tagged_nodes``).  A leg without tags (a
    route planned on a graph without them) contributes only its
    ``highway=steps``.
    """
    legs = route.legs
    if not legs:
        return []
    leg_start_m = np.concatenate([[0.0], np.cumsum([leg.length_m for leg in legs])])[:-1].tolist()
    features: list[RouteFeature] = []

    for run in _runs(route, _is_steps):
        first = legs[run[0]]
        features.append(RouteFeature("steps", leg_start_m[run[0]], float(first.latitudes_deg[0]), float(first.longitudes_deg[0]),
                                     _steps_details(route, run), float(sum(legs[i].length_m for i in run))))

    crossing_ways = []  # (start, end, way tags, legs) of the crossing ways walked
    for run in _runs(route, _is_crossing_way):
        start = leg_start_m[run[0]]
        crossing_ways.append((start, start + float(sum(legs[i].length_m for i in run)), _merged_tags(legs[i].tags for i in run), run))

    passes = _node_passes(route, leg_start_m)
    crossing_nodes: list[_Pass] = []
    kerb_nodes: list[_Pass] = []
    for p in passes:
        touching = [legs[i] for i in sorted(p.legs)]
        on_a_way = any(start - _SAME_PLACE_M <= p.along_m <= end + _SAME_PLACE_M for start, end, _, _ in crossing_ways)
        if _is_crossing_node(p.tags):
            if on_a_way or all(not _is_road(leg) for leg in touching):
                crossing_nodes.append(p)
        elif _is_kerb_node(p.tags) and any(not _is_road(leg) for leg in touching):
            kerb_nodes.append(p)

    # crossings: each way with the crossing nodes on it, then the nodes off any crossing way (close ones merged)
    crossings: list[tuple[float, float, float, float, dict[str, str], list[int]]] = []  # along, length, lat, lon, tags, node ids
    for start, end, tags, run in crossing_ways:
        # the way's own crossing nodes, walked or not (a walk that starts on the crossing is still on that crossing)
        own = {n.osm_id: n for i in run for n in legs[i].tagged_nodes if _is_crossing_node(n.tags)}
        on_it = [p for p in crossing_nodes if p.legs & set(run) or start - _SAME_PLACE_M <= p.along_m <= end + _SAME_PLACE_M]
        merged = dict(tags)
        for tag_set in [n.tags for n in own.values()] + [p.tags for p in on_it]:
            for key, value in tag_set.items():
                merged.setdefault(key, value)
        first = legs[run[0]]
        ids = list(dict.fromkeys([*own, *(p.node_id for p in on_it)]))
        crossings.append((start, end - start, float(first.latitudes_deg[0]), float(first.longitudes_deg[0]), merged, ids))
        crossing_nodes = [p for p in crossing_nodes if p not in on_it]
    for p in crossing_nodes:
        near = next((c for c in crossings if c[1] == 0.0 and abs(c[0] - p.along_m) <= _MERGE_M), None)
        if near is not None:
            for key, value in p.tags.items():
                near[4].setdefault(key, value)
            near[5].append(p.node_id)
        else:
            crossings.append((p.along_m, 0.0, p.latitude_deg, p.longitude_deg, dict(p.tags), [p.node_id]))
    crossing_features = []
    for along, length, lat, lon, tags, nodes in sorted(crossings, key=lambda c: c[0]):
        details = _crossing_details(tags)
        if nodes:
            details["osm_nodes"] = nodes
        details["tags"] = tags
        crossing_features.append(RouteFeature("crossing", along, lat, lon, details, length))

    # kerbs: one at the start of a crossing is that crossing's; close ones are one kerb
    kerbs: list[RouteFeature] = []
    for p in kerb_nodes:
        owner = next((i for i, c in enumerate(crossing_features)
                      if c.along_m - _KERB_BEFORE_CROSSING_M <= p.along_m <= c.along_m + _SAME_PLACE_M), None)
        details = _kerb_details(p.tags)
        if owner is not None:
            c = crossing_features[owner]
            if "kerb" not in c.details:
                crossing_features[owner] = RouteFeature(c.kind, c.along_m, c.latitude_deg, c.longitude_deg,
                                                        {**c.details, "kerb": details["kerb"]}, c.length_m)
            continue
        if kerbs and abs(kerbs[-1].along_m - p.along_m) <= _MERGE_M:
            continue
        kerbs.append(RouteFeature("kerb", p.along_m, p.latitude_deg, p.longitude_deg,
                                  {**details, "osm_nodes": [p.node_id], "tags": dict(p.tags)}))

    features += crossing_features + kerbs
    features.sort(key=lambda f: (f.along_m, FEATURE_KINDS.index(f.kind)))
    return features
