"""What a walk costs: pure distance, or a walkability cost for a visually impaired pedestrian.

Why a cost beyond distance (the paper routes by length only): a blind walker
is safer on a footway than along a busy road without a sidewalk, every turn is
a chance to get lost, steps need care, and each crossing of a major road is a
risk.  The walkability cost is the length multiplied by a factor per kind of
way, plus penalties in metres for turns and for crossing a major road.  Every
factor is >= 1 and every penalty >= 0, so a cost is never below the distance
walked: that keeps the haversine A* heuristic admissible, and makes "cost" read
as "equivalent metres".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from mission.osm_map import tag_values

FOOTWAY_HIGHWAYS = frozenset({"footway", "pedestrian", "path", "living_street", "corridor", "track", "bridleway"})
STEPS_HIGHWAYS = frozenset({"steps"})
MAJOR_ROAD_HIGHWAYS = frozenset({"trunk", "trunk_link", "primary", "primary_link", "secondary", "secondary_link"})
SIDEWALK_PRESENT = frozenset({"both", "left", "right", "yes"})


@dataclass(frozen=True)
class WalkabilityWeights:
    """Named weights of the walkability cost (factors multiply length, penalties add metres).

    footway_factor: footways, pedestrian streets, paths, living streets (the preferred ways).
    street_with_sidewalk_factor: a minor street tagged with a sidewalk (sidewalk=both/left/right/yes).
    minor_street_factor: residential, service, unclassified, tertiary streets with no sidewalk tagged.
    major_road_with_sidewalk_factor: walking along a trunk/primary/secondary road that has a sidewalk.
    major_road_factor: walking along a trunk/primary/secondary road with no sidewalk tagged (or sidewalk=no).
    steps_factor: highway=steps.
    turn_penalty_m: added for every change of heading sharper than ``turn_threshold_deg`` at an intersection.
    turn_threshold_deg: heading change below which the walker is considered to go straight on.
    major_road_crossing_penalty_m: added when the route crosses a major road at an intersection
        (it arrives and leaves on other ways at a node a major road passes through).
    """

    footway_factor: float = 1.0
    street_with_sidewalk_factor: float = 1.1
    minor_street_factor: float = 1.3
    major_road_with_sidewalk_factor: float = 1.4
    major_road_factor: float = 2.5
    steps_factor: float = 3.0
    turn_penalty_m: float = 8.0
    turn_threshold_deg: float = 40.0
    major_road_crossing_penalty_m: float = 30.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not math.isfinite(value):
                raise ValueError(f"walkability weight {name} must be finite, got {value}")
            if name.endswith("_factor") and value < 1.0:
                raise ValueError(f"walkability weight {name} must be >= 1 (a cost never undercuts distance), got {value}")
            if not name.endswith("_factor") and value < 0.0:
                raise ValueError(f"walkability weight {name} must be >= 0, got {value}")
        if self.turn_threshold_deg > 180.0:
            raise ValueError("turn_threshold_deg must be within [0, 180]")

    @property
    def has_transition_penalties(self) -> bool:
        """True when the cost depends on the pair of edges at a node (needs an edge-based search)."""
        return self.turn_penalty_m > 0.0 or self.major_road_crossing_penalty_m > 0.0


@dataclass(frozen=True)
class CostModel:
    """A named way to cost a route: ``distance`` (length only) or ``walkable`` (with :class:`WalkabilityWeights`)."""

    name: str
    weights: WalkabilityWeights | None = None

    @staticmethod
    def distance() -> CostModel:
        return CostModel("distance", None)

    @staticmethod
    def walkable(weights: WalkabilityWeights | None = None) -> CostModel:
        return CostModel("walkable", weights or WalkabilityWeights())

    @staticmethod
    def named(name: str) -> CostModel:
        if name == "distance":
            return CostModel.distance()
        if name == "walkable":
            return CostModel.walkable()
        raise ValueError(f"unknown cost {name!r} (choose distance or walkable)")

    @property
    def uses_transitions(self) -> bool:
        return self.weights is not None and self.weights.has_transition_penalties


def is_major_road(tags: Mapping[str, Any]) -> bool:
    return any(h in MAJOR_ROAD_HIGHWAYS for h in tag_values(tags.get("highway")))


def has_sidewalk(tags: Mapping[str, Any]) -> bool:
    values = tag_values(tags.get("sidewalk")) + tag_values(tags.get("sidewalk:both"))
    values += tag_values(tags.get("sidewalk:left")) + tag_values(tags.get("sidewalk:right"))
    return any(v in SIDEWALK_PRESENT for v in values)


def way_factor(tags: Mapping[str, Any], weights: WalkabilityWeights) -> float:
    """Length multiplier of one edge; an edge merged from several ways takes its worst way."""
    highways = tag_values(tags.get("highway")) or ["unclassified"]
    sidewalk = has_sidewalk(tags)
    factors = []
    for highway in highways:
        if highway in STEPS_HIGHWAYS:
            factors.append(weights.steps_factor)
        elif highway in FOOTWAY_HIGHWAYS:
            factors.append(weights.footway_factor)
        elif highway in MAJOR_ROAD_HIGHWAYS:
            factors.append(weights.major_road_with_sidewalk_factor if sidewalk else weights.major_road_factor)
        else:
            factors.append(weights.street_with_sidewalk_factor if sidewalk else weights.minor_street_factor)
    return max(factors)


def turn_penalty_m(heading_change_deg: float, weights: WalkabilityWeights) -> float:
    """Penalty for a change of heading at an intersection (absolute value, degrees)."""
    return weights.turn_penalty_m if abs(heading_change_deg) > weights.turn_threshold_deg else 0.0
