"""The follow loop: VIP fixes in, 50 Hz jerk-limited setpoints out.

Why this shape: the MPC (``controllers.mpc``) plans at 10 Hz, PX4 wants
setpoints at 50 Hz, and tests must run a 100 s walk in simulated time.  So
:meth:`Follower.step` takes the time and the vehicle state, runs the MPC when
it is due, and always returns one setpoint from the Ruckig stream
(``controllers.smoothing``).  Nothing sleeps or reads a clock.

The MPC plans from the *stream's* state (the reference PX4 is tracking), not
from the measured state: the plan stays continuous, sensor noise never enters
the setpoints, and PX4's own position loop closes the feedback.  PX4 tracks a
moving reference with a lag (air drag against a slow velocity integrator:
2 m/s commanded gives ~1.75 m/s), so each setpoint's acceleration carries the
drag at its velocity, with the drag coefficient learnt from the gap between
the vehicle and the stream (``controllers.drag_compensation``).  If the
vehicle falls more than ``reanchor_distance_m`` behind its reference (wind,
a saturated motor) the stream is re-started from the measured state and an
event is reported.

States:

``approach``  flying to the follow point (from take-off or after re-acquiring),
              round the VIP at the target distance where the drone starts in
              front or beside (``approach_orbit_speed_m_s``), not through it;
              becomes ``follow`` when within ``approach_done_m`` of it, once
              the VIP's heading is known (so "behind" is).
``follow``    tracking the point of the band behind the VIP.
``vip_lost``  no fix for ``vip_lost_after_s``: brake, hold the position and
              climb ``lost_climb_m`` (a higher camera sees a wider area), report;
              a new fix returns to ``approach``.
``stop``      brake and hold; only :meth:`Follower.resume` leaves it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from controllers.drag_compensation import DragCompensation, DragCompensationConfig
from controllers.geometry import Band, BandConfig, VipModel, derive_band
from controllers.mpc import (
    KeepOutCircle,
    MpcConfig,
    MpcFollower,
    MpcProblemInput,
    MpcResult,
)
from controllers.smoothing import (
    MotionLimits,
    SetpointSmoother,
    SmoothedSetpoint,
    follower_limits,
)
from controllers.vip_estimator import VipEstimate, VipEstimator, VipEstimatorConfig
from perception.camera import CameraModel

__all__ = ["APPROACH", "FOLLOW", "STOP", "VIP_LOST", "Follower", "FollowerConfig", "FollowerEvent", "SparseFixTuning", "VehicleKinematics"]

log = logging.getLogger(__name__)

APPROACH, FOLLOW, VIP_LOST, STOP = "approach", "follow", "vip_lost", "stop"

#: A VIP not yet seen walking whose estimated speed is below this has no direction to be
#: followed from (clean fixes show a walker's start within ~0.2 s at 10 Hz, one fix at 1 Hz).
_NO_DIRECTION_BELOW_M_S = 0.1


@dataclass(frozen=True)
class SparseFixTuning:
    """How the loop flies on clean fixes a second apart (``VipEstimator.clean_sparse_fixes``):
    FOLLOW_TARGET at 1 Hz, as MAVSDK's follow_me and QGroundControl send it from a phone.

    Why: such fixes tell a turn up to a second late, so once the drone knows it must swing
    round faster than on a tracker's 10 Hz fixes.  With the estimator's lead
    (``VipEstimatorConfig.sparse_turn_lead_s``) the PX4 walk at 1 Hz beats more of PX4's
    figures, at the price of jerk ("Tuning history" in docs/controllers.md).
    """

    mpc_step_s: float = 0.2  # twice the 10 Hz plan's step: the horizon's 20 steps see 4 s ahead, the swing round the VIP through
    # 1/m^2, three times the 10 Hz MPC's: closes the bearing a late heading left open (with 1, such an
    # error took ~4 s to decay after the 90 deg turn)
    weight_position_xy: float = 3.0
    weight_jerk: float = 1.5  # s^6/m^2, 1.5 times the 10 Hz MPC's: keeps that firmer swing smooth; jerk is what the tuning costs
    # m/s along the circle: the reference orbits round the VIP from the drone's bearing at most this
    # fast instead of cutting inside (FollowerConfig.orbit_speed_m_s); faster gets behind sooner,
    # slower asks the plan for less centripetal acceleration (v^2 / d)
    orbit_speed_m_s: float = 3.5

    def __post_init__(self) -> None:
        for name in ("mpc_step_s", "weight_position_xy", "weight_jerk"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SparseFixTuning.{name} must be positive and finite, got {value!r}")


@dataclass(frozen=True)
class FollowerConfig:
    """Rates, target and behaviour of the loop (units in the names)."""

    mpc_rate_hz: float = 10.0  # replans per second: the ~4 ms solve leaves most of each 100 ms free; a walker moves ~13 cm in one
    setpoint_rate_hz: float = 50.0  # Ruckig setpoints per second: one for each send of flightstack's 50 Hz stream (PX4 needs > 2 Hz)
    # metres behind the VIP; None: the band's largest-margin point (6.9 m for the default camera);
    # a distance outside the band is moved into it (0.3 m inside) and reported
    target_distance_m: float | None = None
    target_height_m: float | None = None  # metres above the VIP's ground; None: the band's largest-margin point (5.3 m); moved into it likewise
    follow_angle_deg: float = 180.0  # where around the VIP, PX4 FLW_TGT_FA convention: 180 = behind
    # no fix this long: vip_lost (brake, hold, climb); longer than a dropped 1 Hz fix or two, short
    # enough that the plan never flies far on a prediction of where the walker went
    vip_lost_after_s: float = 3.0
    lost_climb_m: float = 2.0  # climbed while the VIP is lost: a higher camera sees a wider area (never above BandConfig.max_height_m)
    # approach becomes follow this near the follow point (once the VIP's heading is known); the
    # approach's orbit ends there, so a tighter radius keeps it on longer
    approach_done_m: float = 1.0
    # vehicle this far from its reference: the stream restarts from the measured state; about twice the
    # lag seen without the drag feed-forward (1.4 m at 2 m/s), so only wind or a saturated motor trips it
    reanchor_distance_m: float = 3.0
    # the stream's horizontal speed norm (MPC_XY_VEL_MAX capped at this; the MPC plans within 0.9 / sqrt(2)
    # of it; `follow` reports it as FLW_TGT_MAX_VEL): flightstack's Geofence refuses more than 5 m/s
    max_speed_xy_m_s: float = 5.0
    max_jerk_xy_m_s3: float = 2.5  # norm the plan stays within; below PX4 Follow-Me's measured 2.8 m/s^3 peak
    # the acceleration sent, drag feed-forward included, stays within this (flightstack's Geofence
    # refuses more than 5 m/s^2; a 5 m/s catch-up with SIH's drag asked for 5.0 and ended the session)
    max_setpoint_accel_m_s2: float = 4.5
    # the stream's yaw acceleration: PX4 applies no limit in OFFBOARD, and MPC_YAWRAUTO_ACC (20 deg/s^2,
    # auto modes) turns the camera too slowly through an orbit; 90 keeps the camera nearer the VIP
    # through the faster swings on 1 Hz fixes (SparseFixTuning)
    max_yaw_accel_deg_s2: float = 90.0
    camera: CameraModel = field(default_factory=CameraModel)  # the shared pinhole model (mount pitch, FoV, offset) the band is derived from
    vip: VipModel = field(default_factory=VipModel)  # the guided person (height, pace, width): the band's rows and the follow point read it
    band: BandConfig = field(default_factory=BandConfig)  # the band's safety bounds and image margins
    estimator: VipEstimatorConfig = field(default_factory=VipEstimatorConfig)  # how fixes become the VIP's position, velocity and heading
    drag: DragCompensationConfig = field(default_factory=DragCompensationConfig)  # acceleration feed-forward for air drag
    horizon_steps: int = 20  # MPC steps, each one MPC period: a 2 s plan that sees a stop or turn through; ~4 ms median (40 steps: ~10 ms)
    # Where the estimator tells turns from sway (clean fixes at 2 Hz or more), the MPC's reference
    # orbits round the VIP from the drone's bearing at most this fast (m/s along the circle; see
    # controllers.mpc._orbit_headings; None: straight behind).  Why: placed straight behind a VIP
    # who turns, the reference jumps round the circle faster than the drone can follow and the plan
    # cut inside; PX4 Follow-Me rate-limits its orbit the same way (5 m/s).  Faster gets behind
    # sooner but asks more centripetal acceleration (v^2 / d) than the plan has.  Noisy fixes keep
    # the plain reference; clean sparse ones orbit at SparseFixTuning.orbit_speed_m_s.
    orbit_speed_m_s: float | None = 4.0
    sparse_fix_tuning: SparseFixTuning | None = field(default_factory=SparseFixTuning)  # a second, firmer QP for clean 1 Hz fixes; None: fly them as 10 Hz ones
    # While approaching, the reference starts at the drone's own bearing round the VIP (at the
    # target distance) and swings towards behind at most this fast (m/s along the circle), whatever
    # the fixes (their own orbit speed, above, where they have one).  Why: a drone that starts in
    # front of the VIP otherwise flies straight at the follow point, through the VIP, and a walker
    # coming towards it meets it half-way (PX4 Follow-Me's listed failure: it passes within ~1 m).
    # Faster orbits (3, 4 m/s) came a little closer everywhere and got behind no sooner.
    approach_orbit_speed_m_s: float = 2.0
    predict_speed_changes: bool = True  # carry the VIP's slowing / speeding up on for MpcConfig.max_predicted_speed_change_s
    # Distance kept in reserve against a stop not yet seen: this share of (VIP speed x the time a
    # stop goes unseen, Follower.stop_detection_delay_s: one fix interval, longer in noisy fixes),
    # at most 1 m; meanwhile the drone closes in at walking speed.  Clean 10 Hz fixes: 8 cm; a
    # standing VIP gets none.  A larger share buys minimum distance with distance RMS and time back.
    fix_gap_reserve_share: float = 0.3
    # ... and where even the unseen closing (VIP speed x that time) would bring the drone nearer
    # than this (or than half the target distance, if less), the reserve takes all the rest.
    # Why: fixes that tell a stop seconds late (1 Hz with 1 m of noise: ~3 s, 3.9 m at 1.3 m/s)
    # otherwise ran the drone to within 1.4 m of a VIP who had stopped; fixes whose stops show
    # within 1.4 s (the PX4 walk's) never reach it.  Higher keeps further off a stop, but the drone
    # trails further while walking (the reserve follows the noisy speed estimate).
    unseen_stop_floor_m: float = 2.5
    # PX4's attitude loop follows a yaw setpoint with gain MC_YAW_P (1/s; 2.8 is PX4's default), so a
    # yaw moving at rate r is tracked r / MC_YAW_P behind; MAVSDK's offboard setpoints carry no yaw
    # rate, so yaw_setpoint_without_rate() sends the yaw that far ahead instead (``follow`` reads MC_YAW_P).
    autopilot_yaw_gain_1_s: float = 2.8

    def __post_init__(self) -> None:
        if not (0 < self.mpc_rate_hz <= self.setpoint_rate_hz):
            raise ValueError("need 0 < mpc_rate_hz <= setpoint_rate_hz")
        for name in ("target_distance_m", "target_height_m"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
        if not (math.isfinite(self.max_setpoint_accel_m_s2) and self.max_setpoint_accel_m_s2 > 0):
            raise ValueError(f"max_setpoint_accel_m_s2 must be positive and finite, got {self.max_setpoint_accel_m_s2!r}")
        if not (math.isfinite(self.autopilot_yaw_gain_1_s) and self.autopilot_yaw_gain_1_s > 0):
            raise ValueError(f"autopilot_yaw_gain_1_s must be positive and finite, got {self.autopilot_yaw_gain_1_s!r}")
        if not (math.isfinite(self.unseen_stop_floor_m) and self.unseen_stop_floor_m >= 0):
            raise ValueError(f"unseen_stop_floor_m must be finite and >= 0, got {self.unseen_stop_floor_m!r}")
        for name in ("orbit_speed_m_s", "approach_orbit_speed_m_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite (or None), got {v!r}")


@dataclass(frozen=True)
class VehicleKinematics:
    """The part of the vehicle's state the follower reads (NED, from telemetry)."""

    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    yaw_rad: float

    @classmethod
    def of(cls, state) -> VehicleKinematics:
        """From any object with time_s, position_ned_m, velocity_ned_m_s, yaw_rad (e.g. sitl TruthState)."""
        return cls(float(state.time_s), np.asarray(state.position_ned_m, float), np.asarray(state.velocity_ned_m_s, float),
                   float(state.yaw_rad))


