"""The simulated VIP (sitl/walker.py): turns, stops, speed changes, U-turns, seeded."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.walker import Stop, Turn, Walk, Walker, px4_followme_walk, random_walk


def _run(walker: Walker, dt: float = 0.02, limit_s: float = 400.0):
    states = []
    while not walker.state.finished and walker.state.time_s < limit_s:
        states.append(walker.step(dt))
    return states


def test_scripted_walk_turns_stops_and_reverses():
    states = _run(Walker(px4_followme_walk(), seed=0))
    assert states[-1].finished
    kinds = [s.leg_kind for s in states]
    headings = np.degrees([s.heading_rad for s in states])
    speeds = np.array([np.linalg.norm(s.velocity_ned_m_s[:2]) for s in states])
    # after the 90 deg right turn the VIP walks east
    i_walk2 = kinds.index("walk", kinds.index("turn"))
    assert headings[i_walk2 + 50] == pytest.approx(90.0, abs=1e-6)
    # standing still during the stop
    stop_idx = [i for i, k in enumerate(kinds) if k == "stop"]
    assert speeds[stop_idx[len(stop_idx) // 2]] < 0.15
    # the U-turn reverses the heading
    last = states[-1]
    assert abs(math.remainder(math.radians(headings[i_walk2 + 50]) + math.pi - last.heading_rad, 2 * math.pi)) < 1e-6
    assert 1.1 < speeds.max() < 1.6  # walking pace with sway
    assert 60.0 < last.time_s < 150.0


def test_speed_changes_are_gradual():
    states = _run(Walker([Walk(10, 0.8), Walk(10, 1.5), Stop(1.0)], seed=1, sway_m=0.0))
    speeds = np.array([np.linalg.norm(s.velocity_ned_m_s[:2]) for s in states])
    accel = np.abs(np.diff(speeds)) / 0.02
    assert accel.max() <= 0.8 + 1e-6
    assert speeds.max() == pytest.approx(1.5, abs=1e-3)


def test_the_same_seed_gives_the_same_walk_and_another_differs():
    a = _run(Walker(random_walk(5), seed=5))
    b = _run(Walker(random_walk(5), seed=5))
    c = _run(Walker(random_walk(6), seed=6))
    assert np.allclose(a[-1].position_ned_m, b[-1].position_ned_m)
    assert not np.allclose(a[-1].position_ned_m, c[-1].position_ned_m)


@pytest.mark.parametrize("legs", [[], [Walk(5, float("nan"))], [Walk(5, 0.0)], [Turn(90, -5)], [Stop(-1)]])
def test_bad_scripts_are_refused(legs):
    with pytest.raises(ValueError):
        Walker(legs)


def test_bad_time_steps_are_refused():
    w = Walker([Walk(1.0)])
    with pytest.raises(ValueError):
        w.step(float("nan"))
