"""The offboard loop's tick, shared by ``buddydrone follow`` and the guided walk: VIP fixes in, the setpoint out.

Why one: both commands fly the same follower through the same offboard
session, and the details in between are where two copies drift apart:

* a FOLLOW_TARGET fix goes into the local frame on the ground the drone took
  off from (flightstack's one definition of height), stamped on the loop's
  clock when it arrived, never later than now;
* the vehicle's telemetry is stamped when its position arrived (the follower
  allows for its age), and a non-finite estimate sends nothing: the session
  keeps streaming its last checked setpoint;
* the yaw is led for MAVSDK's rate-less setpoints
  (:meth:`controllers.follower.Follower.yaw_setpoint_without_rate`), and a
  setpoint the session refuses (fence, NaN) is logged while the last good
  one keeps streaming, so one bad step never ends a walk or a follow.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from controllers.follower import Follower, VehicleKinematics
from controllers.smoothing import SmoothedSetpoint
from flightstack.errors import SetpointRejected
from flightstack.follow_target import TargetFix
from flightstack.local_frame import LocalFrame
from flightstack.offboard import OffboardSession
from flightstack.state import VehicleState
from mission.ports import Clock

__all__ = ["FedFix", "FollowStream"]

log = logging.getLogger("mission.follow_stream")


@dataclass(frozen=True)
class FedFix:
    """A fix the follower took: its time on the loop's clock, local NED (m) and the fix itself."""

    time_s: float
    position_ned_m: np.ndarray
    fix: TargetFix


class FollowStream:
    """The follower between the VIP's fixes and the offboard session, on the loop's ``clock``."""

    def __init__(self, follower: Follower, frame: LocalFrame, clock: Clock) -> None:
        self.follower = follower
        self.frame = frame
        self.clock = clock
        self.step_s: list[float] = []  # wall seconds of each follower step (the MPC): where the loop's time goes

    def observe(self, fixes: Iterable[TargetFix], ground_down_m: float, now_s: float) -> list[FedFix]:
        """Feed the finite fixes to the follower, on the ground at ``ground_down_m`` (local down); returns those fed."""
        fed: list[FedFix] = []
        for fx in fixes:
            if not (math.isfinite(fx.latitude_deg) and math.isfinite(fx.longitude_deg)):
                continue
            n, e, _ = self.frame.to_ned(fx.latitude_deg, fx.longitude_deg)
            ned = np.array([float(n), float(e), ground_down_m])
            t_fix = min(now_s, self.clock.at_monotonic(fx.received_monotonic_s))
            vel = None if fx.velocity_ned_m_s is None else np.array([fx.velocity_ned_m_s[0], fx.velocity_ned_m_s[1], 0.0])
            # no std: FOLLOW_TARGET's position_cov is rarely filled in; the estimator measures the noise
            self.follower.observe_vip(t_fix, ned, vel, None)
            fed.append(FedFix(t_fix, ned, fx))
        return fed

    def kinematics(self, state: VehicleState, now_s: float) -> VehicleKinematics | None:
        """The vehicle as the follower sees it, stamped when its position arrived; None without a finite estimate."""
        stamp = state.position_stamp_s
        t_pos = min(now_s, self.clock.at_monotonic(stamp)) if math.isfinite(stamp) else now_s
        kin = VehicleKinematics(t_pos, np.array(state.position_ned_m, float), np.array(state.velocity_ned_m_s, float),
                                float(state.yaw_rad))
        if not (np.all(np.isfinite(kin.position_ned_m)) and math.isfinite(kin.yaw_rad)):
            return None
        return kin

    async def send(self, session: OffboardSession, state: VehicleState, now_s: float) -> tuple[SmoothedSetpoint, VehicleKinematics] | None:
        """One follower step streamed; None when nothing was sent (no estimate, or the session refused it).

        A session that ended (PX4 left OFFBOARD, a pilot took over) raises
        :class:`flightstack.errors.OffboardSessionEnded`: the caller decides what follows.
        """
        kin = self.kinematics(state, now_s)
        if kin is None:
            return None  # no fresh estimate: the session keeps streaming its last (checked) setpoint
        started = time.perf_counter()
        sp = self.follower.step(now_s, kin)
        self.step_s.append(time.perf_counter() - started)
        try:
            await session.set(position_ned_m=tuple(sp.position_ned_m), velocity_ned_m_s=tuple(sp.velocity_ned_m_s),
                              acceleration_ned_m_s2=tuple(sp.acceleration_ned_m_s2),
                              yaw_rad=self.follower.yaw_setpoint_without_rate(sp))
        except SetpointRejected as exc:  # a refused setpoint (fence, NaN) is logged; the last good one keeps streaming
            log.warning("setpoint refused: %s", exc)
            return None
        return sp, kin
