"""The paper's model of the person being guided (the VIP), defined once.

Why one module: the camera-geometry band (``controllers.geometry``), the local
planner's danger zone (``perception.local_planner``), the simulated walker and
the command line's ``--walking-speed`` all need the same h'', x, t_detect,
t_react, w and d'.  When each kept its own copy they disagreed: the band
guaranteed 2.09 m of view ahead of the VIP while the planner's danger zone
reached 2.90 m, so an obstacle could be "danger" before the drone was required
to see it.  With one model the band always keeps the planner's whole safety
distance in view.

It lives in perception (the lowest layer that needs it: controllers and mission
sit above and read it here).

Symbols (paper, Section III; ../shared/DESIGN.md):

========================  ======  ====================================================
field                     paper   meaning
========================  ======  ====================================================
``height_m``              h''     the VIP's height (the band keeps their head in view)
``walking_speed_m_s``     x       nominal walking speed in eq. 2 (routes' time too)
``t_detect_s``            t_det   camera frame to obstacle identified
``t_react_s``             t_rea   cue heard to the VIP reacting
``buffer_fraction``               d_buffer = buffer_fraction * d' (paper: 0.05)
``required_width_m``      w       free lateral width the VIP needs to pass
``body_radius_m``                 the body as a circle seen from above (the danger zone's reach, collisions)
========================  ======  ====================================================

d' = x (t_detect + t_react) (eq. 2): :meth:`VipModel.safety_distance_m`;
d' + d_buffer: :meth:`VipModel.lookahead_m`; that beyond the front of the body, the ground
ahead the drone must see and the planner's danger zone: :meth:`VipModel.view_ahead_m`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["PAPER_T_DETECT_S", "VIP_REACTION_TIME_S", "VipModel"]

#: Detection latency from the paper's DNN table (90th percentile, RTX 3060),
#: summed as if the four models ran one after another on a frame
#: (VIP YOLOv8 10 ms + obstacle YOLOv8 27 ms + Detectron2 108 ms + MiDaS 16 ms).
#: The sum is the conservative choice; run concurrently the slowest, 108 ms, applies.
#: On this project's CPU pipeline the default frame takes 26 ms (bench/perception_bench.py).
PAPER_T_DETECT_S: float = (10.0 + 27.0 + 108.0 + 16.0) / 1000.0

#: Cue heard to reaction, seconds.  The paper gives no figure, only that it is longer
#: for visually impaired people (Wood 1994); 2.0 s is the conservative end of the
#: 1.5-2.0 s this project used, chosen so the danger zone errs long.
VIP_REACTION_TIME_S: float = 2.0


@dataclass(frozen=True)
class VipModel:
    """The person being guided: height, walking speed, reaction and the width they need (units in the names)."""

    height_m: float = 1.7  # h'': an adult's height; the band keeps the head (and 2/3 of the body) in view
    walking_speed_m_s: float = 1.2  # x of eq. 2: a guided VIP's pace (sighted adults walk 1.3-1.4 m/s)
    t_detect_s: float = PAPER_T_DETECT_S  # eq. 2: the paper's four DNNs in series (90th percentile), 0.161 s
    t_react_s: float = VIP_REACTION_TIME_S  # eq. 2: cue to reaction; the conservative 2.0 s (VIPs react slower)
    buffer_fraction: float = 0.05  # d_buffer = 0.05 d', the paper's experiments
    required_width_m: float = 0.8  # w: a walker with a long cane sweeps about shoulder width plus 0.1-0.2 m
    # the body seen from above as a circle: half an adult's shoulder width (~0.46 m) plus a little for arm swing.
    # Distances to obstacles are measured from where the VIP's box meets the ground, their heels as the drone
    # sees them from behind (0.2-0.35 m short of the body's centre in the crowd walk), so the front of the body
    # is a body's depth, 2 r, further on; the simulator's collisions use the same circle
    body_radius_m: float = 0.25
    # after reacting, a step aside round an obstacle takes this long at walking pace (the paper's d' ends at the
    # reaction: advised at d', a VIP reacting in 2 s walked into what stood on their line, 5 times in 95 m of crowd)
    t_sidestep_s: float = 1.5

    def __post_init__(self) -> None:
        for name in ("height_m", "t_detect_s", "t_react_s", "required_width_m", "t_sidestep_s", "body_radius_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"VipModel.{name} must be a positive finite number, got {value!r}")
        if not (math.isfinite(self.walking_speed_m_s) and 0.0 <= self.walking_speed_m_s <= 5.0):
            raise ValueError(f"walking_speed_m_s must be in [0, 5] m/s, got {self.walking_speed_m_s!r}")
        if not (math.isfinite(self.buffer_fraction) and 0.0 <= self.buffer_fraction <= 1.0):
            raise ValueError(f"buffer_fraction must be in [0, 1], got {self.buffer_fraction!r}")

    def safety_distance_m(self, walking_speed_m_s: float | None = None) -> float:
        """d' of eq. 2, metres: how far ahead of the VIP the path must be clear.

        ``walking_speed_m_s`` overrides the nominal x (the follower passes the
        estimated speed, so a VIP who hurries gets a longer zone)."""
        speed = self.walking_speed_m_s if walking_speed_m_s is None else float(walking_speed_m_s)
        return speed * (self.t_detect_s + self.t_react_s)

    def view_ahead_m(self, walking_speed_m_s: float | None = None) -> float:
        """d' + d_buffer beyond the front of the body, metres from the VIP's heels: the ground the drone must keep
        in view ahead (the band) and the planner's danger zone (``PlannerConfig.danger_distance_m``).

        Distances are measured from where the VIP's box meets the ground, the heels as seen from behind; the
        front of the body is 2 ``body_radius_m`` beyond, and eq. 2's d' must end there."""
        return self.lookahead_m(walking_speed_m_s) + 2.0 * self.body_radius_m

    def avoidance_distance_m(self, walking_speed_m_s: float | None = None) -> float:
        """:meth:`view_ahead_m` plus the step aside itself, metres: how far ahead a way round must be advised.

        Eq. 2's d' is the distance walked until the VIP *reacts*; the step aside round the obstacle
        needs ``t_sidestep_s`` more at walking pace.  The walk's local planner advises a heading for
        obstacles this far ahead (``PlannerConfig.avoid_within_m``), not only within d'."""
        speed = self.walking_speed_m_s if walking_speed_m_s is None else float(walking_speed_m_s)
        return self.view_ahead_m(walking_speed_m_s) + speed * self.t_sidestep_s

    def lookahead_m(self, walking_speed_m_s: float | None = None) -> float:
        """d' + d_buffer, metres: eq. 2 with the paper's buffer (the drone keeps this in view beyond the front of
        the body, :meth:`view_ahead_m`; the cue's heading is aimed this far ahead)."""
        return self.safety_distance_m(walking_speed_m_s) * (1.0 + self.buffer_fraction)
