"""Offboard setpoints and the checks every one must pass before it may fly.

Why here and not in the controllers: whatever computes a setpoint (MPC,
follower, a person typing), the last gate before the wire is the same.  A
non-finite number, a point outside the geofence or a velocity that would
carry the drone out of it is refused with a reason, and the previous
setpoint keeps flying.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightstack.errors import SetpointRejected

Vector3 = tuple[float, float, float]


@dataclass(frozen=True)
class Setpoint:
    """What the vehicle should do, in PX4's local NED frame.

    Supported combinations (PX4 SET_POSITION_TARGET_LOCAL_NED): position;
    velocity; acceleration; position + velocity (feed-forward); position +
    velocity + acceleration.  ``yaw_rad`` None keeps the last commanded
    heading (0 = north, positive clockwise).
    """

    position_ned_m: Vector3 | None = None
    velocity_ned_m_s: Vector3 | None = None
    acceleration_ned_m_s2: Vector3 | None = None
    yaw_rad: float | None = None

    @property
    def kind(self) -> str:
        parts = [name for name, v in (("position", self.position_ned_m), ("velocity", self.velocity_ned_m_s),
                                      ("acceleration", self.acceleration_ned_m_s2)) if v is not None]
        return "+".join(parts) or "empty"


SUPPORTED_KINDS = ("position", "velocity", "acceleration", "position+velocity", "position+velocity+acceleration")


@dataclass(frozen=True)
class Geofence:
    """Limits every setpoint must respect; heights are above the take-off ground, positive up.

    The fence is a vertical cylinder round ``center_ne_m`` between ``min_height_m``
    and ``max_height_m``. The methods take the fence's reference,
    ``reference_ned_m`` = (home north, home east, the take-off ground's down:
    :attr:`flightstack.VehicleState.fence_reference_ned_m`); heights never ride on
    HOME_POSITION's altitude, which real PX4 moves by 1-2 m in the minutes after take-off.
    """

    # radius of the cylinder; ``buddydrone follow`` flies the default, so its walk stays within 100 m of
    # home: a larger radius lets a walk go further, a smaller one stops a runaway sooner
    max_horizontal_distance_m: float = 100.0
    min_height_m: float = 1.0  # floor: nothing in offboard flies lower (landing is PX4's Land); the follower keeps >= 0.5 m over the head
    max_height_m: float = 30.0  # ceiling: well above the follower's 10 m band ceiling (BandConfig.max_height_m), so the follower never meets it
    # m/s: faster velocity setpoints are refused; the follower's stream is capped at this
    # (FollowerConfig.max_speed_xy_m_s), so it is never refused, and a walker needs far less
    max_horizontal_speed_m_s: float = 5.0
    max_vertical_speed_m_s: float = 2.0  # the follower climbs at most 1.5 m/s and sinks at most 1 m/s (follower_limits): never refused
    max_acceleration_m_s2: float = 5.0  # norm; the follower's acceleration, drag feed-forward included, stays within 4.5 (max_setpoint_accel_m_s2)
    # a velocity setpoint is refused (and a streamed one replaced by a hold) when flying it this
    # long would leave the fence: longer holds off further from the edge, shorter lets a velocity run nearer it
    velocity_lookahead_s: float = 1.0
    center_ne_m: tuple[float, float] | None = None  # the cylinder's axis (local NED north, east, metres); None: home

    def __post_init__(self) -> None:
        for name in ("max_horizontal_distance_m", "max_height_m", "max_horizontal_speed_m_s",
                     "max_vertical_speed_m_s", "max_acceleration_m_s2", "velocity_lookahead_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"Geofence.{name} must be a positive finite number, got {value}")
        if not (math.isfinite(self.min_height_m) and self.min_height_m < self.max_height_m):
            raise ValueError(f"Geofence.min_height_m must be finite and below max_height_m, got {self.min_height_m}")

    def violation_m(self, position_ned_m: Vector3, reference_ned_m: Vector3) -> float:
        """How far (metres) a point lies outside the fence; 0 inside."""
        cn, ce = self.center_ne_m if self.center_ne_m is not None else (reference_ned_m[0], reference_ned_m[1])
        horizontal = math.hypot(position_ned_m[0] - cn, position_ned_m[1] - ce) - self.max_horizontal_distance_m
        height = reference_ned_m[2] - position_ned_m[2]
        return max(0.0, horizontal, self.min_height_m - height, height - self.max_height_m)

    def describe_violation(self, position_ned_m: Vector3, reference_ned_m: Vector3) -> str:
        cn, ce = self.center_ne_m if self.center_ne_m is not None else (reference_ned_m[0], reference_ned_m[1])
        distance = math.hypot(position_ned_m[0] - cn, position_ned_m[1] - ce)
        height = reference_ned_m[2] - position_ned_m[2]
        if distance > self.max_horizontal_distance_m:
            return f"{distance:.1f} m from the fence centre, limit {self.max_horizontal_distance_m:g} m"
        if height < self.min_height_m:
            return f"height {height:.2f} m above the take-off ground is below the floor of {self.min_height_m:g} m"
        return f"height {height:.2f} m above the take-off ground is above the ceiling of {self.max_height_m:g} m"


def _vector(name: str, value) -> Vector3 | None:
    if value is None:
        return None
    try:
        vec = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise SetpointRejected(f"{name} must be three numbers, got {value!r}") from None
    if len(vec) != 3:
        raise SetpointRejected(f"{name} must have three components (north, east, down), got {len(vec)}")
    if not all(math.isfinite(v) for v in vec):
        raise SetpointRejected(f"{name} is not finite: {vec}")
    return vec[0], vec[1], vec[2]


def make_setpoint(position_ned_m=None, velocity_ned_m_s=None, acceleration_ned_m_s2=None, yaw_rad=None) -> Setpoint:
    """Build a :class:`Setpoint` from loose input, refusing non-finite or malformed values."""
    if yaw_rad is not None:
        try:
            yaw_rad = float(yaw_rad)
        except (TypeError, ValueError):
            raise SetpointRejected(f"yaw_rad must be a number, got {yaw_rad!r}") from None
        if not math.isfinite(yaw_rad):
            raise SetpointRejected(f"yaw_rad is not finite: {yaw_rad}")
    sp = Setpoint(_vector("position_ned_m", position_ned_m), _vector("velocity_ned_m_s", velocity_ned_m_s),
                  _vector("acceleration_ned_m_s2", acceleration_ned_m_s2), yaw_rad)
    if sp.kind not in SUPPORTED_KINDS:
        raise SetpointRejected(f"PX4 offboard has no {sp.kind} setpoint; use one of {', '.join(SUPPORTED_KINDS)}")
    return sp


def check_setpoint(sp: Setpoint, fence: Geofence, reference_ned_m: Vector3, current_ned_m: Vector3 | None) -> None:
    """Raise :class:`SetpointRejected` unless ``sp`` is safe to stream."""
    if not all(math.isfinite(v) for v in reference_ned_m):
        raise SetpointRejected("home or the take-off ground unknown: the geofence and altitude limits cannot be checked")
    if sp.position_ned_m is not None and fence.violation_m(sp.position_ned_m, reference_ned_m) > 0:
        raise SetpointRejected("position outside the geofence: " + fence.describe_violation(sp.position_ned_m, reference_ned_m))
    if sp.velocity_ned_m_s is not None:
        vn, ve, vd = sp.velocity_ned_m_s
        if math.hypot(vn, ve) > fence.max_horizontal_speed_m_s:
            raise SetpointRejected(
                f"horizontal speed {math.hypot(vn, ve):.2f} m/s over the limit of {fence.max_horizontal_speed_m_s:g} m/s")
        if abs(vd) > fence.max_vertical_speed_m_s:
            raise SetpointRejected(f"vertical speed {abs(vd):.2f} m/s over the limit of {fence.max_vertical_speed_m_s:g} m/s")
        if sp.position_ned_m is None and velocity_leaves_fence(sp.velocity_ned_m_s, fence, reference_ned_m, current_ned_m):
            if current_ned_m is None:  # unsafe (velocity_leaves_fence), and no point to project from
                raise SetpointRejected("velocity setpoint without a local position: the geofence cannot be checked")
            ahead = _ahead(current_ned_m, sp.velocity_ned_m_s, fence.velocity_lookahead_s)
            raise SetpointRejected("velocity would leave the geofence within "
                                   f"{fence.velocity_lookahead_s:g} s: " + fence.describe_violation(ahead, reference_ned_m))
    if sp.acceleration_ned_m_s2 is not None:
        magnitude = math.sqrt(sum(a * a for a in sp.acceleration_ned_m_s2))
        if magnitude > fence.max_acceleration_m_s2:
            raise SetpointRejected(f"acceleration {magnitude:.2f} m/s^2 over the limit of {fence.max_acceleration_m_s2:g} m/s^2")


def _ahead(current: Vector3, velocity: Vector3, lookahead_s: float) -> Vector3:
    return (current[0] + velocity[0] * lookahead_s, current[1] + velocity[1] * lookahead_s,
            current[2] + velocity[2] * lookahead_s)


def velocity_leaves_fence(velocity: Vector3, fence: Geofence, reference_ned_m: Vector3, current_ned_m: Vector3 | None) -> bool:
    """True when flying ``velocity`` for the look-ahead puts the vehicle (further) outside the fence."""
    if current_ned_m is None or not all(math.isfinite(v) for v in current_ned_m):
        return True  # no position: a velocity command cannot be checked, so it is not safe
    ahead = _ahead(current_ned_m, velocity, fence.velocity_lookahead_s)
    after = fence.violation_m(ahead, reference_ned_m)
    return after > 0 and after >= fence.violation_m(current_ned_m, reference_ned_m)
