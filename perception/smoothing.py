"""Temporal hysteresis for the local decision, so the spoken cue does not flicker.

Why: per-frame decisions jitter when an obstacle sits on a partition border
or a detection blinks for one frame.  A VIP who hears "left, straight, left"
in one second stops trusting the cue.  The smoother holds the current
heading until a different one has won ``frames`` frames in a row, and only
passes a re-route request on after as many consecutive frames without a safe
partition.  Danger and road-edge warnings pass through undelayed: safety
information must never wait.  Nor does a change that takes the VIP off the far
side of what now stands in their lane (``LocalDecision.passing``): held for
three frames at the walk's 2 Hz, "Go left" went on for 1.5 s after a person
came into the VIP's lane on the left, and they stepped into that person.  Nor one away from a danger
just beside the lane (``LocalDecision.flank``).
"""

from __future__ import annotations

import copy

from perception.types import LocalDecision, on_far_side, towards_side


class DecisionSmoother:
    """Hysteresis over frames on the heading partition and the re-route flag."""

    def __init__(self, frames: int = 3) -> None:
        if frames < 1:
            raise ValueError("frames must be >= 1")
        self.frames = frames
        self._current: LocalDecision | None = None
        self._candidate_key: object = None
        self._candidate_count = 0

    @staticmethod
    def _key(decision: LocalDecision) -> object:
        return "reroute" if decision.reroute or decision.heading is None else decision.heading.partition

    def smooth(self, raw: LocalDecision) -> LocalDecision:
        """The decision to announce for this frame (a copy of ``raw`` or of the held one)."""
        key = self._key(raw)
        if self._current is None:
            self._current = raw
            self._candidate_key, self._candidate_count = key, self.frames
            return raw
        if key == self._key(self._current) or _round_the_far_side(self._current, raw):
            self._current = raw
            self._candidate_key, self._candidate_count = key, 0
            return raw
        if key == self._candidate_key:
            self._candidate_count += 1
        else:
            self._candidate_key, self._candidate_count = key, 1
        if self._candidate_count >= self.frames:
            self._current = raw
            self._candidate_count = 0
            return raw
        held = copy.copy(raw)
        held.heading = self._current.heading
        held.reroute = self._current.reroute
        held.reasons = list(raw.reasons) + [f"holding previous cue ({self._candidate_count}/{self.frames} frames for the change)"]
        return held


def _round_the_far_side(held: LocalDecision, raw: LocalDecision) -> bool:
    """Whether the held heading leads round the far side of the obstacle now in the VIP's lane, or towards a
    danger just beside it, and ``raw`` has a heading to give instead (a re-route request still waits its frames)."""
    passing, heading = raw.passing, held.heading
    if heading is None or raw.heading is None:
        return False
    if towards_side(heading.partition, heading.n_partitions, raw.flank):  # a danger just beside the lane
        return True
    if passing is None or not passing.side:
        return False
    return on_far_side(heading.partition, heading.n_partitions, passing.side)
