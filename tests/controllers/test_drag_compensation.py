"""Drag feed-forward: the coefficient is learnt on PX4's position cascade with drag, and it closes the tracking gap."""

import math

import numpy as np
import pytest

from controllers.drag_compensation import DragCompensation, DragCompensationConfig
from controllers.smoothing import MotionLimits, SetpointSmoother
from sitl.simulated_vehicle import SimulatedVehicle, TrajectorySetpoint
from sitl.vehicle_model import AirframeParams

PERIOD_S = 0.02


def _fly_zigzag(drag_n_per_m_s: float, compensate: bool, duration_s: float = 80.0) -> tuple[float, float]:
    """Jerk-limited legs between corners 8 m apart; returns (learnt coefficient, RMS gap vehicle-stream)."""
    veh = SimulatedVehicle(seed=0, airframe=AirframeParams(linear_drag_n_per_m_s=drag_n_per_m_s))
    veh.reset(np.array([0.0, 0.0, -5.0]), in_air=True)
    smoother = SetpointSmoother(MotionLimits(max_speed_xy_m_s=4.0), PERIOD_S)
    smoother.reset(0.0, np.array([0.0, 0.0, -5.0]), np.zeros(3), np.zeros(3), 0.0)
    comp = DragCompensation(DragCompensationConfig(learn=compensate, initial_1_s=0.5 if compensate else 0.0))
    corners = [np.array([8.0, 0.0, -5.0]), np.array([8.0, 8.0, -5.0]), np.array([0.0, 8.0, -5.0]), np.array([0.0, 0.0, -5.0])]
    gaps = []
    for k in range(int(duration_s / PERIOD_S)):
        t = k * PERIOD_S
        smoother.set_target(corners[int(t // 5.0) % 4], np.zeros(3), np.zeros(3), 0.0, 0.0)
        _p, v, _a = smoother.state
        comp.learn(PERIOD_S, veh.state.velocity_ned_m_s, v[:3])
        sp = smoother.step()
        acc = comp.feed_forward(sp.acceleration_ned_m_s2, sp.velocity_ned_m_s)
        veh.set_setpoint(TrajectorySetpoint(position_ned_m=sp.position_ned_m, velocity_ned_m_s=sp.velocity_ned_m_s,
                                            acceleration_ned_m_s2=acc, yaw_rad=0.0))
        veh.step(PERIOD_S)
        if t > duration_s / 2:
            gaps.append(np.linalg.norm(veh.state.position_ned_m[:2] - sp.position_ned_m[:2]))
    return comp.coefficient_1_s, float(np.sqrt(np.mean(np.square(gaps))))


@pytest.mark.parametrize("drag", [0.3, 1.0])
def test_the_coefficient_is_learnt_and_the_gap_closes(drag):
    learnt, gap = _fly_zigzag(drag, compensate=True)
    _none, gap_uncompensated = _fly_zigzag(drag, compensate=False)
    print(f"drag {drag}: learnt {learnt:.2f} 1/s, gap RMS {gap:.2f} m (uncompensated {gap_uncompensated:.2f} m)")
    assert abs(learnt - drag) < 0.3
    # SIH's drag: the gap at least halves; a light drag (the attitude lag then weighs as much): no worse
    assert gap < (0.5 if drag >= 1.0 else 1.05) * gap_uncompensated


def test_bad_telemetry_leaves_the_coefficient_finite_and_bounded():
    comp = DragCompensation(DragCompensationConfig(initial_1_s=0.5, max_1_s=2.0))
    assert comp.learn(0.02, np.array([math.nan, 0, 0]), np.array([2.0, 0, 0])) == 0.5
    assert comp.learn(0.02, np.zeros(3), np.array([math.inf, 0, 0])) == 0.5
    assert comp.learn(math.nan, np.zeros(3), np.array([2.0, 0, 0])) == 0.5
    for k in range(10_000):  # a vehicle stuck while the stream keeps speeding up: bounded
        comp.learn(0.02, np.zeros(3), np.array([0.001 * k, 0, 0]))
    assert 1.9 < comp.coefficient_1_s <= 2.0  # read as a heavy drag, held at the bound
    acc = comp.feed_forward(np.zeros(3), np.array([1.0, -1.0, 0.5]))
    assert np.allclose(acc, [2.0, -2.0, 0.0])  # horizontal only


def test_config_is_validated():
    with pytest.raises(ValueError):
        DragCompensationConfig(initial_1_s=3.0, max_1_s=2.0)
    with pytest.raises(ValueError):
        DragCompensationConfig(gain_1_s=math.nan)


def test_a_steady_error_teaches_nothing():
    """In steady flight PX4's integrator has cancelled the drag; an error that stays (a biased
    velocity estimate, old telemetry) is not drag, and learning from such a gap once made c drift
    to its bound.  The cascade model starts in steady flight, so no start-up transient teaches either."""
    comp = DragCompensation(DragCompensationConfig(initial_1_s=0.5))
    for _ in range(15_000):  # 300 s at 1.3 m/s, the vehicle 5 cm/s slow throughout
        comp.learn(0.02, np.array([1.25, 0, 0]), np.array([1.3, 0, 0]))
    assert abs(comp.coefficient_1_s - 0.5) < 1e-6


def test_the_feed_forward_stays_within_the_cap_and_shortens_only_the_drag():
    comp = DragCompensation(DragCompensationConfig(initial_1_s=1.0, learn=False))
    plan = np.array([1.0, 0.5, -0.3])
    rng = np.random.default_rng(0)
    for _ in range(200):
        v = rng.uniform(-6.0, 6.0, 3)
        out = comp.feed_forward(plan, v, max_norm_m_s2=4.5)
        assert np.all(np.isfinite(out)) and np.linalg.norm(out) <= 4.5 + 1e-9
        uncapped = comp.feed_forward(plan, v)
        if np.linalg.norm(uncapped) <= 4.5:
            assert np.allclose(out, uncapped)  # within the cap: untouched
        else:
            drag, sent = uncapped - plan, out - plan
            assert np.allclose(np.cross(drag, sent), 0.0, atol=1e-9) and drag @ sent >= 0  # the drag, shortened
    big = np.array([6.0, 0.0, 0.0])  # a plan over the cap itself: scaled to it
    assert np.allclose(comp.feed_forward(big, np.zeros(3), max_norm_m_s2=4.5), [4.5, 0.0, 0.0])


def _fly_hold_and_catch_up(comp: DragCompensation) -> list[float]:
    """Follow at 1.2 m/s, brake and hold 8 s (nothing learnt), catch up at 3 m/s, then 1.2 m/s again
    (the MAVSDK Hold-and-resume walk); returns the coefficient once a second through the last leg."""
    veh = SimulatedVehicle(seed=0, airframe=AirframeParams(linear_drag_n_per_m_s=1.0))
    veh.reset(np.array([0.0, 0.0, -5.0]), in_air=True)
    smoother = SetpointSmoother(MotionLimits(max_speed_xy_m_s=5.0), PERIOD_S)
    smoother.reset(0.0, np.array([0.0, 0.0, -5.0]), np.zeros(3), np.zeros(3), 0.0)
    legs = [(20.0, 1.2, True), (8.0, 0.0, False), (8.0, 3.0, True), (25.0, 1.2, True)]  # (s, speed, learning)
    seen, t = [], 0.0
    for duration, speed, learning in legs:
        for _ in range(int(duration / PERIOD_S)):
            p, v, _a = smoother.state
            smoother.set_target(p[:3] + np.array([speed * 0.5, 0, 0]), np.array([speed, 0, 0]), np.zeros(3), 0.0, 0.0)
            comp.learn(PERIOD_S, veh.state.velocity_ned_m_s, v[:3], update=learning)
            sp = smoother.step()
            acc = comp.feed_forward(sp.acceleration_ned_m_s2, sp.velocity_ned_m_s, max_norm_m_s2=4.5)
            veh.set_setpoint(TrajectorySetpoint(position_ned_m=sp.position_ned_m, velocity_ned_m_s=sp.velocity_ned_m_s,
                                                acceleration_ned_m_s2=acc, yaw_rad=0.0))
            veh.step(PERIOD_S)
            t += PERIOD_S
            if speed == 1.2 and t > 36.0 and abs(t % 1.0) < PERIOD_S / 2:
                seen.append(comp.coefficient_1_s)
    return seen


@pytest.mark.parametrize("start", [0.2, 0.5, 1.8])
def test_a_hold_and_a_catch_up_do_not_unlearn_the_drag(start):
    """The learner's own changes of c move the vehicle too; a law that did not know it read the lag
    of a lowered c as too much drag after a catch-up and ran c down to 0.03 (SIH's 1.0 true)."""
    seen = _fly_hold_and_catch_up(DragCompensation(DragCompensationConfig(initial_1_s=start)))
    print(f"from {start}: c through the last leg {min(seen):.2f}-{max(seen):.2f}, end {seen[-1]:.2f}")
    assert all(0.8 < c < 1.2 for c in seen[5:])
