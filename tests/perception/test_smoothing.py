"""Hysteresis: one odd frame does not flip the cue; a lasting change does."""

from __future__ import annotations

from perception.smoothing import DecisionSmoother
from perception.types import Heading, LocalDecision


def decision(partition: int | None) -> LocalDecision:
    if partition is None:
        return LocalDecision(heading=None, reroute=True)
    return LocalDecision(heading=Heading(partition, 3, 0.0, ["left", "straight", "right"][partition], 2.0))


def test_single_frame_flicker_is_held():
    s = DecisionSmoother(frames=3)
    names = [s.smooth(decision(p)).heading.name for p in [1, 1, 0, 1, 2, 1, 1]]
    assert names == ["straight"] * 7


def test_change_lasting_the_hysteresis_is_taken():
    s = DecisionSmoother(frames=3)
    out = [s.smooth(decision(p)) for p in [1, 2, 2, 2, 2]]
    assert [d.heading.name for d in out] == ["straight", "straight", "straight", "right", "right"]
    assert "holding previous cue" in out[1].reasons[-1]


def test_reroute_needs_consecutive_frames():
    s = DecisionSmoother(frames=2)
    out = [s.smooth(decision(p)) for p in [1, None, 1, None, None]]
    assert [d.reroute for d in out] == [False, False, False, False, True]


def test_a_held_heading_round_the_far_side_of_what_is_now_in_the_lane_is_dropped_at_once():
    """Held for three frames at 2 Hz, "Go left" went on for 1.5 s after a person came into the VIP's lane on
    their left; the change to the way round passes at once (and any other change still waits)."""
    from perception.types import PassingSide

    s = DecisionSmoother(frames=3)
    s.smooth(decision(0))  # left
    right_round = LocalDecision(heading=Heading(2, 3, 0.5, "right", 2.0), passing=PassingSide(1, (3.0, -0.2)))
    assert s.smooth(right_round).heading.name == "right"
    # straight on, round a person on the right (the way round is left): the held "right" leads into them
    s = DecisionSmoother(frames=3)
    s.smooth(decision(2))
    straight_round = LocalDecision(heading=Heading(1, 3, -0.05, "straight", 2.0), passing=PassingSide(-1, (3.0, 0.2)))
    assert s.smooth(straight_round).heading.name == "straight"
    # a change the way round does not ask for waits its frames
    s = DecisionSmoother(frames=3)
    s.smooth(decision(0))
    assert s.smooth(LocalDecision(heading=Heading(2, 3, 0.5, "right", 2.0), passing=PassingSide(-1, (3.0, 0.2)))).heading.name == "left"
    assert s.smooth(decision(2)).heading.name == "left"
    # nor does a re-route request: one frame with no room does not throw the route away
    s = DecisionSmoother(frames=3)
    s.smooth(decision(0))
    blocked = LocalDecision(heading=None, reroute=True, passing=PassingSide(1, (3.0, -0.2)))
    assert not s.smooth(blocked).reroute


def test_a_held_heading_towards_a_danger_just_beside_the_lane_is_dropped_at_once():
    s = DecisionSmoother(frames=3)
    s.smooth(decision(2))  # right
    straight = LocalDecision(heading=Heading(1, 3, 0.0, "straight", 2.0), flank=1)  # a person just right of the lane
    assert s.smooth(straight).heading.name == "straight"
    s = DecisionSmoother(frames=3)
    s.smooth(decision(2))
    assert s.smooth(LocalDecision(heading=Heading(1, 3, 0.0, "straight", 2.0), flank=-1)).heading.name == "right"
