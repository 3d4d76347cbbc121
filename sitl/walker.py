"""A simulated VIP walking a scripted route in local NED: turns, stops, speed
changes and U-turns, with a little seeded sway.

Why: the follower must be judged on the manoeuvres that break naive
followers (PX4 Follow-Me: a 90 deg turn, a stop, a restart, a U-turn), in
simulated time and reproducibly.  The walker is a plain class: ``step(dt_s)``
advances it, ``state`` reads it; nothing here sleeps or touches the network.

A script is a sequence of legs:

* :class:`Walk` ``(distance_m, speed_m_s)``: straight ahead, reaching the
  speed with a human-like acceleration.
* :class:`Turn` ``(angle_deg, rate_deg_s, speed_m_s)``: an arc (positive =
  clockwise seen from above, i.e. to the right in NED); ``speed_m_s = 0``
  turns on the spot after stopping.
* :class:`Stop` ``(duration_s)``: decelerate and stand still.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controllers.angles import wrap_pi

__all__ = ["Stop", "Turn", "Walk", "Walker", "WalkerState", "px4_followme_walk", "random_walk"]


@dataclass(frozen=True)
class Walk:
    distance_m: float
    speed_m_s: float = 1.3


@dataclass(frozen=True)
class Turn:
    angle_deg: float
    rate_deg_s: float = 45.0
    speed_m_s: float = 1.0


@dataclass(frozen=True)
class Stop:
    duration_s: float


Leg = Walk | Turn | Stop


@dataclass
class WalkerState:
    """What a tracker would see of the VIP (ground truth), NED metres."""

    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    heading_rad: float
    leg_index: int
    leg_kind: str
    finished: bool


def px4_followme_walk(u_turn_speed_m_s: float = 1.2) -> list[Leg]:
    """The kind of walk PX4 Follow-Me was measured on (px4-facts.md): ~100 s at
    1.2-1.4 m/s with a 90 deg turn, a stop, a restart and a U-turn.

    The U-turn is walked at walking speed (60 deg/s, a 1.1 m radius at 1.2 m/s): PX4
    freezes the target's course below 1 m/s, and the model of PX4 Follow-Me
    (``controllers.px4_follow_me``) reproduces the table's behind-angle figures on this
    walk (19.9 / 114 deg at 10 Hz, 19.6 / 104 deg at 1 Hz against 19 / 98 and
    19 / 104), while a U-turn slowed to 0.6 m/s leaves it 180 deg off, far from the
    table.  ``u_turn_speed_m_s=0.6`` gives that harder walk.
    """
    return [
        Walk(30.0, 1.3),
        Turn(90.0, 45.0, 1.2),
        Walk(20.0, 1.4),
        Stop(8.0),
        Walk(15.0, 1.2),
        Turn(180.0, 60.0, u_turn_speed_m_s),
        Walk(30.0, 1.3),
    ]


def random_walk(seed: int, n_legs: int = 8) -> list[Leg]:
    """A seeded route of random legs (for robustness tests)."""
    rng = np.random.default_rng(seed)
    legs: list[Leg] = [Walk(float(rng.uniform(8, 20)), float(rng.uniform(0.9, 1.5)))]
    for _ in range(n_legs):
        kind = rng.choice(["walk", "turn", "stop", "uturn"], p=[0.4, 0.3, 0.15, 0.15])
        if kind == "walk":
            legs.append(Walk(float(rng.uniform(5, 20)), float(rng.uniform(0.6, 1.6))))
        elif kind == "turn":
            legs.append(Turn(float(rng.choice([-1, 1]) * rng.uniform(30, 100)), 45.0, float(rng.uniform(0.8, 1.3))))
        elif kind == "stop":
            legs.append(Stop(float(rng.uniform(2, 8))))
        else:
            legs.append(Turn(float(rng.choice([-180, 180])), 60.0, 0.6))
        legs.append(Walk(float(rng.uniform(5, 15)), float(rng.uniform(0.9, 1.5))))
    return legs


@dataclass
class Walker:
    """A pedestrian following ``legs`` from ``start_ned_m`` facing ``heading_rad``.

    ``accel_m_s2`` is how quickly they change speed (people: ~0.5-1 m/s^2);
    ``sway_m`` the amplitude of the seeded lateral sway of a walking gait.
    """

    legs: list[Leg]
    start_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    heading_rad: float = 0.0
    seed: int = 0
    accel_m_s2: float = 0.8
    sway_m: float = 0.03

    def __post_init__(self) -> None:
        if not self.legs:
            raise ValueError("a walk needs at least one leg")
        for leg in self.legs:
            values = [float(v) for v in vars(leg).values()]
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"leg {leg!r} has a non-finite value")
            if isinstance(leg, Walk) and (leg.distance_m < 0 or not 0.05 <= leg.speed_m_s <= 3):
                raise ValueError(f"bad walk leg {leg!r}")
            if isinstance(leg, Turn) and (leg.rate_deg_s <= 0 or not 0 <= leg.speed_m_s <= 3):
                raise ValueError(f"bad turn leg {leg!r}")
            if isinstance(leg, Stop) and leg.duration_s < 0:
                raise ValueError(f"bad stop leg {leg!r}")
        self._rng = np.random.default_rng(self.seed)
        self._sway_phase = float(self._rng.uniform(0, 2 * math.pi))
        self._sway_freq_hz = float(self._rng.uniform(0.8, 1.0))
        self._time_s = 0.0
        self._path_pos = np.array(self.start_ned_m, dtype=float)  # centre of gait
        self._heading = float(self.heading_rad)
        self._speed = 0.0
        self._leg = 0
        self._leg_progress = 0.0  # metres walked, degrees turned or seconds stood
        self._velocity = np.zeros(3)

    # --- reading -----------------------------------------------------------------
    @property
    def state(self) -> WalkerState:
        finished = self._leg >= len(self.legs)
        kind = "done" if finished else type(self.legs[self._leg]).__name__.lower()
        return WalkerState(
            time_s=self._time_s,
            position_ned_m=self._path_pos + self._sway_offset(),
            velocity_ned_m_s=self._velocity.copy(),
            heading_rad=self._heading,
            leg_index=self._leg,
            leg_kind=kind,
            finished=finished,
        )

    def _sway_offset(self) -> np.ndarray:
        s = self.sway_m * math.sin(2 * math.pi * self._sway_freq_hz * self._time_s + self._sway_phase)
        s *= min(1.0, self._speed / 0.5)
        return np.array([-math.sin(self._heading) * s, math.cos(self._heading) * s, 0.0])

    # --- advancing -----------------------------------------------------------------
    def _approach_speed(self, target_m_s: float, dt_s: float) -> None:
        dv = np.clip(target_m_s - self._speed, -self.accel_m_s2 * dt_s, self.accel_m_s2 * dt_s)
        self._speed = max(0.0, self._speed + float(dv))

    def _next_leg(self) -> None:
        self._leg += 1
        self._leg_progress = 0.0

    def step(self, dt_s: float) -> WalkerState:
        """Advance by dt_s seconds (any dt; internally sub-stepped at <= 20 ms)."""
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
        before = self._path_pos + self._sway_offset()
        remaining = dt_s
        while remaining > 1e-12:
            h = min(0.02, remaining)
            self._substep(h)
            remaining -= h
        after = self._path_pos + self._sway_offset()
        self._velocity = (after - before) / dt_s if dt_s > 0 else self._velocity
        return self.state

    def _substep(self, dt_s: float) -> None:
        self._time_s += dt_s
        if self._leg >= len(self.legs):
            self._approach_speed(0.0, dt_s)
            self._advance(dt_s)
            return
        leg = self.legs[self._leg]
        if isinstance(leg, Walk):
            remaining_m = leg.distance_m - self._leg_progress
            next_leg = self.legs[self._leg + 1] if self._leg + 1 < len(self.legs) else Stop(0.0)
            next_speed = next_leg.speed_m_s if isinstance(next_leg, (Walk, Turn)) else 0.0
            # brake in time for a slower next leg
            braking_m = max(0.0, self._speed**2 - next_speed**2) / (2 * self.accel_m_s2)
            target = leg.speed_m_s if remaining_m > braking_m else next_speed
            self._approach_speed(target, dt_s)
            self._leg_progress += self._advance(dt_s)
            if self._leg_progress >= leg.distance_m:
                self._next_leg()
        elif isinstance(leg, Turn):
            if leg.speed_m_s <= 0.05 and self._speed > 0.05:  # stop first, then turn on the spot
                self._approach_speed(0.0, dt_s)
                self._advance(dt_s)
                return
            self._approach_speed(leg.speed_m_s, dt_s)
            turn_step = min(abs(leg.angle_deg) - self._leg_progress, leg.rate_deg_s * dt_s)
            self._heading += math.copysign(math.radians(turn_step), leg.angle_deg)
            self._heading = wrap_pi(self._heading)
            self._leg_progress += turn_step
            self._advance(dt_s)
            if self._leg_progress >= abs(leg.angle_deg) - 1e-9:
                self._next_leg()
        else:
            self._approach_speed(0.0, dt_s)
            self._advance(dt_s)
            if self._speed <= 1e-6:
                self._leg_progress += dt_s
            if self._leg_progress >= leg.duration_s:
                self._next_leg()

    def _advance(self, dt_s: float) -> float:
        step_m = self._speed * dt_s
        self._path_pos = self._path_pos + step_m * np.array([math.cos(self._heading), math.sin(self._heading), 0.0])
        return step_m
