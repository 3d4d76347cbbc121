"""The simulated vehicle behind the mock, stepped directly in simulated time (no sockets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.mission_items import MissionItem
from flightstack.px4_modes import Px4Mode
from sitl import MockAutopilot, SitlConfig
from sitl.position_control import TrajectorySetpoint
from sitl.simulated_vehicle import SimulatedVehicle
from sitl.vehicle_model import GRAVITY_M_S2, MulticopterModel, WindModel


def test_vehicle_rests_on_the_ground_and_cannot_sink():
    model = MulticopterModel()
    model.reset(np.zeros(3), in_air=False)
    for _ in range(500):
        model.step(0.005, np.array([0.0, 0.0, -0.5 * GRAVITY_M_S2]), 0.0, armed=True)
    assert model.state.on_ground and model.state.position_ned_m[2] == 0.0


def test_non_finite_commands_leave_the_vehicle_idle_not_flung_away():
    vehicle = SimulatedVehicle(seed=1)
    vehicle.reset(np.array([0.0, 0.0, -5.0]))
    vehicle.model.step(0.005, np.array([math.nan, math.inf, -1e9]), math.nan, armed=True)
    s = vehicle.state
    assert np.all(np.isfinite(s.position_ned_m)) and np.all(np.isfinite(s.velocity_ned_m_s))
    assert np.linalg.norm(s.velocity_ned_m_s) < 0.1


def test_setpoint_without_motion_part_is_ignored():
    vehicle = SimulatedVehicle()
    vehicle.reset(np.array([0.0, 0.0, -5.0]))
    vehicle.set_setpoint(TrajectorySetpoint(position_ned_m=np.array([10.0, 0.0, -5.0])))
    vehicle.set_setpoint(TrajectorySetpoint(yaw_rad=1.0))  # yaw only: no sign of life
    vehicle.step(8.0)
    assert vehicle.state.position_ned_m[0] == pytest.approx(10.0, abs=0.3)


def test_battery_drains_faster_with_more_thrust():
    hover, climb = SimulatedVehicle(), SimulatedVehicle()
    for v in (hover, climb):
        v.reset(np.array([0.0, 0.0, -5.0]))
    climb.set_setpoint(TrajectorySetpoint(velocity_ned_m_s=np.array([3.0, 0.0, -2.0])))
    hover.step(20.0)
    climb.step(20.0)
    assert 0 < hover.state.battery_used_mah < climb.state.battery_used_mah


def test_wind_pushes_a_vehicle_that_only_commands_zero_acceleration():
    vehicle = SimulatedVehicle(wind=WindModel(mean_ned_m_s=(0.0, 4.0, 0.0)))
    vehicle.reset(np.array([0.0, 0.0, -5.0]))
    vehicle.set_setpoint(TrajectorySetpoint(position_ned_m=np.array([math.nan, math.nan, -5.0]), acceleration_ned_m_s2=np.array([0.0, 0.0, math.nan])))
    vehicle.step(5.0)
    assert vehicle.state.position_ned_m[1] > 3.0


def test_mission_square_timeline_is_close_to_px4_sih():
    """40 m square at 10 m with an RTL item, as in px4-sih-traces/mission.csv."""
    ap = MockAutopilot(SitlConfig(estimator_noise_m=0.0))
    dt = ap.dt_s
    for _ in range(int(4.5 / dt)):
        ap._step()
    home = ap.status.home
    d_lat = 40 / 111_111
    d_lon = 40 / (111_111 * math.cos(math.radians(home.latitude_deg)))
    items = [
        MissionItem.takeoff(0, home.latitude_deg, home.longitude_deg, 10.0),
        MissionItem.waypoint(1, home.latitude_deg + d_lat, home.longitude_deg, 10.0),
        MissionItem.waypoint(2, home.latitude_deg + d_lat, home.longitude_deg + d_lon, 10.0),
        MissionItem.waypoint(3, home.latitude_deg, home.longitude_deg + d_lon, 10.0),
        MissionItem.return_to_launch(4),
    ]
    ap._store_mission(0, items)
    assert ap.commander.arm(False) == 0
    assert ap.commander.set_mode(Px4Mode.MISSION) == 0
    t0 = ap.status.time_s
    reached: dict[int, float] = {}
    modes = []
    peak = 0.0
    while ap.status.armed and ap.status.time_s - t0 < 200:
        ap._step()
        seq = ap.navigator.progress.last_reached_seq
        if seq >= 0 and seq not in reached:
            reached[seq] = ap.status.time_s - t0
        if not modes or modes[-1] != ap.status.nav_mode:
            modes.append(ap.status.nav_mode)
        peak = max(peak, float(np.hypot(*ap.vehicle.state.velocity_ned_m_s[:2])))
    assert not ap.status.armed
    assert reached[0] == pytest.approx(12.3, abs=2.0)  # takeoff item reached (SIH 12.3 s)
    assert 7.0 <= reached[2] - reached[1] <= 14.0  # a 40 m leg (SIH 11.8 s)
    assert 4.0 <= peak <= 5.2  # cruise stays below MPC_XY_CRUISE + a little (SIH 4.3-4.6 m/s)
    assert modes[:2] == [Px4Mode.MISSION, Px4Mode.RTL]
    assert ap.status.nav_mode == Px4Mode.LOITER  # after the mission RTL and disarm: Hold
    assert math.hypot(*ap.vehicle.state.position_ned_m[:2]) < 1.0


def test_mission_ending_with_land_lands_there_once_and_disarms():
    ap = MockAutopilot(SitlConfig(estimator_noise_m=0.0))
    for _ in range(int(4.5 / ap.dt_s)):
        ap._step()
    home = ap.status.home
    d_lat = 15 / 111_111
    ap._store_mission(0, [MissionItem.takeoff(0, home.latitude_deg, home.longitude_deg, 5.0),
                          MissionItem.waypoint(1, home.latitude_deg + d_lat, home.longitude_deg, 5.0),
                          MissionItem.land(2, home.latitude_deg + d_lat, home.longitude_deg)])
    texts: list[str] = []
    announce = ap.status.announce
    ap.status.announce = lambda severity, text, tab=True: (texts.append(text), announce(severity, text, tab))
    assert ap.commander.arm(False) == 0 and ap.commander.set_mode(Px4Mode.MISSION) == 0
    t0 = ap.status.time_s
    while ap.status.armed and ap.status.time_s - t0 < 120:
        ap._step()
    assert not ap.status.armed
    assert ap.navigator.progress.finished and ap.navigator.progress.last_reached_seq == 2
    assert texts.count("Executing Mission") == 1  # the landed vehicle does not restart the mission
    assert ap.vehicle.state.position_ned_m[0] == pytest.approx(15.0, abs=1.0)