@dataclass(frozen=True)
class FollowerEvent:
    time_s: float
    kind: str  # state_change, vip_lost, vip_reacquired, mpc_fallback, reanchored, target_adjusted, bad_fix
    message: str


class Follower:
    """MPC at ``mpc_rate_hz``, Ruckig setpoints at ``setpoint_rate_hz``, simulated time."""

    def __init__(self, config: FollowerConfig | None = None, autopilot_limits: MotionLimits | None = None) -> None:
        self.config = cfg = config or FollowerConfig()
        autopilot = autopilot_limits or MotionLimits()
        # The stream (Ruckig) is bounded by the autopilot's limits as norms (limit/sqrt(2) per
        # axis, see SetpointSmoother).  The follower's own, calmer jerk cap is a norm the MPC
        # plans within, inside the stream's per-axis limits, so that Ruckig only has to follow the plan.
        lim = follower_limits(autopilot, cfg.max_speed_xy_m_s, autopilot.max_jerk_xy_m_s3)
        lim = replace(lim, max_yaw_accel_rad_s2=math.radians(cfg.max_yaw_accel_deg_s2))
        self.limits = lim
        # per-axis share of the norm the plan may use on any axis: the stream's per-axis limits are limit/sqrt(2)
        split = 1.0 / math.sqrt(2.0)
        self.mpc = MpcFollower(MpcConfig(
            horizon_steps=cfg.horizon_steps, step_s=1.0 / cfg.mpc_rate_hz,
            max_speed_xy_m_s=0.9 * split * lim.max_speed_xy_m_s, max_speed_up_m_s=0.9 * lim.max_speed_up_m_s,
            max_speed_down_m_s=0.9 * lim.max_speed_down_m_s, max_accel_xy_m_s2=0.9 * split * lim.max_accel_xy_m_s2,
            max_accel_z_m_s2=0.85 * min(lim.max_accel_up_m_s2, lim.max_accel_down_m_s2),
            max_jerk_xy_m_s3=min(cfg.max_jerk_xy_m_s3, 0.9 * split * lim.max_jerk_xy_m_s3), max_jerk_z_m_s3=0.9 * lim.max_jerk_z_m_s3,
            max_yaw_rate_rad_s=0.9 * lim.max_yaw_rate_rad_s, max_yaw_accel_rad_s2=0.95 * lim.max_yaw_accel_rad_s2,
            weight_slack_l1=50.0, weight_slack_l2=50.0, osqp_eps=1e-3,
        ))
        sparse = cfg.sparse_fix_tuning
        self.sparse_fix_mpc = None if sparse is None else MpcFollower(replace(
            self.mpc.config, step_s=sparse.mpc_step_s, weight_position_xy=sparse.weight_position_xy, weight_jerk=sparse.weight_jerk))
        self._mpc_in_use = self.mpc
        self.smoother = SetpointSmoother(lim, 1.0 / cfg.setpoint_rate_hz)
        self.smoother.yaw_gain_1_s = 0.0  # the MPC closes the yaw loop
        self.estimator = VipEstimator(cfg.estimator)
        self.nominal_band = derive_band(cfg.camera, cfg.vip, cfg.band)
        self.target_distance_m, self.target_height_above_head_m = self._choose_target()
        self.state = APPROACH
        self.events: list[FollowerEvent] = []
        self.obstacles: list[KeepOutCircle] = []
        self.last_plan: MpcResult | None = None
        self._plan_steps = 0
        self.last_setpoint: SmoothedSetpoint | None = None
        self.last_band: Band = self.nominal_band
        self._next_mpc_s = -math.inf
        self._hold_target: np.ndarray | None = None
        self._hold_yaw = 0.0
        self.mpc_statuses: dict[str, int] = {}
        self._started = False
        self.drag = DragCompensation(cfg.drag)

    # --- configuration ----------------------------------------------------------------
    def _choose_target(self) -> tuple[float, float]:
        cfg, band = self.config, self.nominal_band
        best = band.largest_margin_point()
        if best is None:
            raise ValueError("the (d, h') band is empty for this camera and VIP: no position sees the VIP and the way ahead")
        if cfg.target_distance_m is None and cfg.target_height_m is None:
            return best.distance_m, best.height_above_head_m
        d = cfg.target_distance_m if cfg.target_distance_m is not None else best.distance_m
        hp = (cfg.target_height_m - cfg.vip.height_m) if cfg.target_height_m is not None else best.height_above_head_m
        d_in, hp_in = band.nearest_point(d, hp, margin_m=0.3)
        if abs(d_in - d) > 1e-6 or abs(hp_in - hp) > 1e-6:
            self._pending_target_note = (
                f"requested distance {d:.2f} m / height {hp + cfg.vip.height_m:.2f} m is outside the camera band "
                f"({', '.join(band.violated(d, hp)) or 'margin'}); using {d_in:.2f} m / {hp_in + cfg.vip.height_m:.2f} m")
        return d_in, hp_in

    def _event(self, t: float, kind: str, message: str) -> None:
        self.events.append(FollowerEvent(t, kind, message))
        log.info("follower %s at %.2f s: %s", kind, t, message)

    def _set_state(self, t: float, new: str, why: str) -> None:
        if new != self.state:
            self._event(t, "state_change", f"{self.state} -> {new}: {why}")
            self.state = new

    # --- inputs -------------------------------------------------------------------------
    def observe_vip(self, t_s: float, position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray | None = None,
                    position_std_m: float | None = None, heading_rad: float | None = None) -> bool:
        """Feed one VIP fix (tracker, FOLLOW_TARGET); False if rejected (reported)."""
        was_lost = self.state == VIP_LOST
        ok = self.estimator.add_fix(t_s, position_ned_m, velocity_ned_m_s, position_std_m, heading_rad=heading_rad)
        if not ok:
            self._event(t_s, "bad_fix", "VIP fix rejected (non-finite or implausible jump)")
        elif was_lost:
            self._event(t_s, "vip_reacquired", "VIP fix received again")
            self._set_state(t_s, APPROACH, "VIP re-acquired")
            self._reset_mpc()
            self._next_mpc_s = -math.inf  # plan from the hold at once (the last plan is stale)
        return ok

    def set_obstacles(self, circles: list[KeepOutCircle]) -> None:
        self.obstacles = list(circles)

    def stop(self, t_s: float) -> None:
        """Brake and hold (Ctrl-C, user request)."""
        if self.state != STOP:
            self._set_state(t_s, STOP, "stop requested")
            self._begin_hold(climb_m=0.0)

    def resume(self, t_s: float) -> None:
        if self.state == STOP:
            self._set_state(t_s, APPROACH, "resumed")
            self._reset_mpc()
            self._next_mpc_s = -math.inf

    # --- the loop -----------------------------------------------------------------------
    def start(self, vehicle: VehicleKinematics) -> None:
        """Begin the setpoint stream at the vehicle's current state."""
        self.smoother.reset(vehicle.time_s, vehicle.position_ned_m, vehicle.velocity_ned_m_s, np.zeros(3), vehicle.yaw_rad)
        self._started = True
        if getattr(self, "_pending_target_note", None):
            self._event(vehicle.time_s, "target_adjusted", self._pending_target_note)
        self._event(vehicle.time_s, "state_change", f"started in {self.state}")

    def _begin_hold(self, climb_m: float) -> None:
        p, v, _a = self.smoother.state
        # where a jerk-limited brake ends, roughly: p + v * t_stop / 2
        t_stop = np.abs(v[:3]) / max(1e-3, self.limits.max_accel_xy_m_s2 / math.sqrt(2)) + 0.5
        hold = p[:3] + 0.5 * v[:3] * t_stop
        est = self.estimator.estimate(self.smoother.time_s)
        ground_down = float(est.position_ned_m[2]) if est is not None else 0.0  # the VIP walks on the ground
        ceiling_down = ground_down - self.config.band.max_height_m  # never above the band's max height
        hold[2] = max(hold[2] - climb_m, ceiling_down)
        self._hold_target = hold
        self._hold_yaw = float(p[3])

    def step(self, t_s: float, vehicle: VehicleKinematics) -> SmoothedSetpoint:
        """One setpoint period: returns the setpoint for time ``t_s + period`` (always finite)."""
        if not self._started:
            self.start(vehicle)
        cfg = self.config
        self._check_reanchor(t_s, vehicle)
        est = self.estimator.estimate(t_s)
        if self.state in (APPROACH, FOLLOW) and (est is None or est.age_s > cfg.vip_lost_after_s):
            self._set_state(t_s, VIP_LOST, "no VIP fix" if est is None else f"no VIP fix for {est.age_s:.1f} s")
            self._event(t_s, "vip_lost", "holding position and climbing to widen the view")
            self._begin_hold(climb_m=cfg.lost_climb_m)
        if self.state in (VIP_LOST, STOP):
            if self._hold_target is None:
                self._begin_hold(0.0)
            assert self._hold_target is not None  # _begin_hold sets it
            self.smoother.set_target(self._hold_target, np.zeros(3), np.zeros(3), self._hold_yaw, 0.0)
        else:
            if t_s >= self._next_mpc_s - 1e-9:
                self._next_mpc_s = t_s + 1.0 / cfg.mpc_rate_hz
                self.estimator.advance_heading(t_s)
                est = self.estimator.estimate(t_s)
                # APPROACH or FOLLOW here: without an estimate the VIP was declared lost above
                assert est is not None
                self._run_mpc(t_s, est)
            self._aim_at_plan(t_s)
        # the learner compares the vehicle's velocity with the stream's (the position estimate
        # wanders by tenths of a metre over seconds, as slowly as a drag error shows; the velocity
        # does not), the stream's taken back to the telemetry's time (tens of ms old); holding,
        # its model of PX4's cascade runs on but nothing is learnt
        _p, v, a = self.smoother.state
        age_s = min(max(t_s - vehicle.time_s, 0.0), 0.2) if math.isfinite(vehicle.time_s) else 0.0
        self.drag.learn(self.smoother.period_s, vehicle.velocity_ned_m_s, v[:3] - a[:3] * age_s,
                        update=self.state not in (VIP_LOST, STOP))
        sp = self.smoother.step()
        # the plan's acceleration plus the drag PX4 would otherwise leave to its slow integrator
        sp = replace(sp, acceleration_ned_m_s2=self.drag.feed_forward(sp.acceleration_ned_m_s2, sp.velocity_ned_m_s,
                                                                      cfg.max_setpoint_accel_m_s2))
        self.last_setpoint = sp
        return sp

    def _check_reanchor(self, t_s: float, vehicle: VehicleKinematics) -> None:
        p, _v, _a = self.smoother.state
        if not np.all(np.isfinite(vehicle.position_ned_m)):
            return
        gap = float(np.linalg.norm(vehicle.position_ned_m - p[:3]))
        if gap > self.config.reanchor_distance_m and np.all(np.isfinite(vehicle.velocity_ned_m_s)):
            self.smoother.reset(t_s, vehicle.position_ned_m, vehicle.velocity_ned_m_s, np.zeros(3),
                                vehicle.yaw_rad if math.isfinite(vehicle.yaw_rad) else float(p[3]))
            self._reset_mpc()
            self.drag.reset_model()
            self._event(t_s, "reanchored", f"vehicle {gap:.1f} m from its reference: stream restarted from the measured state")

    def _reset_mpc(self) -> None:
        self.mpc.reset()
        if self.sparse_fix_mpc is not None:
            self.sparse_fix_mpc.reset()

    def _flies_sparse_fixes(self) -> bool:
        return self.sparse_fix_mpc is not None and self.estimator.clean_sparse_fixes

    def _mpc_for_fixes(self) -> MpcFollower:
        """The MPC for the fixes coming in (SparseFixTuning); a switch starts the other one cold,
        as its warm start belongs to a plan of seconds ago."""
        mpc = self.mpc
        if self._flies_sparse_fixes():
            assert self.sparse_fix_mpc is not None  # _flies_sparse_fixes checks it
            mpc = self.sparse_fix_mpc
        if mpc is not self._mpc_in_use:
            mpc.reset()
            self._mpc_in_use = mpc
        return mpc

    def _orbit_speed_m_s(self) -> float | None:
        """How fast the MPC's reference may swing round the VIP (None: straight behind it)."""
        if self.estimator.detects_turns:
            speed = self.config.orbit_speed_m_s
        elif self._flies_sparse_fixes():
            tuning = self.config.sparse_fix_tuning
            assert tuning is not None  # sparse_fix_mpc, which _flies_sparse_fixes needs, exists only with one
            speed = tuning.orbit_speed_m_s
        else:
            speed = None
        if speed is None and self.state == APPROACH:
            return self.config.approach_orbit_speed_m_s
        return speed

    def _run_mpc(self, t_s: float, est: VipEstimate) -> None:
        cfg = self.config
        p, v, a = self.smoother.state
        band = derive_band(cfg.camera, cfg.vip, cfg.band, walking_speed_m_s=min(3.0, est.speed_m_s))
        self.last_band = band
        inp = MpcProblemInput(
            time_s=t_s, position_ned_m=p[:3], velocity_ned_m_s=v[:3], acceleration_ned_m_s2=a[:3],
            yaw_rad=float(p[3]), yaw_rate_rad_s=float(v[3]),
            vip_position_ned_m=est.position_ned_m, vip_velocity_ned_m_s=est.velocity_ned_m_s,
            vip_heading_rad=self._reference_heading(est), vip_height_m=cfg.vip.height_m,
            target_distance_m=self._planned_distance_m(est), target_height_above_head_m=self.target_height_above_head_m,
            band=band, obstacles=self.obstacles,
            vip_turn_rate_rad_s=est.turn_rate_rad_s,
            vip_speed_change_m_s2=est.speed_change_m_s2 if cfg.predict_speed_changes else 0.0,
            max_orbit_speed_m_s=self._orbit_speed_m_s(),
        )
        plan = self._mpc_for_fixes().solve(inp)
        self.last_plan = plan
        self._plan_steps = 0
        self.mpc_statuses[plan.status] = self.mpc_statuses.get(plan.status, 0) + 1
        if plan.is_fallback:
            self._event(t_s, "mpc_fallback", f"{plan.status}: {plan.message}")
        if self.state == APPROACH and self.estimator.heading_known:
            # (with an unknown heading "behind" is the noisy velocity's direction: at 1 m of fix
            # noise the approach was over after 0.7 s, 5 m in front of a walker coming on)
            ref = self.follow_point(est)
            if np.linalg.norm(p[:3] - ref) < cfg.approach_done_m:
                self._set_state(t_s, FOLLOW, "at the follow point")

    def _aim_at_plan(self, t_s: float) -> None:
        """Aim Ruckig at the plan's state one setpoint period ahead, every period.

        The plan starts at the stream's state and is jerk-feasible inside the stream's
        limits, so Ruckig reaches each sample exactly and the stream *is* the plan
        sampled at 50 Hz: its jerk is the plan's (piecewise constant, within the cap).
        Aiming further ahead lets Ruckig choose its own time-optimal profile to get
        there, which is bang-bang at the jerk limit (measured: stream jerk RMS 3.3
        m/s^3 at a 4 m/s^3 limit).  Ruckig stays the guard: a target it cannot reach
        (after a re-anchor, a fallback plan) is approached within the limits.
        Yaw: the plan starts at the stream's yaw, so its rate is the command (no extra
        feedback: a P term on "plan yaw - stream yaw" would feed the rate back on itself).
        """
        plan = self.last_plan
        if plan is None:
            return
        # The plan is sampled on the stream's clock (one period per step since it was made),
        # not the caller's: a real loop's timing jitter of a few milliseconds would otherwise
        # ask Ruckig for a sample displaced by v * jitter in one period (infeasible, measured:
        # +-4 ms of jitter made the stream diverge).
        self._plan_steps += 1
        pt, vt, at, yt, yrt = plan.state_at(plan.time_s + self._plan_steps * self.smoother.period_s)
        self.smoother.set_target(pt, vt, at, yt, yrt, arrive_in_s=self.smoother.period_s)

    def yaw_setpoint_without_rate(self, setpoint: SmoothedSetpoint) -> float:
        """The yaw to send over a link that carries no yaw rate (MAVSDK's offboard setpoints).

        The autopilot's yaw loop (gain MC_YAW_P) trails a yaw that moves at rate r by
        r / gain; the stream's yaw is sent that far ahead, so the camera turns with the plan
        (see "Tuning history" in docs/controllers.md)."""
        return float(setpoint.yaw_rad + setpoint.yaw_rate_rad_s / self.config.autopilot_yaw_gain_1_s)

    def stop_detection_delay_s(self, speed_m_s: float) -> float:
        """How long a stop from ``speed_m_s`` goes unseen: one fix interval, or longer in noise.

        A least-squares slope over T seconds of fixes every dt with noise sigma has a std of
        sigma sqrt(12 dt / T^3); the speed is told from zero at 2 std after
        T = (48 dt sigma^2 / speed^2)^(1/3): 0.2 s at 10 Hz with 5 cm of noise (so one 0.1 s
        interval is not the limit), 1.4 s with 1 m of noise at 1.3 m/s.
        """
        dt = self.estimator.fix_interval_s
        speed = max(speed_m_s, 0.3)
        if self.estimator.fixes_carry_velocity:
            # each fix measures the speed itself: n fixes average its noise down to 2 std < speed
            sigma_v = self.estimator.config.velocity_noise_m_s
            return dt * max(1.0, (2.0 * sigma_v / speed) ** 2)
        sigma = self.estimator.measured_noise_m
        return max(dt, (48.0 * dt * sigma**2 / speed**2) ** (1.0 / 3.0))

    def _planned_distance_m(self, est: VipEstimate) -> float:
        """The target distance plus the reserve for a stop not yet seen (FollowerConfig).

        Two parts: a share of what the drone closes in while the stop goes unseen (capped at
        1 m: the tuned trade against the distance figures), and, where that closing would
        still bring it nearer than ``unseen_stop_floor_m``, all the rest (fixes that tell a
        stop late: 1 Hz with 1 m of noise, ~3 s), up to the band's far bound."""
        cfg = self.config
        speed = est.speed_m_s
        closing = speed * self.stop_detection_delay_s(speed)
        floor = min(cfg.unseen_stop_floor_m, 0.5 * self.target_distance_m)
        share = min(cfg.fix_gap_reserve_share * closing, 1.0)
        rest = max(0.0, closing - (self.target_distance_m - floor))
        # not beyond the band's far safety bound (fixes sparse and noisy enough ask for any distance)
        rest = min(rest, max(0.0, cfg.band.d_max_safe_m - self.target_distance_m - share))
        return self.target_distance_m + share + rest

    def _reference_heading(self, est: VipEstimate) -> float:
        """The direction the follow point is placed against (behind = the VIP's heading).

        Until the VIP has been seen walking (``VipEstimator.heading_known``) it has no heading,
        and the estimate's is the raw velocity's direction: for a VIP standing from the start
        the direction of its last centimetres of estimated motion, which swung the follow point
        round it and the drone after it (5 m in front, clean fixes: 6.4 m flown in 25 s at
        10 Hz, 13.9 m at 1 Hz).  While that speed is below _NO_DIRECTION_BELOW_M_S the follow
        point is where the drone already is, at the target distance.  (Noisy fixes give a
        standing VIP a speed above it, and their drift is left as it was.)"""
        if (not self.estimator.heading_known and est.speed_m_s < _NO_DIRECTION_BELOW_M_S
                and self.smoother.initialised):
            rel = est.position_ned_m[:2] - self.smoother.state[0][:2]
            if float(np.hypot(*rel)) > 0.5:
                return math.atan2(rel[1], rel[0])
        return est.heading_rad + math.radians(self.config.follow_angle_deg - 180.0)

    def follow_point(self, est: VipEstimate) -> np.ndarray:
        """The target point behind the VIP along its smoothed heading (NED)."""
        psi = self._reference_heading(est)
        h = np.array([math.cos(psi), math.sin(psi)])
        xy = est.position_ned_m[:2] - self.target_distance_m * h
        z = est.position_ned_m[2] - self.config.vip.height_m - self.target_height_above_head_m
        return np.array([xy[0], xy[1], z])
