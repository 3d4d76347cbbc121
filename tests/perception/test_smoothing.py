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
