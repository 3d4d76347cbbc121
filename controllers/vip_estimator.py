"""VIP state from sparse, noisy position fixes: a constant-velocity Kalman filter
with a fix-noise estimate, plus a smoothed heading and turn rate.

Why: a follow target arrives at 1-10 Hz with anything from centimetres (a
tracker on a clean image, a simulator) to metres of noise (a phone's GPS in
FOLLOW_TARGET).  PX4 Follow-Me passes that noise almost straight into the
motion (jerk x6 with 1 m noise) and takes its heading from a velocity it does
not know well (PX4 #17473).  Here:

* the filter's process noise follows the walker: low while the fixes fit
  constant velocity (a calm estimate from noisy fixes: with 1 m of noise and a
  fixed, high process noise the speed estimate swung 0.3-2.6 m/s at 1.3 m/s),
  higher while the low-passed normalised innovations (NIS) say the fixes keep
  missing the prediction (a stop or turn seen through noisy fixes);
* the filter's measurement noise, unless the caller gives one, is *measured*:
  the distance of each fix from the chord of its neighbours (for a smooth walk
  that is noise, plus a little curvature); so clean fixes give a filter that
  sees a stop within a few tenths of a second and noisy ones a calm filter;
* the heading that defines "behind" follows the velocity's direction through
  a critically damped second-order filter (time constant
  ``heading_time_constant_s``, longer for noisier fixes) that removes the gait's sway (~0.9 Hz) and
  yields the turn rate as its own state, bounded by
  ``max_heading_rate_rad_s``; it moves only while the VIP actually walks, so
  a standing VIP does not spin the drone around;
* with clean fixes at 2 Hz or more (a tracker), a fast heading filter runs
  beside it, and the gap between the two, measured against its spread while
  walking straight (the sway), tells a turn: during a turn the fast filter's
  heading and rate are reported, outside turns no turn rate at all;
* a fix may carry the VIP's velocity (FOLLOW_TARGET with its velocity bit):
  then a stop shows in the next fix however noisy the position is;
* the rate at which the speed changes (a VIP slowing to a stop) is given to
  the MPC's prediction only where it can be told from noise (fixes at 2 Hz or
  more, with little noise or with a velocity).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from controllers.angles import wrap_pi

__all__ = ["VipEstimate", "VipEstimator", "VipEstimatorConfig"]


@dataclass(frozen=True)
class VipEstimatorConfig:
    """Noise model and heading behaviour."""

    # white-acceleration spectral density of a walker while manoeuvring (turns, stops, starts); the
    # filter moves between this and the quiet one with the low-passed innovation NIS
    accel_noise_m_s2: float = 1.5
    quiet_accel_noise_m_s2: float = 0.3  # while the fixes fit constant velocity (walking straight on at a steady pace): a calm estimate from noisy fixes
    manoeuvre_nis: float = 4.0  # innovation NIS per axis at which the full manoeuvring noise applies
    # low-pass of the NIS: about four 10 Hz fixes, so one stray fix does not count as a manoeuvre
    # (a 1 Hz fix nearly replaces it); longer would see a stop or turn later
    nis_time_constant_s: float = 0.4
    position_noise_m: float = 0.5  # the fix std assumed until the fixes have been measured (for fixes that come without one)
    velocity_noise_m_s: float = 0.5  # std of a fix's velocity when it carries one (FOLLOW_TARGET's vel)
    min_position_noise_m: float = 0.05  # floor of a fix's std, given or measured: clean fixes (a simulator's, a tracker's) are never taken as exact
    # cap on the measured fix noise: metres of it (a phone's GPS) are believed; more would let a few
    # wild chords (a jump, a re-acquisition) make the filter all but ignore the fixes
    max_position_noise_m: float = 5.0
    # EWMA weight of each new chord residual; the first ones are averaged with the prior
    # (position_noise_m) as one sample, so 1 Hz fixes are measured within ~10 s
    noise_estimate_gain: float = 0.1
    # below this speed the VIP counts as standing and the heading (and the fix-to-fix turn rate)
    # stays, so a standing VIP does not spin the drone round; a guided VIP walks at ~1.2 m/s
    min_walking_speed_m_s: float = 0.35
    walking_speed_sigmas: float = 1.5  # the speed must also exceed this many std of the velocity estimate
    # bound of the heading filters' rate (and of the fix-to-fix turn rate): above the 60 deg/s of a
    # walking U-turn, so a noisy velocity direction cannot swing "behind" faster than a walker turns
    max_heading_rate_rad_s: float = math.radians(90.0)
    # the "behind" heading's critically damped filter: a corner at ~0.5 Hz, below the gait's ~0.9 Hz
    # sway; it trails a turn by 2 x this x the rate, which the turn detector's fast filter covers
    heading_time_constant_s: float = 0.3
    # Fixes a second apart: a chord spans about a whole gait cycle, so the sway is averaged out
    # before the filter sees it and the filter's lag is all cost (0.15 s and 0.25 s did worse on
    # the 1 Hz PX4 walk).  Used for fixes sparser than turn_detect_max_fix_interval_s.
    sparse_heading_time_constant_s: float = 0.2
    # Clean fixes a second apart tell a turn only at the next fix, and the velocity's direction
    # then still trails it (by 20-30 deg in a 60 deg/s U-turn).  Between such fixes the heading
    # filter is led on at the turn rate seen from one fix's velocity to the next: by
    # sparse_turn_lead_s at the fix, growing with the time since, up to sparse_turn_lead_max_s.
    # Alone it overshoots the end of a turn: the firmer sparse-fix MPC
    # (FollowerConfig.sparse_fix_tuning) closes that.  Noisy fixes (their fix-to-fix turn is
    # noise) lead nothing.
    sparse_turn_lead_s: float = 0.3
    sparse_turn_lead_max_s: float = 1.0  # one whole 1 Hz fix interval: the next fix measures the turn afresh
    sparse_turn_min_rate_deg_s: float = 10.0  # fix-to-fix turn rates below this are the walk's own wander and lead nothing
    heading_time_constant_per_noise_s_m: float = 0.5  # added per metre of measured fix noise
    stopped_turn_rate_time_constant_s: float = 0.2  # while the VIP stands the heading's rate decays with this: a stop ends the turn too
    # Turns told from the gait's sway (clean fixes at 2 Hz or more, a tracker's): a second, fast
    # heading filter runs beside the slow one; while walking straight the two differ only by the
    # sway, whose spread is measured, and a difference beyond turn_detect_sigmas of it (and at
    # least turn_detect_min_deg) is a turn, during which the fast filter's heading and rate are
    # reported.  Outside turns no turn rate is reported: the sway's +-0.2 rad/s times the 5 m lever
    # was most of the drone's jerk on a straight walk.  0 sigmas: one filter.
    turn_detect_sigmas: float = 3.0
    turn_detect_min_deg: float = 6.0  # floor of the turn threshold: a walk with little measured sway does not read every wobble as a turn
    turn_detect_max_noise_m: float = 0.2  # noisier fixes: their noise would pass the test
    turn_detect_max_fix_interval_s: float = 0.5  # sparser fixes: too few to tell a turn in time
    # the turn detector's fast heading filter: short enough to follow a turn within about half a
    # second; shorter passes more sway on as jerk, longer trails the turn (0.07 s won on the PX4 walk)
    turning_heading_time_constant_s: float = 0.07
    jitter_time_constant_s: float = 2.0  # the sway's spread is an EWMA over this: about two gait cycles, so it is the sway's, not one step's
    turn_report_time_constant_s: float = 0.15  # the hand-over between the filters
    # a fix further than this many std (per measured dimension) from the prediction is a jump and
    # is dropped, unless nothing was heard for 3 s; wide, so that a real stop or turn is never gated out
    gate_sigma: float = 6.0
    speed_change_time_constant_s: float = 0.3  # low-pass of the estimated speed's rate of change
    max_speed_change_m_s2: float = 1.5  # people change pace at 0.5-1 m/s^2
    # noisier positions (without a velocity in the fix) give a speed change that is mostly noise
    speed_change_max_noise_m: float = 0.3
    # and fixes a second apart give a change a second old, which only adds jerk
    speed_change_max_fix_interval_s: float = 0.5
    # A side step is not a turn: a VIP who stood or slowed below side_step_max_speed_m_s within
    # side_step_window_s and now moves more than side_step_min_angle_deg off their heading, slower than that,
    # keeps their heading.
    # Followed, the guided walk's "Go left" steps (0.4 m at up to 0.4 m/s) swung "behind" 80 deg round to
    # the VIP's side, and the planner, which then took the drone's heading for the VIP's, sent them into a car.
    # "Stop! ... Go right." while walking: slowing down and stepping right moves the velocity through 30-60 deg
    # off the heading below walking pace; followed, the heading swung 0.8 rad in a second while the VIP stood
    # (crowded walk, seed 4), the drone flew round to "behind" it and the VIP walked on past its frame
    side_step_window_s: float = 1.5  # stood or slowed this recently: a move off the heading may be a side step (0: off)
    side_step_min_angle_deg: float = 30.0  # further off the heading than this is sideways
    side_step_max_speed_m_s: float = 0.7  # and slower than this: a step, not a walk off that way


@dataclass(frozen=True)
class VipEstimate:
    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    heading_rad: float  # the smoothed, rate-limited heading ("behind" is opposite to it)
    position_std_m: float
    age_s: float  # time since the last accepted fix
    turn_rate_rad_s: float = 0.0  # the heading filter's rate (decays to 0 while the VIP stands)
    speed_change_m_s2: float = 0.0  # the rate at which the speed estimate changes (< 0: slowing)
    heading_known: bool = True  # False: no walk seen yet, heading_rad is the velocity's direction (or north)

    @property
    def speed_m_s(self) -> float:
        return float(np.linalg.norm(self.velocity_ned_m_s[:2]))


class VipEstimator:
    """Per-axis CV Kalman filter (north, east, down) with a heading filter."""

    def __init__(self, config: VipEstimatorConfig | None = None) -> None:
        self.config = config or VipEstimatorConfig()
        self._x = np.zeros(6)  # p(3), v(3)
        self._p = np.eye(6)
        self._t: float | None = None
        self._last_fix_s: float | None = None
        self._heading: float | None = None
        self._heading_t: float | None = None
        self._turn_rate = 0.0
        self._fast_heading: float | None = None  # the turn detector's fast filter (VipEstimatorConfig)
        self._fast_rate = 0.0
        self._jitter_var = math.radians(2.0) ** 2  # spread of fast - slow heading while walking straight
        self._turning = False
        self._turn_share = 0.0  # 0..1: how far the reported heading and rate are the fast filter's
        self._recent: deque[tuple[float, np.ndarray]] = deque(maxlen=3)  # last fixes (t, horizontal position)
        self._noise_var = self.config.position_noise_m**2
        self._noise_samples = 0
        self._nis = 1.0  # low-passed normalised innovation squared, per axis (1 = the model fits)
        self.rejected_count = 0
        self.fix_count = 0
        self._fix_interval_s: float | None = None
        self._last_fix_had_velocity = False
        self._speed_change = 0.0
        self._last_posterior: tuple[float, np.ndarray] | None = None
        self._fix_turn_rate = 0.0  # between the last two fixes' velocities (clean sparse fixes' lead)
        self._standing_s = -math.inf  # when the heading filter last saw the VIP standing (side steps)
        self._slowed_s: float | None = None  # when the VIP last fell below side_step_max_speed_m_s; None: faster now

    @property
    def has_fix(self) -> bool:
        return self._last_fix_s is not None

    @property
    def heading_known(self) -> bool:
        """Whether the heading comes from a walk the filter is sure of (or a fix's heading);
        until then the estimate's heading is the raw velocity's direction, noise included."""
        return self._heading is not None

    def reset(self) -> None:
        VipEstimator.__init__(self, self.config)

    @property
    def manoeuvre_share(self) -> float:
        """0 while the fixes fit constant velocity, 1 while the walker manoeuvres (from the NIS)."""
        return float(np.clip((self._nis - 1.0) / (self.config.manoeuvre_nis - 1.0), 0.0, 1.0))

    @property
    def process_accel_noise_m_s2(self) -> float:
        """The white-acceleration density the next prediction uses (quiet ... manoeuvring)."""
        cfg = self.config
        return cfg.quiet_accel_noise_m_s2 + (cfg.accel_noise_m_s2 - cfg.quiet_accel_noise_m_s2) * self.manoeuvre_share

    def _predict(self, t_s: float) -> None:
        assert self._t is not None, "_predict before the first fix"
        dt = t_s - self._t
        if dt <= 0:
            return
        q = self.process_accel_noise_m_s2**2
        f = np.eye(6)
        f[0:3, 3:6] = np.eye(3) * dt
        q1 = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) * q
        qm = np.zeros((6, 6))
        for i in range(3):
            qm[np.ix_([i, i + 3], [i, i + 3])] = q1
        self._x = f @ self._x
        self._p = f @ self._p @ f.T + qm
        self._t = t_s

    def add_fix(self, t_s: float, position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray | None = None,
                position_std_m: float | None = None, velocity_std_m_s: float | None = None,
                heading_rad: float | None = None) -> bool:
        """Fuse one position fix (optionally with a velocity and heading); False if rejected.

        Non-finite or out-of-gate fixes are rejected and counted (never fused).
        Fixes older than the filter time are fused at the filter time (they are
        rare and late by less than a period).
        """
        pos = np.asarray(position_ned_m, dtype=float).reshape(3)
        if not (math.isfinite(t_s) and np.all(np.isfinite(pos))):
            self.rejected_count += 1
            return False
        if position_std_m is None or not math.isfinite(position_std_m):
            std = self.measured_noise_m
        else:
            std = max(self.config.min_position_noise_m, float(position_std_m))
        vel = None if velocity_ned_m_s is None else np.asarray(velocity_ned_m_s, dtype=float).reshape(3)
        if vel is not None and not np.all(np.isfinite(vel)):
            vel = None
        if velocity_std_m_s is None or not (math.isfinite(velocity_std_m_s) and velocity_std_m_s > 0):
            velocity_std_m_s = self.config.velocity_noise_m_s
        if self._t is None:
            self._x = np.concatenate([pos, vel if vel is not None else np.zeros(3)])
            self._p = np.diag([std**2] * 3 + [(velocity_std_m_s if vel is not None else 1.5) ** 2] * 3)
            self._t = t_s
            self._last_fix_s = t_s
            self.fix_count += 1
            self._last_fix_had_velocity = vel is not None
            self._recent.clear()
            self._recent.append((t_s, pos[:2].copy()))
            # a re-acquired target starts its speed change and turn afresh, not from before the gap
            self._last_posterior, self._speed_change = None, 0.0
            self._fix_turn_rate = 0.0
            if heading_rad is not None and math.isfinite(heading_rad):
                self._heading, self._heading_t = float(heading_rad), t_s
            self._fast_heading, self._fast_rate, self._turning, self._turn_share = self._heading, 0.0, False, 0.0
            return True
        x_before, p_before, t_before = self._x.copy(), self._p.copy(), self._t
        self._predict(max(t_s, self._t))
        if vel is not None:
            h = np.eye(6)
            z = np.concatenate([pos, vel])
            r = np.diag([std**2] * 3 + [velocity_std_m_s**2] * 3)
        else:
            h = np.hstack([np.eye(3), np.zeros((3, 3))])
            z = pos
            r = np.eye(3) * std**2
        innov, s = z - h @ self._x, h @ self._p @ h.T + r
        d2 = float(innov @ np.linalg.solve(s, innov))
        if d2 > self.config.gate_sigma**2 * len(z):
            # a wild jump: accept only if nothing was heard for long (target re-acquired)
            if self._last_fix_s is not None and t_s - self._last_fix_s < 3.0:
                self.rejected_count += 1
                return False
            self._t = None
            return self.add_fix(t_s, pos, vel, std, velocity_std_m_s, heading_rad)
        # Manoeuvre detection: fixes that keep missing the constant-velocity prediction raise
        # the process noise, fixes that fit it lower it (a calm estimate from noisy fixes); the
        # prediction is redone with the noise the innovation calls for.  With clean fixes the
        # innovations of a walker's turn stay far below the 5 cm noise floor, so the quiet
        # noise stays, and it already follows a stop within 1.5 s (test).
        nis = float(innov[:2] @ np.linalg.solve(s[:2, :2], innov[:2])) / 2.0
        k_nis = 1.0 - math.exp(-max(t_s - t_before, 1e-3) / self.config.nis_time_constant_s)
        self._nis += k_nis * (min(nis, 25.0) - self._nis)
        self._x, self._p, self._t = x_before, p_before, t_before
        self._predict(max(t_s, self._t))
        innov, s = z - h @ self._x, h @ self._p @ h.T + r
        k = self._p @ h.T @ np.linalg.inv(s)
        self._x = self._x + k @ innov
        self._p = (np.eye(6) - k @ h) @ self._p
        gap_s = t_s - self._last_fix_s if self._last_fix_s is not None else None
        if gap_s is not None and 0.0 < gap_s < 5.0:
            self._fix_interval_s = gap_s if self._fix_interval_s is None else self._fix_interval_s + 0.2 * (gap_s - self._fix_interval_s)
        self._last_fix_s = t_s
        self.fix_count += 1
        self._last_fix_had_velocity = vel is not None
        self._update_noise_estimate(t_s, pos)
        self._update_fix_turn_rate(t_s)
        self._update_heading(t_s, heading_rad)
        self._update_speed_change(t_s)
        return True

    def _update_fix_turn_rate(self, t_s: float) -> None:
        """The turn rate from the previous fix's velocity to this one's (the sparse-fix lead).

        Called before _update_speed_change, which moves ``_last_posterior`` on to this fix."""
        cfg = self.config
        v, last = self._x[3:5], self._last_posterior
        self._fix_turn_rate = 0.0
        if last is None or t_s <= last[0] or min(float(np.linalg.norm(v)), float(np.linalg.norm(last[1]))) < cfg.min_walking_speed_m_s:
            return
        rate = wrap_pi(math.atan2(v[1], v[0]) - math.atan2(last[1][1], last[1][0])) / (t_s - last[0])
        if abs(rate) >= math.radians(cfg.sparse_turn_min_rate_deg_s):
            self._fix_turn_rate = max(-cfg.max_heading_rate_rad_s, min(cfg.max_heading_rate_rad_s, rate))

    def _update_speed_change(self, t_s: float) -> None:
        """Low-passed rate of change of the estimated speed along the velocity, between fixes."""
        cfg = self.config
        v = self._x[3:5].copy()
        last, self._last_posterior = self._last_posterior, (t_s, v)
        speed = float(np.linalg.norm(v))
        if speed < 0.1:  # standing: a restart starts from no change, not from the stop's
            self._speed_change = 0.0
            return
        if last is None or t_s <= last[0]:
            return
        dt = t_s - last[0]
        raw = float((v - last[1]) @ (v / speed)) / dt
        k = 1.0 - math.exp(-dt / cfg.speed_change_time_constant_s)
        self._speed_change += k * (raw - self._speed_change)
        self._speed_change = float(np.clip(self._speed_change, -cfg.max_speed_change_m_s2, cfg.max_speed_change_m_s2))

    @property
    def speed_change_m_s2(self) -> float:
        """The speed's rate of change, where it can be told from noise (else 0)."""
        cfg = self.config
        if self.fix_interval_s > cfg.speed_change_max_fix_interval_s:
            return 0.0
        if not self._last_fix_had_velocity and self.measured_noise_m > cfg.speed_change_max_noise_m:
            return 0.0
        return self._speed_change

    @property
    def fix_interval_s(self) -> float:
        """The usual time between fixes (a running mean; 0 until two have arrived)."""
        return self._fix_interval_s or 0.0

    @property
    def fixes_carry_velocity(self) -> bool:
        """Whether the latest fix came with a velocity (then a stop shows in the next fix)."""
        return self._last_fix_had_velocity

    @property
    def measured_noise_m(self) -> float:
        """The fix noise (std, metres) the filter assumes when a fix comes without one."""
        cfg = self.config
        return float(np.clip(math.sqrt(self._noise_var), cfg.min_position_noise_m, cfg.max_position_noise_m))

    def _update_noise_estimate(self, t_s: float, pos: np.ndarray) -> None:
        """EWMA of the middle fix's distance from the chord of its neighbours.

        For three fixes of a smooth path the middle one lies on the chord up to
        the path's curvature; with independent noise of std s per axis the
        residual r has E|r|^2 = 2 s^2 (1 + w0^2 + w2^2) over two axes, where
        w0, w2 are the chord's interpolation weights (1/2 each for even spacing).
        """
        self._recent.append((t_s, pos[:2].copy()))
        if len(self._recent) < 3:
            return
        (t0, p0), (t1, p1), (t2, p2) = self._recent
        if not (t0 < t1 < t2):
            return
        w2 = (t1 - t0) / (t2 - t0)
        w0 = 1.0 - w2
        r = p1 - (w0 * p0 + w2 * p2)
        sample = float(r @ r) / (2.0 * (1.0 + w0 * w0 + w2 * w2))
        self._noise_samples += 1
        g = max(self.config.noise_estimate_gain, 1.0 / (self._noise_samples + 1))
        self._noise_var += g * (sample - self._noise_var)

    def _update_heading(self, t_s: float, heading_hint_rad: float | None) -> None:
        """Advance the heading filters to ``t_s`` towards the velocity's direction.

        Critically damped: psi'' = w^2 (direction - psi) - 2 w psi', w = 1/time constant,
        with |psi'| <= max_heading_rate; while the VIP stands, psi stays and psi' decays.
        The slow filter keeps the gait's sway out; the fast one follows a turn, which the
        gap between them tells from the sway (see VipEstimatorConfig.turn_detect_sigmas).
        """
        cfg = self.config
        v = self._x[3:5]
        speed = float(np.linalg.norm(v))
        # noisy fixes give a standing VIP a velocity estimate of several tenths of a m/s in random
        # directions: the heading follows only a speed the filter is confident of
        speed_std = math.sqrt(max(0.0, 0.5 * (self._p[3, 3] + self._p[4, 4])))
        walking = speed >= max(cfg.min_walking_speed_m_s, cfg.walking_speed_sigmas * speed_std)
        if self._heading is None:
            if walking:
                self._heading = math.atan2(v[1], v[0])
            elif heading_hint_rad is not None and math.isfinite(heading_hint_rad):
                self._heading = float(heading_hint_rad)
            else:
                return
            self._heading_t, self._turn_rate = t_s, 0.0
            self._fast_heading, self._fast_rate = self._heading, 0.0
            return
        # the fast filter starts wherever the slow one does, so it is set whenever the slow one is
        assert self._fast_heading is not None
        dt = t_s - (self._heading_t if self._heading_t is not None else t_s)
        if dt <= 0.0:
            return
        direction = math.atan2(v[1], v[0])
        if speed >= cfg.side_step_max_speed_m_s:
            self._slowed_s = None
        elif self._slowed_s is None:
            self._slowed_s = t_s
        if not walking:
            self._standing_s = t_s
        elif (self._slowed_s is not None and abs(wrap_pi(direction - self._heading)) > math.radians(cfg.side_step_min_angle_deg)
              and t_s - max(self._standing_s, self._slowed_s) <= cfg.side_step_window_s):
            walking = False  # a side step while slowing or from standing: the body keeps facing the way it did
        if self.clean_sparse_fixes and walking and self._last_fix_s is not None:
            # the rate was measured at the last fix (_update_fix_turn_rate); 0 after a re-acquisition
            lead_s = min(t_s - self._last_fix_s + cfg.sparse_turn_lead_s, cfg.sparse_turn_lead_max_s)
            direction += self._fix_turn_rate * lead_s
        # noisier fixes -> a noisier velocity direction -> slower headings (the measured noise)
        extra = cfg.heading_time_constant_per_noise_s_m * self.measured_noise_m
        tau = cfg.sparse_heading_time_constant_s if self._sparse_fixes else cfg.heading_time_constant_s
        self._heading, self._turn_rate = self._follow_direction(
            self._heading, self._turn_rate, direction, walking, dt, 1.0 / (tau + extra))
        self._fast_heading, self._fast_rate = self._follow_direction(
            self._fast_heading, self._fast_rate, direction, walking, dt, 1.0 / (cfg.turning_heading_time_constant_s + extra))
        self._heading_t = t_s
        self._update_turn_detection(dt, walking)

    def _follow_direction(self, psi: float, rate: float, direction: float, walking: bool, dt: float,
                          w: float) -> tuple[float, float]:
        """One critically damped heading filter advanced by ``dt`` (20 ms sub-steps)."""
        cfg = self.config
        steps = max(1, math.ceil(dt / 0.02))
        h = dt / steps
        for _ in range(steps):
            if walking:
                err = wrap_pi(direction - psi)
                rate += h * (w * w * err - 2.0 * w * rate)
                rate = max(-cfg.max_heading_rate_rad_s, min(cfg.max_heading_rate_rad_s, rate))
            else:
                rate *= math.exp(-h / cfg.stopped_turn_rate_time_constant_s)
            psi += h * rate
        return wrap_pi(psi), rate

    def _update_turn_detection(self, dt: float, walking: bool) -> None:
        cfg = self.config
        assert self._heading is not None and self._fast_heading is not None  # from _update_heading
        gap = wrap_pi(self._fast_heading - self._heading)
        threshold = max(math.radians(cfg.turn_detect_min_deg), cfg.turn_detect_sigmas * math.sqrt(self._jitter_var))
        learning = walking and self.detects_turns
        if not learning:
            self._turning = False
        elif abs(gap) > threshold:
            self._turning = True
        elif self._turning and abs(gap) < 0.5 * threshold:
            self._turning = False  # the slow heading has caught up: the turn is over
        if learning and not self._turning:
            # the spread is learnt from gaps within 2 sigma; beyond, the start of a turn would teach
            # it to ignore that turn, so such gaps count as 2 sigma and at a tenth of the weight
            k = 1.0 - math.exp(-dt / cfg.jitter_time_constant_s)
            if gap * gap <= 4.0 * self._jitter_var:
                self._jitter_var += k * (gap * gap - self._jitter_var)
            else:
                self._jitter_var += 0.1 * k * 3.0 * self._jitter_var
        k = 1.0 - math.exp(-dt / cfg.turn_report_time_constant_s)
        self._turn_share += k * ((1.0 if self._turning else 0.0) - self._turn_share)

    @property
    def _sparse_fixes(self) -> bool:
        """Fixes further apart than turn_detect_max_fix_interval_s (sparser than 2 Hz, e.g. 1 Hz)."""
        return self.fix_interval_s > self.config.turn_detect_max_fix_interval_s

    @property
    def _clean_fixes(self) -> bool:
        """Fixes whose measured noise is at most turn_detect_max_noise_m: their turns are the walker's, not noise."""
        return self.measured_noise_m <= self.config.turn_detect_max_noise_m

    @property
    def clean_sparse_fixes(self) -> bool:
        """Clean sparse fixes (a 1 Hz tracker's or phone's in the open), whose fix-to-fix turn is
        the walker's own (the sparse-fix lead, FollowerConfig.sparse_fix_tuning)."""
        return self._sparse_fixes and self._clean_fixes

    @property
    def detects_turns(self) -> bool:
        """Whether turns are told from sway here: clean fixes at 2 Hz or more (VipEstimatorConfig)."""
        cfg = self.config
        return cfg.turn_detect_sigmas > 0 and self._clean_fixes and self.fix_interval_s > 0.0 and not self._sparse_fixes

    @property
    def turning(self) -> bool:
        """Whether the turn detector sees the VIP turning."""
        return self._turning

    def _reported_heading_and_rate(self) -> tuple[float | None, float]:
        """The heading (slow, handing over to fast in a turn) and turn rate the estimate carries."""
        if self._heading is None:
            return None, 0.0
        # the fast filter starts wherever the slow one does, so it is set whenever the slow one is
        assert self._fast_heading is not None
        share = self._turn_share
        gap = wrap_pi(self._fast_heading - self._heading)
        heading = wrap_pi(self._heading + share * gap)
        # where turns are detected the slow filter's rate is the sway's and is not reported
        slow_rate = 0.0 if self.detects_turns else self._turn_rate
        return heading, share * self._fast_rate + (1.0 - share) * slow_rate

    def estimate(self, t_s: float) -> VipEstimate | None:
        """The state predicted to ``t_s`` (None before the first fix).  Does not change the filter."""
        if self._t is None:
            return None
        dt = max(0.0, t_s - self._t)
        pos = self._x[0:3] + self._x[3:6] * dt
        vel = self._x[3:6].copy()
        pos_var = float(np.trace(self._p[0:2, 0:2])) / 2 + (self.config.accel_noise_m_s2 * dt**1.5) ** 2 / 3
        heading, turn_rate = self._reported_heading_and_rate()
        known = heading is not None
        if heading is None:
            heading = math.atan2(vel[1], vel[0]) if np.linalg.norm(vel[:2]) > 1e-6 else 0.0
        return VipEstimate(t_s, pos, vel, float(heading), math.sqrt(max(pos_var, 0.0)), t_s - (self._last_fix_s or t_s),
                           turn_rate, self.speed_change_m_s2, known)

    def advance_heading(self, t_s: float) -> None:
        """Let the heading filter run on between fixes (called by the follower)."""
        if self._t is not None:
            self._update_heading(t_s, None)
