"""The simulated street scene that the synthetic camera renders.

Why a tiny analytic world instead of a game engine: the perception tests need
scenes whose ground truth is exact (which pixel is road, how far the parked
car is) and that render at camera rate on two CPU cores.  Every shape here is
a primitive with a closed-form ray intersection (ground plane, axis-aligned
box, vertical cylinder, sphere), so ``sitl.camera`` can ray-cast a whole
frame with numpy.

Frame: world NED in metres, the ground is the plane ``down_m = 0`` and
heights are negative ``down``.  Streets run north (along +x of NED): the
carriageway, kerb, footpath and verge are strips of the ground between two
``east_m`` limits.  That is all the geometry the paper's scenarios need; the
scenario builders at the bottom build them.

Semantic labels (``Label``) are what a simulator's segmentation camera would
report; instance ids number the objects (0 = no object / ground).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from perception.vip_model import VipModel


class Label(enum.IntEnum):
    """Semantic class of a pixel, as a segmentation camera reports it."""

    SKY = 0
    GRASS = 1
    ROAD = 2
    FOOTPATH = 3
    KERB = 4
    CAR = 5
    TREE = 6
    PERSON = 7
    VIP = 8
    BARRIER = 9
    BUILDING = 10


#: Label -> obstacle kind name used by perception (COCO-like names where they exist).
LABEL_KIND: dict[Label, str] = {
    Label.CAR: "car",
    Label.TREE: "tree",
    Label.PERSON: "person",
    Label.VIP: "vip",
    Label.BARRIER: "barrier",
    Label.BUILDING: "building",
}


@dataclass(frozen=True)
class Material:
    """Flat colour (RGB, 0-255) of a surface; shading is applied by the camera."""

    rgb: tuple[int, int, int]


# A small palette.  The vest colour is ANSI/ISEA 107 fluorescent yellow-green;
# nothing else in the world is allowed a hue near it (that is what makes the
# vest a reliable marker in the paper).
ASPHALT = Material((70, 72, 76))
PAVING = Material((168, 160, 150))
KERB_STONE = Material((200, 200, 196))
GRASS_GREEN = Material((76, 128, 52))
BARK = Material((96, 70, 48))
FOLIAGE = Material((46, 96, 40))
SKIN = Material((214, 170, 140))
TROUSERS = Material((40, 44, 60))
VEST_YELLOW = Material((206, 255, 0))
BARRIER_RED = Material((200, 30, 30))
WALL = Material((150, 120, 110))
CAR_COLOURS = (Material((40, 70, 150)), Material((180, 180, 185)), Material((30, 30, 32)), Material((150, 20, 24)))
SHIRT_COLOURS = (Material((120, 40, 120)), Material((40, 110, 160)), Material((200, 200, 200)), Material((90, 60, 40)))


@dataclass(frozen=True)
class Box:
    """Axis-aligned box between two NED corners (metres)."""

    min_ned_m: tuple[float, float, float]
    max_ned_m: tuple[float, float, float]
    material: Material


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder: centre (north, east), radius, and top/bottom ``down`` (top < bottom)."""

    north_m: float
    east_m: float
    radius_m: float
    top_down_m: float
    bottom_down_m: float
    material: Material


@dataclass(frozen=True)
class Sphere:
    """Sphere with centre in NED and radius, metres."""

    centre_ned_m: tuple[float, float, float]
    radius_m: float
    material: Material


Primitive = Box | Cylinder | Sphere


