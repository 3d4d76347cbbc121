"""The model of PX4 Follow-Me: its estimator's gains and throttle, its course deadzone, and
that on the bench walk it reproduces the behind-angle figures PX4 gave on real PX4 SITL."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.follower import FollowerConfig
from controllers.px4_follow_me import Px4FollowMeConfig, Px4FollowMeModel
from sitl.evaluation import (
    PX4_FOLLOW_ME_1HZ,
    PX4_FOLLOW_ME_10HZ,
    FixStream,
    follow_metrics,
    run_closed_loop,
)
from sitl.walker import px4_followme_walk


def test_the_estimator_gains_follow_the_responsiveness():
    model = Px4FollowMeModel(Px4FollowMeConfig(responsiveness=0.1))
    beta = 0.1 ** (1 / 3)
    est = model.estimator
    assert est.g_p == pytest.approx(0.9)
    assert est.h_p == pytest.approx(1.5 * (1 - beta) ** 2 * (1 + beta))
    assert est.k_p == pytest.approx(0.5 * (1 - beta) ** 3)


def test_positions_are_fused_at_most_every_half_second():
    model = Px4FollowMeModel()
    model.observe_target(0.0, np.zeros(3))  # the first message starts the estimate at the origin
    model.observe_target(0.2, np.array([2.0, 0.0, 0.0]))  # 0.2 s later: throttled
    assert abs(model.estimator.pos[0]) < 1e-9
    model.observe_target(0.6, np.array([2.0, 0.0, 0.0]))  # 0.6 s after the last fusion: fused with G = 0.9
    assert model.estimator.pos[0] == pytest.approx(1.8, abs=1e-6)


def test_no_target_means_hold_and_a_bad_fix_is_ignored():
    model = Px4FollowMeModel()
    assert model.step(0.0, np.array([0.0, 0.0, -5.0])) is None
    model.observe_target(0.02, np.array([math.nan, 0.0, 0.0]))
    assert model.step(0.04, np.array([0.0, 0.0, -5.0])) is None
    model.observe_target(0.06, np.array([10.0, 0.0, 0.0]))
    sp = model.step(0.08, np.array([0.0, 0.0, -5.0]))
    assert sp is not None and np.all(np.isfinite(sp.position_ned_m))


_FIVE_BY_FIVE = FollowerConfig(target_distance_m=5.0, target_height_m=5.0)


@pytest.mark.parametrize("rate_hz, table", [(10.0, PX4_FOLLOW_ME_10HZ), (1.0, PX4_FOLLOW_ME_1HZ)])
def test_on_the_bench_walk_the_model_reproduces_px4_s_behind_angle(rate_hz, table):
    legs = px4_followme_walk()
    log = run_closed_loop("px4", legs, seed=0, config=_FIVE_BY_FIVE, fixes=FixStream(rate_hz=rate_hz))
    m = follow_metrics(log, legs, config=_FIVE_BY_FIVE)
    # within a few degrees of what PX4 did on real PX4 SITL (19 / 98 at 10 Hz, 19 / 104 at 1 Hz)
    assert abs(m["behind_angle_rms_deg"] - table["behind_angle_rms_deg"]) < 4.0
    assert abs(m["behind_angle_max_deg"] - table["behind_angle_max_deg"]) < 20.0
    assert abs(m["distance_max_m"] - table["distance_max_m"]) < 0.8


def test_a_u_turn_below_one_metre_per_second_freezes_the_model_s_course():
    legs = px4_followme_walk(u_turn_speed_m_s=0.6)
    log = run_closed_loop("px4", legs, seed=0, config=_FIVE_BY_FIVE, fixes=FixStream(rate_hz=10.0))
    m = follow_metrics(log, legs, config=_FIVE_BY_FIVE)
    assert m["behind_angle_max_deg"] > 160.0  # the orbit waits until the walker is back above 1 m/s
