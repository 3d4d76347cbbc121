"""The setpoint stream's limits, read from the autopilot it streams to.

Why: PX4 flies an airframe within MPC_XY_VEL_MAX, MPC_ACC_HOR, MPC_JERK_AUTO
and friends, and a user or an airframe file may have set them calmer than
PX4's defaults.  A follower that assumed the defaults would ask such a
vehicle for motion it does not fly (PX4 applies no jerk limit of its own in
OFFBOARD), so every client that streams setpoints (``buddydrone follow``, the
guided walk) reads them first over the parameter protocol.  A parameter that
cannot be read keeps PX4's default and is named, so the caller can say so.
"""

from __future__ import annotations

from dataclasses import replace

from controllers.follower import FollowerConfig
from controllers.smoothing import PX4_LIMIT_PARAMETERS, MotionLimits

__all__ = ["read_autopilot_limits", "with_autopilot_yaw_gain"]


async def read_autopilot_limits(vehicle) -> tuple[MotionLimits, dict[str, float], dict[str, str]]:
    """``(limits, values read, failures by name)`` from a connected ``flightstack.Vehicle``.

    The values also carry MC_YAW_P, the yaw loop's gain (``FollowerConfig.autopilot_yaw_gain_1_s``;
    a value that is not positive is listed as a failure, so the caller keeps PX4's 2.8).

    Raises ``ValueError`` if the autopilot reports a limit that is not positive and finite.
    """
    readout = await vehicle.params.get_floats((*PX4_LIMIT_PARAMETERS, "MC_YAW_P"))
    values, failures = dict(readout.values), dict(readout.failures)
    if "MC_YAW_P" in values and not values["MC_YAW_P"] > 0.0:  # a gain the yaw lead cannot divide by
        failures["MC_YAW_P"] = f"not positive: {values.pop('MC_YAW_P')}"
    return MotionLimits.from_px4(values), values, failures


def with_autopilot_yaw_gain(config: FollowerConfig, values: dict[str, float]) -> FollowerConfig:
    """``config`` with the yaw-loop gain the autopilot reported (MC_YAW_P), if it reported one."""
    gain = values.get("MC_YAW_P")
    return config if gain is None else replace(config, autopilot_yaw_gain_1_s=gain)
