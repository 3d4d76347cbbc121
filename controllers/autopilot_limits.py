"""The setpoint stream's limits, read from the autopilot it streams to.

Why: PX4 flies an airframe within MPC_XY_VEL_MAX, MPC_ACC_HOR, MPC_JERK_AUTO
and friends, and a user or an airframe file may have set them calmer than
PX4's defaults.  A follower that assumed the defaults would ask such a
vehicle for motion it does not fly (PX4 applies no jerk limit of its own in
OFFBOARD), so every client that streams setpoints (``buddydrone follow``, the
guided walk) reads them first over the parameter protocol.  A parameter that
cannot be read keeps PX4's default and is named, so the caller can say so.
The same read brings the gains the follower models PX4 with: MC_YAW_P (the
yaw lead) and the horizontal position cascade's (the drag learner's model).
"""

from __future__ import annotations

from dataclasses import replace

from controllers.drag_compensation import HorizontalLoopGains
from controllers.follower import FollowerConfig
from controllers.smoothing import PX4_LIMIT_PARAMETERS, MotionLimits

__all__ = ["read_autopilot_limits", "with_autopilot_gains"]


async def read_autopilot_limits(vehicle) -> tuple[MotionLimits, dict[str, float], dict[str, str]]:
    """``(limits, values read, failures by name)`` from a connected ``flightstack.Vehicle``.

    The values also carry MC_YAW_P, the yaw loop's gain (``FollowerConfig.autopilot_yaw_gain_1_s``),
    and MPC_XY_P, MPC_XY_VEL_P_ACC, _I_ACC and _D_ACC (``HorizontalLoopGains``); a gain out of its
    range is listed as a failure, so the caller keeps PX4's default.

    Raises ``ValueError`` if the autopilot reports a limit that is not positive and finite.
    """
    readout = await vehicle.params.get_floats((*PX4_LIMIT_PARAMETERS, "MC_YAW_P", *HorizontalLoopGains.PARAMETERS))
    values, failures = dict(readout.values), dict(readout.failures)
    if "MC_YAW_P" in values and not values["MC_YAW_P"] > 0.0:  # a gain the yaw lead cannot divide by
        failures["MC_YAW_P"] = f"not positive: {values.pop('MC_YAW_P')}"
    for name in HorizontalLoopGains.PARAMETERS:
        if name in values:
            try:
                HorizontalLoopGains.from_params({name: values[name]})
            except ValueError:
                failures[name] = f"out of range: {values.pop(name)}"
    return MotionLimits.from_px4(values), values, failures


def with_autopilot_gains(config: FollowerConfig, values: dict[str, float]) -> FollowerConfig:
    """``config`` with the yaw-loop gain (MC_YAW_P) and the position cascade's gains the
    autopilot reported, where it reported them."""
    gain = values.get("MC_YAW_P")
    if gain is not None:
        config = replace(config, autopilot_yaw_gain_1_s=gain)
    if any(name in values for name in HorizontalLoopGains.PARAMETERS):
        config = replace(config, drag=replace(config.drag, loop=HorizontalLoopGains.from_params(values)))
    return config
