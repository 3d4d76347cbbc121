"""The stream's limits read from the mock autopilot over MAVLink (real UDP, unmodified MAVSDK)."""

from __future__ import annotations

import asyncio
import math

import pytest

from controllers.autopilot_limits import read_autopilot_limits, with_autopilot_gains
from controllers.follower import FollowerConfig
from flightstack import Vehicle
from sitl import MockAutopilot, SitlConfig

INSTANCE = 48  # clear of the sitl (0-3, 7, 9, 11), flightstack (20-39) and follow (47) tests

pytestmark = pytest.mark.timeout(60)


def test_limits_come_from_the_autopilot_and_a_bad_yaw_gain_is_named():
    params = {"MPC_JERK_AUTO": 2.0, "MPC_ACC_HOR": 1.5, "MC_YAW_P": -1.0, "MPC_XY_P": 1.2, "MPC_XY_VEL_P_ACC": -2.0}

    async def read():
        vehicle = await Vehicle.connect(f"udpin://0.0.0.0:{14540 + INSTANCE}", timeout_s=10.0, wait_healthy=False)
        try:
            return await read_autopilot_limits(vehicle)
        finally:
            await vehicle.close()

    ap = MockAutopilot(SitlConfig(instance=INSTANCE, speedup=5.0, params=params)).start()
    try:
        limits, values, failures = asyncio.run(read())
    finally:
        ap.stop()
    assert limits.max_jerk_xy_m_s3 == pytest.approx(2.0) and limits.max_accel_xy_m_s2 == pytest.approx(1.5)
    assert limits.max_speed_xy_m_s == pytest.approx(12.0)  # PX4's default, read all the same
    assert limits.max_yaw_rate_rad_s == pytest.approx(math.radians(60.0))
    assert "MC_YAW_P" not in values and "not positive" in failures["MC_YAW_P"]
    assert with_autopilot_gains(FollowerConfig(), values).autopilot_yaw_gain_1_s == FollowerConfig().autopilot_yaw_gain_1_s
    assert with_autopilot_gains(FollowerConfig(), {"MC_YAW_P": 3.5}).autopilot_yaw_gain_1_s == 3.5
    # the drag learner models PX4's cascade with the gains it flies; a bad one keeps PX4's default
    assert "MPC_XY_P" not in failures and "out of range" in failures["MPC_XY_VEL_P_ACC"]
    loop = with_autopilot_gains(FollowerConfig(), values).drag.loop
    assert loop.position_p_1_s == pytest.approx(1.2) and loop.velocity_p_1_s == 1.8 and loop.velocity_i_1_s2 == pytest.approx(0.4)
