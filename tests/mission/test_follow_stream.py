"""The offboard loop's tick shared by ``follow`` and the guided walk (mission.follow_stream), with the real follower."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from controllers.follower import Follower, FollowerConfig
from flightstack.follow_target import TargetFix
from flightstack.local_frame import LocalFrame
from flightstack.state import VehicleState
from mission.follow_stream import FollowStream
from mission.ports import WallClock

HOME = (57.147814, -2.102293, 60.0)


@pytest.fixture(scope="module")
def follower() -> Follower:
    return Follower(FollowerConfig())


def test_fixes_enter_the_local_frame_on_the_take_off_ground_and_never_in_the_future(follower):
    frame, clock = LocalFrame(*HOME), WallClock()
    stream = FollowStream(follower, frame, clock)
    lat, lon, _ = frame.to_global(np.array([10.0, -4.0, 0.0]))
    now = clock.now()
    later = time.monotonic() + 5.0  # a sender's clock ahead of ours: the fix is stamped now, not in 5 s
    fixes = [TargetFix(later, float(lat), float(lon), 61.0, (1.0, 0.5, 0.0)),
             TargetFix(time.monotonic(), math.nan, float(lon), 61.0, None)]  # garbled: skipped, not fed
    fed = stream.observe(fixes, ground_down_m=0.7, now_s=now)
    assert len(fed) == 1
    assert fed[0].time_s <= now
    assert np.allclose(fed[0].position_ned_m, [10.0, -4.0, 0.7], atol=1e-3)  # on the ground the drone took off from


def test_no_finite_estimate_gives_no_kinematics(follower):
    stream = FollowStream(follower, LocalFrame(*HOME), WallClock())
    assert stream.kinematics(VehicleState(), now_s=1.0) is None  # NaN position: nothing is stepped or sent
    state = VehicleState(position_ned_m=(1.0, 2.0, -5.0), velocity_ned_m_s=(0.0, 0.0, 0.0), yaw_rad=0.3,
                         position_stamp_s=time.monotonic() - 0.2)
    kin = stream.kinematics(state, now_s=stream.clock.now())
    assert kin is not None and kin.time_s < stream.clock.now()  # stamped when the position arrived
    assert np.allclose(kin.position_ned_m, [1.0, 2.0, -5.0])


def test_the_planners_vip_reference_is_the_estimate_relative_to_the_drone():
    """Where the camera misses the VIP the local planner measures from the follower's estimate, handed over as
    (ahead, right) of the drone's heading (mission.guide._vip_from_drone); none once the VIP counts as lost."""
    from mission.guide import _vip_from_drone

    follower = Follower(FollowerConfig())
    follower.observe_vip(10.0, np.array([5.0, 2.0, 0.0]))
    found = _vip_from_drone(follower, (np.array([-2.0, 2.0, -4.0]), 0.0), 10.0)  # drone 7 m south, facing north
    assert found.ahead_m == pytest.approx(7.0, abs=1e-6) and found.right_m == pytest.approx(0.0, abs=1e-6)
    assert found.heading_rad is None  # one fix: no walk seen, no heading
    found = _vip_from_drone(follower, (np.array([5.0, -5.0, -4.0]), math.pi / 2), 10.0)  # 7 m west, facing east
    assert found.ahead_m == pytest.approx(7.0, abs=1e-6) and found.right_m == pytest.approx(0.0, abs=1e-6)
    assert _vip_from_drone(follower, (np.array([5.0, -5.0, -4.0]), math.pi / 2), 10.0 + follower.config.vip_lost_after_s + 0.1) is None
    assert _vip_from_drone(follower, (np.array([np.nan, 0.0, -4.0]), 0.0), 10.0) is None


def test_the_planner_gets_the_vips_walking_heading_relative_to_the_drone():
    """The local planner's "ahead" is the VIP's walking heading, handed over less the drone's yaw: a VIP
    walking north-east seen by a drone facing north is 45 degrees right of it."""
    from mission.guide import _vip_from_drone

    follower = Follower(FollowerConfig())
    for i in range(60):  # 6 s walking north-east at 1 m/s
        t = 0.1 * i
        follower.observe_vip(t, np.array([t / math.sqrt(2.0), t / math.sqrt(2.0), 0.0]))
    found = _vip_from_drone(follower, (np.array([-5.0, 0.0, -4.0]), 0.0), 5.9)
    assert found.heading_rad == pytest.approx(math.pi / 4, abs=math.radians(5.0))
    found = _vip_from_drone(follower, (np.array([-5.0, 0.0, -4.0]), math.pi), 5.9)  # facing south: 135 degrees left
    assert found.heading_rad == pytest.approx(-3 * math.pi / 4, abs=math.radians(5.0))