@dataclass
class SceneObject:
    """One thing in the world (a car, a tree, a person): primitives plus its class."""

    label: Label
    primitives: list[Primitive]
    name: str = ""

    def bounds_ned_m(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds of all primitives (for screen-space culling)."""
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for p in self.primitives:
            if isinstance(p, Box):
                a, b = np.array(p.min_ned_m), np.array(p.max_ned_m)
            elif isinstance(p, Cylinder):
                a = np.array([p.north_m - p.radius_m, p.east_m - p.radius_m, p.top_down_m])
                b = np.array([p.north_m + p.radius_m, p.east_m + p.radius_m, p.bottom_down_m])
            else:
                c = np.array(p.centre_ned_m)
                a, b = c - p.radius_m, c + p.radius_m
            lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        return lo, hi


@dataclass(frozen=True)
class GroundStrip:
    """A strip of ground between two east limits, running north without end."""

    east_min_m: float
    east_max_m: float
    label: Label
    material: Material


@dataclass
class World:
    """Ground strips (checked in order, first match wins) plus objects.

    Ground outside every strip is grass.
    """

    strips: list[GroundStrip] = field(default_factory=list)
    objects: list[SceneObject] = field(default_factory=list)

    def add(self, obj: SceneObject) -> SceneObject:
        self.objects.append(obj)
        return obj

    def instance_id(self, obj: SceneObject) -> int:
        """Instance id of an object in rendered masks (1-based; 0 = none)."""
        return self.objects.index(obj) + 1


# --- object builders ------------------------------------------------------------------
def parked_car(north_m: float, east_m: float, colour: Material = CAR_COLOURS[0], length_m: float = 4.3,
               width_m: float = 1.8, name: str = "car") -> SceneObject:
    """A parked car centred at (north, east), long axis along the street (north)."""
    n0, n1 = north_m - length_m / 2, north_m + length_m / 2
    e0, e1 = east_m - width_m / 2, east_m + width_m / 2
    body = Box((n0, e0, -0.95), (n1, e1, -0.25), colour)
    cabin = Box((n0 + 0.9, e0 + 0.12, -1.45), (n1 - 1.0, e1 - 0.12, -0.95), Material((60, 70, 80)))
    return SceneObject(Label.CAR, [body, cabin], name)


def tree(north_m: float, east_m: float, overhang_east_m: float = 0.0, canopy_bottom_m: float = 2.2,
         name: str = "tree") -> SceneObject:
    """A street tree; ``overhang_east_m`` pushes a low branch with foliage out over the path.

    The overhanging foliage's lowest point is ``canopy_bottom_m`` above ground:
    below a person's head (about 1.7 m) it is an obstacle at face height.
    """
    trunk = Cylinder(north_m, east_m, 0.18, -3.0, 0.0, BARK)
    crown = Sphere((north_m, east_m, -4.0), 1.6, FOLIAGE)
    prims: list[Primitive] = [trunk, crown]
    if overhang_east_m != 0.0:
        e_tip = east_m + overhang_east_m
        lo_e, hi_e = sorted((east_m, e_tip))
        prims.append(Box((north_m - 0.08, lo_e, -2.3), (north_m + 0.08, hi_e, -2.15), BARK))
        r = 0.9
        prims.append(Sphere((north_m, e_tip, -(canopy_bottom_m + r)), r, FOLIAGE))
        prims.append(Sphere((north_m, (east_m + e_tip) / 2, -(canopy_bottom_m + r + 0.3)), r, FOLIAGE))
    return SceneObject(Label.TREE, prims, name)


def pedestrian(north_m: float, east_m: float, shirt: Material = SHIRT_COLOURS[0], height_m: float = 1.72,
               name: str = "person") -> SceneObject:
    """A standing person: legs, torso and head."""
    legs = Cylinder(north_m, east_m, 0.17, -0.85, 0.0, TROUSERS)
    torso = Cylinder(north_m, east_m, 0.22, -(height_m - 0.25), -0.85, shirt)
    head = Sphere((north_m, east_m, -(height_m - 0.12)), 0.12, SKIN)
    return SceneObject(Label.PERSON, [legs, torso, head], name)


def vip(north_m: float, east_m: float, height_m: float = VipModel().height_m) -> SceneObject:
    """The visually impaired pedestrian in a fluorescent hazard vest."""
    obj = pedestrian(north_m, east_m, VEST_YELLOW, height_m, name="vip")
    obj.label = Label.VIP
    return obj


def barrier(north_m: float, east_min_m: float, east_max_m: float, name: str = "barrier") -> SceneObject:
    """A road-works barrier across the way (1.1 m high, 0.4 m deep)."""
    return SceneObject(Label.BARRIER, [Box((north_m - 0.2, east_min_m, -1.1), (north_m + 0.2, east_max_m, 0.0), BARRIER_RED)], name)


def wall(north_min_m: float, north_max_m: float, east_min_m: float, east_max_m: float, height_m: float = 3.0) -> SceneObject:
    """A building front."""
    return SceneObject(Label.BUILDING, [Box((north_min_m, east_min_m, -height_m), (north_max_m, east_max_m, 0.0), WALL)], "building")


# --- streets --------------------------------------------------------------------------
@dataclass(frozen=True)
class StreetLayout:
    """Cross-section of a street running north; east coordinates in metres.

    road | kerb | footpath | verge(grass) from west to east.
    """

    road_east_min_m: float = -7.0
    kerb_east_m: float = -1.5
    footpath_east_max_m: float = 2.0
    kerb_width_m: float = 0.15
    kerb_height_m: float = 0.12


def street(layout: StreetLayout = StreetLayout(), north_min_m: float = -30.0, north_max_m: float = 80.0) -> World:
    """A street: carriageway to the west, kerb, footpath, grass verge to the east."""
    world = World(
        strips=[
            GroundStrip(layout.road_east_min_m, layout.kerb_east_m, Label.ROAD, ASPHALT),
            GroundStrip(layout.kerb_east_m, layout.kerb_east_m + layout.kerb_width_m, Label.KERB, KERB_STONE),
            GroundStrip(layout.kerb_east_m + layout.kerb_width_m, layout.footpath_east_max_m, Label.FOOTPATH, PAVING),
        ]
    )
    k = layout.kerb_east_m
    world.add(SceneObject(Label.KERB, [Box((north_min_m, k, -layout.kerb_height_m), (north_max_m, k + layout.kerb_width_m, 0.0), KERB_STONE)], "kerb"))
    return world


# --- the paper's scenarios ------------------------------------------------------------
@dataclass
class Scenario:
    """A world plus where the VIP and the drone are, and what the planner should say.

    The VIP is not part of ``world``: the renderer draws them from the plain
    pose arguments (as a walker would supply them).

    ``expected_heading`` is one of "left", "straight", "right", or None when
    the expected outcome is a re-route request.
    """

    name: str
    world: World
    vip_north_m: float
    vip_east_m: float
    drone_position_ned_m: tuple[float, float, float]
    drone_yaw_rad: float = 0.0
    expected_heading: str | None = "straight"
    expected_reroute: bool = False
    description: str = ""


def _drone_behind(vip_north_m: float, vip_east_m: float, distance_m: float = 3.0, height_m: float = 3.5) -> tuple[float, float, float]:
    return (vip_north_m - distance_m, vip_east_m, -height_m)


def scenario_overhanging_tree() -> Scenario:
    """Paper scenario 1: footpath, a tree on the left overhangs the VIP's path at face height.

    The tree is not a detector class; only depth shows it.  Expected: right.
    """
    w = street(StreetLayout(road_east_min_m=-9.0, kerb_east_m=-4.0, footpath_east_max_m=3.0))
    w.add(tree(4.2, -2.2, overhang_east_m=2.0, canopy_bottom_m=1.5))
    return Scenario("overhanging-tree", w, 0.0, 0.0, _drone_behind(0.0, 0.0), expected_heading="right",
                    description="tree on the left overhangs the footpath ahead of the VIP")


def scenario_parked_cars() -> Scenario:
    """Paper scenario 2: the VIP walks at the side of a street with parked cars.

    The nearest car is within the danger distance and blocks the centre of
    the way; another car stands ahead on the left (the carriageway side);
    farther cars are warnings.  Expected: right.
    """
    w = street(StreetLayout(road_east_min_m=-8.0, kerb_east_m=2.5, footpath_east_max_m=6.0))
    w.add(parked_car(4.4, 0.1, CAR_COLOURS[0], name="near car"))
    w.add(parked_car(5.5, -2.6, CAR_COLOURS[2], name="left car"))
    w.add(parked_car(10.5, -1.0, CAR_COLOURS[1], name="far car"))
    w.add(parked_car(16.5, -1.0, CAR_COLOURS[3], name="farther car"))
    return Scenario("parked-cars", w, 0.0, 0.3, _drone_behind(0.0, 0.3), expected_heading="right",
                    description="VIP on the edge of the carriageway, a parked car ahead on the left")


def scenario_crowd() -> Scenario:
    """Paper scenario 3: a walkway with several pedestrians; the left is the least filled.

    Expected: left.
    """
    w = street(StreetLayout(road_east_min_m=-14.0, kerb_east_m=-6.0, footpath_east_max_m=6.0))
    for i, (n, e) in enumerate([(2.0, 0.15), (2.3, 0.9), (2.5, 1.7), (1.9, 2.5), (3.2, 0.6), (3.0, 2.2)]):
        w.add(pedestrian(n, e, SHIRT_COLOURS[i % len(SHIRT_COLOURS)], name=f"pedestrian {i}"))
    return Scenario("crowd", w, 0.0, 0.0, _drone_behind(0.0, 0.0), expected_heading="left",
                    description="pedestrians ahead in the centre and on the right")


def scenario_blocked_path() -> Scenario:
    """A road closure: barriers across the whole way ahead.  Expected: re-route."""
    w = street(StreetLayout(road_east_min_m=-8.0, kerb_east_m=-2.5, footpath_east_max_m=3.0))
    w.add(barrier(2.1, -8.0, -2.4, "barrier road"))
    w.add(barrier(2.3, -2.55, 0.6, "barrier footpath"))
    w.add(barrier(2.2, 0.45, 6.0, "barrier verge"))
    return Scenario("blocked-path", w, 0.0, 0.0, _drone_behind(0.0, 0.0), expected_heading=None, expected_reroute=True,
                    description="barriers across footpath, road and verge")


def scenario_clear_footpath(vip_east_m: float = 0.0) -> Scenario:
    """An empty footpath; ``vip_east_m`` moves the VIP across it (towards the kerb at -1.5 m)."""
    w = street()
    return Scenario("clear-footpath", w, 0.0, vip_east_m, _drone_behind(0.0, vip_east_m), expected_heading="straight",
                    description="nothing ahead")


SCENARIOS = {
    "overhanging-tree": scenario_overhanging_tree,
    "parked-cars": scenario_parked_cars,
    "crowd": scenario_crowd,
    "blocked-path": scenario_blocked_path,
    "clear-footpath": scenario_clear_footpath,
}
