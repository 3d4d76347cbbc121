"""The way round the obstacle in the VIP's lane (perception.local_planner.passing_side): the side they stand
on, kept while the same obstacle stays near their line."""

from __future__ import annotations

from perception.local_planner import flanking_side, passing_side
from perception.types import SAME_OBSTACLE_M, Detection, Level, ObstacleAssessment, PassingSide

LANE_HALF_M = 0.4


def person(lateral_m: float, ahead_m: float = 1.2, north_m: float = 5.0, east_m: float = 20.0) -> tuple[ObstacleAssessment, float]:
    det = Detection("person", (300.0, 200.0, 340.0, 300.0))
    a = ObstacleAssessment(det, ahead_m, ahead_m, Level.DANGER, ground_ne_m=(north_m, east_m), lateral_m=lateral_m,
                           in_lane=abs(lateral_m) <= LANE_HALF_M)
    return a, ahead_m


def test_round_the_side_the_vip_stands_on():
    assert passing_side([person(0.1)], LANE_HALF_M).side == -1  # right of their line: round it on the left
    assert passing_side([person(-0.1)], LANE_HALF_M).side == 1
    assert passing_side([person(0.6)], LANE_HALF_M) is None  # beside the lane: not in their way


def test_the_way_round_one_person_does_not_flip_as_the_vip_sways():
    """Decided afresh, a person 0.1 m off the line was passed left, right, left as the VIP swayed 0.3 m."""
    kept = passing_side([person(0.1)], LANE_HALF_M)
    for lateral_m in (-0.05, -0.15, 0.0, 0.1, -0.19):
        kept = passing_side([person(lateral_m, north_m=5.0 + 0.1 * lateral_m)], LANE_HALF_M, kept)
        assert kept.side == -1, lateral_m
    # clearly on the other side now (beyond half the lane): the near side wins again
    assert passing_side([person(-0.3)], LANE_HALF_M, kept).side == 1
    # another obstacle (further than SAME_OBSTACLE_M from the kept one) is decided on its own
    other = person(-0.1, east_m=20.0 + 2.0 * SAME_OBSTACLE_M)
    assert passing_side([other], LANE_HALF_M, PassingSide(-1, (5.0, 20.0))).side == 1


def test_a_wide_obstacle_is_passed_past_its_nearer_edge_not_its_nearest_corner():
    """A car parked across the VIP's line, 1.1 m of it left of their line and 0.7 m right: its nearest
    corner stands 0.4 m right, which alone said "round it on the left", the longer step (1.35 m against 0.95 m)."""
    car, d = person(0.4)
    car.lateral_extent_m = (-1.1, 0.7)
    assert car.lateral_centre_m < 0.0
    assert passing_side([(car, d)], LANE_HALF_M).side == 1
    car.lateral_extent_m = (-0.3, 1.5)  # most of it right of the line: round it on the left
    assert passing_side([(car, d)], LANE_HALF_M).side == -1


def test_a_danger_just_beside_the_lane_is_the_flank_not_a_way_round():
    beside, d = person(0.6)  # outside the lane (0.4 m), within another half lane
    assert not beside.in_lane and passing_side([(beside, d)], LANE_HALF_M) is None
    assert flanking_side([(beside, d)], LANE_HALF_M) == 1
    assert flanking_side([person(-0.7)], LANE_HALF_M) == -1
    assert flanking_side([person(0.9)], LANE_HALF_M) == 0  # beyond it: nothing to keep away from
    far, d = person(0.6, ahead_m=5.0)
    far.level = Level.WARNING
    assert flanking_side([(far, d)], LANE_HALF_M) == 0  # not yet a danger


def test_a_danger_level_with_the_vip_is_the_flank_however_near_their_line():
    """A person standing at the VIP's side, level with them (0.1 m behind their heels, 0.3 m right): not in
    their lane ahead, but "Go right" walked the crowd walk's VIP into them."""
    level, d = person(0.3, ahead_m=-0.1)
    level.in_lane = False  # the lane is ahead of the VIP
    assert flanking_side([(level, d)], LANE_HALF_M, level_m=0.5) == 1
    assert flanking_side([(level, d)], LANE_HALF_M, level_m=0.0) == 0  # level counts only within the tolerance
    behind, d = person(0.3, ahead_m=-0.8)
    behind.in_lane = False
    assert flanking_side([(behind, d)], LANE_HALF_M, level_m=0.5) == 0  # passed: behind them
