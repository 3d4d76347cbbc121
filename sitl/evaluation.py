"""Closed-loop runs in simulated time and the figures PX4 Follow-Me is judged on.

Why here: the test of the follower, the benchmark and the ``follow`` report
all need the same run (walker -> fixes -> follower -> simulated PX4 vehicle)
and the same figures, computed the same way as the PX4 baseline in
``px4-facts.md``:

* distance: horizontal distance drone-VIP, error vs the target distance;
* height: drone height above the VIP's ground, error vs the target height;
* behind angle: angle between "VIP -> drone" and "directly behind the VIP"
  (opposite to the VIP's true heading), degrees;
* yaw error: drone yaw minus the bearing from the drone to the VIP;
* horizontal jerk of the *vehicle* (finite difference of its acceleration at
  the 50 Hz sample rate);
* time back within 0.5 m after the 90 deg turn: from the start of the VIP's
  turn until the horizontal error to the follow point (target distance
  behind the VIP along its true heading) stays below 0.5 m for 2 s;
* band: share of samples whose (d, h') lies in the camera band (d = the
  horizontal range to the VIP, as the camera faces the VIP); in image:
  share of samples in which the VIP's head and the 2/3-body point both
  project inside the image (``CameraModel.project``).

Figures are taken after ``settle_s`` seconds (PX4's: after the first 10 s).

Also here: :class:`PdFollower`, the PD baseline (the paper's prior work):
velocity setpoints from a PD law on the error to the follow point, yaw
pointed at the VIP, the same VIP estimator as the MPC follower, no
prediction, no jerk limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controllers.follow_quality import behind_angle_deg, yaw_error_deg
from controllers.follower import Follower, FollowerConfig, VehicleKinematics
from controllers.geometry import derive_band
from controllers.smoothing import MotionLimits
from controllers.vip_estimator import VipEstimator
from perception.camera import CameraModel

__all__ = [
    "PX4_FOLLOW_ME_1HZ",
    "PX4_FOLLOW_ME_10HZ",
    "PX4_FOLLOW_ME_NOISY",
    "FixStream",
    "PdFollower",
    "RunLog",
    "behind_angle_deg",
    "follow_metrics",
    "log_from_truth",
    "plot_runs",
    "run_closed_loop",
    "yaw_error_deg",
]

#: PX4 Follow-Me on real PX4 SITL (px4-facts.md, last section): FLW_TGT_DST 5 m, FLW_TGT_HT 5 m.
PX4_FOLLOW_ME_1HZ = {
    "distance_rms_m": 0.59, "distance_min_m": 3.4, "distance_max_m": 7.5, "height_rms_m": 0.89,
    "behind_angle_rms_deg": 19.0, "behind_angle_max_deg": 104.0, "yaw_error_rms_deg": 8.0, "yaw_error_max_deg": 29.0,
    "jerk_rms_m_s3": 0.8, "jerk_peak_m_s3": 3.3, "time_back_after_turn_s": 7.2,
}
PX4_FOLLOW_ME_10HZ = {
    "distance_rms_m": 0.48, "distance_min_m": 3.6, "distance_max_m": 6.5, "height_rms_m": 0.80,
    "behind_angle_rms_deg": 19.0, "behind_angle_max_deg": 98.0, "yaw_error_rms_deg": 6.5, "yaw_error_max_deg": 20.0,
    "jerk_rms_m_s3": 0.7, "jerk_peak_m_s3": 2.8, "time_back_after_turn_s": 7.4,
}
PX4_FOLLOW_ME_NOISY = {
    "distance_rms_m": 0.60, "distance_min_m": 3.9, "distance_max_m": 6.8, "height_rms_m": 0.82,
    "behind_angle_rms_deg": 29.0, "behind_angle_max_deg": 122.0, "yaw_error_rms_deg": 9.0, "yaw_error_max_deg": 27.0,
    "jerk_rms_m_s3": 4.2, "jerk_peak_m_s3": 12.3, "time_back_after_turn_s": 11.7,
}


@dataclass(frozen=True)
class PdCommand:
    velocity_ned_m_s: np.ndarray
    yaw_rad: float


class PdFollower:
    """PD on the position error to the follow point -> velocity setpoint (baseline)."""

    def __init__(self, target_distance_m: float, target_height_m: float, vip_height_m: float = 1.7,
                 kp: float = 0.8, kd: float = 0.3, max_speed_m_s: float = 4.0) -> None:
        self.estimator = VipEstimator()
        self.target_distance_m = target_distance_m
        self.target_height_m = target_height_m
        self.kp, self.kd, self.max_speed_m_s = kp, kd, max_speed_m_s
        self._prev_err: np.ndarray | None = None
        self._prev_t: float | None = None

    def observe_vip(self, t_s: float, position_ned_m: np.ndarray, velocity_ned_m_s=None, position_std_m=None) -> bool:
        return self.estimator.add_fix(t_s, position_ned_m, velocity_ned_m_s, position_std_m)

    def step(self, t_s: float, vehicle: VehicleKinematics) -> PdCommand:
        est = self.estimator.estimate(t_s)
        if est is None:
            return PdCommand(np.zeros(3), vehicle.yaw_rad)
        self.estimator.advance_heading(t_s)
        h = np.array([math.cos(est.heading_rad), math.sin(est.heading_rad)])
        ref = np.append(est.position_ned_m[:2] - self.target_distance_m * h, est.position_ned_m[2] - self.target_height_m)
        err = ref - vehicle.position_ned_m
        derr = np.zeros(3) if self._prev_err is None else (err - self._prev_err) / max(1e-3, t_s - self._prev_t)
        self._prev_err, self._prev_t = err, t_s
        v = self.kp * err + self.kd * derr
        n = np.linalg.norm(v[:2])
        if n > self.max_speed_m_s:
            v[:2] *= self.max_speed_m_s / n
        v[2] = float(np.clip(v[2], -1.5, 1.0))
        rel = est.position_ned_m[:2] - vehicle.position_ned_m[:2]
        yaw = math.atan2(rel[1], rel[0]) if np.linalg.norm(rel) > 0.5 else vehicle.yaw_rad
        return PdCommand(v, yaw)


@dataclass
class RunLog:
    """50 Hz samples of one closed-loop run (arrays over time)."""

    name: str
    target_distance_m: float
    target_height_m: float
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    drone_p: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    drone_v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    drone_a: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    drone_yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))
    vip_p: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    vip_v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    vip_heading: np.ndarray = field(default_factory=lambda: np.zeros(0))
    vip_leg: list = field(default_factory=list)
    setpoint_a: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # the stream's, without the drag feed-forward
    setpoint_v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    setpoint_yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))
    states: list = field(default_factory=list)
    events: list = field(default_factory=list)
    mpc_statuses: dict = field(default_factory=dict)
    mpc_solve_s: list = field(default_factory=list)


@dataclass(frozen=True)
class FixStream:
    """How the VIP's position reaches the follower in a simulated run (FOLLOW_TARGET's stream).

    ``rate_hz``: fixes per second.  ``noise_m``: horizontal position noise (std) added to
    each fix; ``std_m``: the accuracy the fix claims (None: none claimed).
    ``velocity_noise_m_s``: None sends positions only; a value sends each fix with the
    walker's velocity plus that much noise (std, horizontal), as FOLLOW_TARGET does with
    its velocity bit set (QGroundControl from a phone that reports its ground speed;
    MAVSDK's follow_me sets only the position bit).  ``phase_s``: the first fix comes at 0,
    the second at ``phase_s`` (in (0, 1/rate); 0: at 1/rate), then every 1/rate; at 1 Hz it
    decides how far into a turn the first fix that shows it comes (a live stream has any
    phase).  ``dropped_s = (t0, t1)`` withholds the fixes in that window (VIP-lost test).
    """

    rate_hz: float = 10.0
    noise_m: float = 0.0
    std_m: float | None = None
    velocity_noise_m_s: float | None = None
    phase_s: float = 0.0
    dropped_s: tuple[float, float] | None = None


def run_closed_loop(
    controller: str,
    legs: list,
    seed: int = 0,
    fixes: FixStream | None = None,
    config: FollowerConfig | None = None,
    start_offset_ned_m: tuple[float, float, float] = (4.0, 4.0, -5.0),
    extra_time_s: float = 5.0,
    max_time_s: float = 400.0,
    progress: bool = False,
    autopilot_params: dict[str, float] | None = None,
) -> RunLog:
    """Fly one walk in simulated time with ``controller`` = "mpc" or "pd".

    The drone starts hovering at ``start_offset_ned_m`` from the VIP (default:
    in front and to the right, so the approach must get around the VIP).
    ``fixes``: how the VIP's position reaches the follower (:class:`FixStream`; default 10 Hz, exact).
    ``autopilot_params``: PX4 parameters of the simulated vehicle other than the
    defaults (the follower takes its limits from them, as ``follow`` does).
    """
    from sitl.px4_params import ParameterStore
    from sitl.simulated_vehicle import SimulatedVehicle, TrajectorySetpoint
    from sitl.walker import Walker

    cfg = config or FollowerConfig()
    fx = fixes or FixStream()
    rng = np.random.default_rng(seed + 1000)
    walker = Walker(list(legs), seed=seed)
    veh = SimulatedVehicle(seed=seed, params=ParameterStore(autopilot_params))
    veh.reset(position_ned_m=np.array(start_offset_ned_m, dtype=float), yaw_rad=math.radians(-135.0), in_air=True)
    dt = 1.0 / cfg.setpoint_rate_hz
    if controller == "mpc":
        ctl = Follower(cfg, MotionLimits.from_px4(veh.params))
        target_d, target_h = ctl.target_distance_m, ctl.target_height_above_head_m + cfg.vip.height_m
    elif controller in ("pd", "px4"):
        probe = Follower(cfg)  # for the same target choice
        target_d, target_h = probe.target_distance_m, probe.target_height_above_head_m + cfg.vip.height_m
        if controller == "pd":
            ctl = PdFollower(target_d, target_h, cfg.vip.height_m)
        else:
            from controllers.px4_follow_me import Px4FollowMeConfig, Px4FollowMeModel

            ctl = Px4FollowMeModel(Px4FollowMeConfig(distance_m=target_d, height_m=target_h))
    else:
        raise ValueError(f"controller must be 'mpc', 'pd' or 'px4', got {controller!r}")
    log = RunLog(controller, target_d, target_h)
    rows: dict[str, list] = {k: [] for k in ("t", "dp", "dv", "da", "dy", "vp", "vv", "vh", "sa", "sv", "sy")}
    next_fix = 0.0
    t = 0.0
    end_time = None
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=int(max_time_s), desc=f"closed loop ({controller})", unit="sim s", leave=False)
    while t < max_time_s:
        ws = walker.state
        if ws.finished and end_time is None:
            end_time = t + extra_time_s
        if end_time is not None and t >= end_time:
            break
        if t >= next_fix - 1e-9:
            next_fix = fx.phase_s if t == 0.0 and 0.0 < fx.phase_s < 1.0 / fx.rate_hz else t + 1.0 / fx.rate_hz
            withheld = fx.dropped_s is not None and fx.dropped_s[0] <= t < fx.dropped_s[1]
            if not withheld:
                fix = ws.position_ned_m + (rng.normal(0.0, fx.noise_m, 3) * np.array([1, 1, 0]) if fx.noise_m > 0 else 0.0)
                vel = None
                if fx.velocity_noise_m_s is not None:
                    vel = ws.velocity_ned_m_s + rng.normal(0.0, fx.velocity_noise_m_s, 3) * np.array([1, 1, 0])
                if controller == "px4":
                    ctl.observe_target(t, fix, vel)
                else:
                    ctl.observe_vip(t, fix, vel, fx.std_m)
        s = veh.state
        kin = VehicleKinematics(t, s.position_ned_m.copy(), s.velocity_ned_m_s.copy(), float(s.yaw_rad))
        if controller == "mpc":
            sp = ctl.step(t, kin)
            # what ``follow`` can send through MAVSDK's offboard: no yaw rate, the yaw led instead
            veh.set_setpoint(TrajectorySetpoint(position_ned_m=sp.position_ned_m, velocity_ned_m_s=sp.velocity_ned_m_s,
                                                acceleration_ned_m_s2=sp.acceleration_ned_m_s2,
                                                yaw_rad=ctl.yaw_setpoint_without_rate(sp)))
            rows["sa"].append(ctl.smoother.state[2][:3].copy())  # the stream's motion (sent: + drag feed-forward)
            rows["sv"].append(sp.velocity_ned_m_s)
            rows["sy"].append(sp.yaw_rad)
            log.states.append(ctl.state)
        elif controller == "px4":
            psp = ctl.step(t, kin.position_ned_m)
            if psp is None:  # no target yet: hold
                veh.set_setpoint(TrajectorySetpoint(position_ned_m=kin.position_ned_m, yaw_rad=kin.yaw_rad))
                rows["sv"].append(np.full(3, np.nan))
                rows["sy"].append(kin.yaw_rad)
            else:
                veh.set_setpoint(TrajectorySetpoint(position_ned_m=psp.position_ned_m, velocity_ned_m_s=psp.velocity_ned_m_s,
                                                    acceleration_ned_m_s2=psp.acceleration_ned_m_s2, yaw_rad=psp.yaw_rad))
                rows["sv"].append(psp.velocity_ned_m_s)
                rows["sy"].append(psp.yaw_rad)
            rows["sa"].append(np.full(3, np.nan))
            log.states.append("px4")
        else:
            cmd = ctl.step(t, kin)
            veh.set_setpoint(TrajectorySetpoint(velocity_ned_m_s=cmd.velocity_ned_m_s, yaw_rad=cmd.yaw_rad))
            rows["sa"].append(np.full(3, np.nan))
            rows["sv"].append(cmd.velocity_ned_m_s)
            rows["sy"].append(cmd.yaw_rad)
            log.states.append("pd")
        veh.step(dt)
        walker.step(dt)
        t += dt
        s = veh.state
        ws = walker.state
        rows["t"].append(t)
        rows["dp"].append(s.position_ned_m.copy())
        rows["dv"].append(s.velocity_ned_m_s.copy())
        rows["da"].append(s.acceleration_ned_m_s2.copy())
        rows["dy"].append(float(s.yaw_rad))
        rows["vp"].append(ws.position_ned_m.copy())
        rows["vv"].append(ws.velocity_ned_m_s.copy())
        rows["vh"].append(ws.heading_rad)
        log.vip_leg.append((ws.leg_index, ws.leg_kind))
        if bar is not None and int(t) > bar.n:
            bar.update(int(t) - bar.n)
    if bar is not None:
        bar.close()
    log.t = np.array(rows["t"])
    log.drone_p, log.drone_v, log.drone_a = np.array(rows["dp"]), np.array(rows["dv"]), np.array(rows["da"])
    log.drone_yaw = np.array(rows["dy"])
    log.vip_p, log.vip_v, log.vip_heading = np.array(rows["vp"]), np.array(rows["vv"]), np.array(rows["vh"])
    log.setpoint_a, log.setpoint_v, log.setpoint_yaw = np.array(rows["sa"]), np.array(rows["sv"]), np.array(rows["sy"])
    if controller == "mpc":
        log.events = [(e.time_s, e.kind, e.message) for e in ctl.events]
        log.mpc_statuses = dict(ctl.mpc_statuses)
    return log


def log_from_truth(name: str, truth: list, target_distance_m: float, target_height_m: float) -> RunLog:
    """A RunLog of a wall-clock flight's ground truth (``sitl.target_sender.TruthSample``s),
    so that ``buddydrone follow`` over real MAVLink is measured by the bench's own definitions.
    The truth carries no acceleration: its jerk figures are NaN (the command reports its own)."""
    return RunLog(name, target_distance_m, target_height_m, t=np.array([s.time_s for s in truth]),
                  drone_p=np.array([s.drone_position_ned_m for s in truth]), drone_v=np.array([s.drone_velocity_ned_m_s for s in truth]),
                  drone_a=np.full((len(truth), 3), np.nan), drone_yaw=np.array([s.drone_yaw_rad for s in truth]),
                  vip_p=np.array([s.vip_position_ned_m for s in truth]), vip_v=np.array([s.vip_velocity_ned_m_s for s in truth]),
                  vip_heading=np.array([s.vip_heading_rad for s in truth]), vip_leg=[s.vip_leg for s in truth])


def follow_metrics(log: RunLog, legs: list, settle_s: float = 10.0, camera: CameraModel | None = None,
                   config: FollowerConfig | None = None) -> dict[str, float]:
    """The PX4 Follow-Me figures (module docstring) plus band and image shares."""
    cfg = config or FollowerConfig()
    camera = camera or cfg.camera
    m = log.t >= settle_s
    rel = log.drone_p[:, :2] - log.vip_p[:, :2]
    dist = np.linalg.norm(rel, axis=1)
    height = log.vip_p[:, 2] - log.drone_p[:, 2]
    head = np.stack([np.cos(log.vip_heading), np.sin(log.vip_heading)], axis=1)
    behind_angle = _behind_angle(log)
    yaw_err = _yaw_error(log)
    dt = np.diff(log.t)
    jerk = np.linalg.norm(np.diff(log.drone_a[:, :2], axis=0), axis=1) / dt
    mj = m[1:]
    follow_pt = log.vip_p[:, :2] - log.target_distance_m * head
    fp_err = np.linalg.norm(log.drone_p[:, :2] - follow_pt, axis=1)
    # band and image: the camera faces the VIP, so the band's d is the horizontal range
    d_along = dist
    hp = height - cfg.vip.height_m
    speed = np.linalg.norm(log.vip_v[:, :2], axis=1)
    in_band = np.zeros(len(log.t), dtype=bool)
    bands = {}
    for i in np.flatnonzero(m):
        key = round(float(speed[i]), 1)
        if key not in bands:
            bands[key] = derive_band(camera, cfg.vip, cfg.band, walking_speed_m_s=key)
        in_band[i] = bands[key].margin_m(d_along[i], hp[i]) >= -1e-6
    vip_h = cfg.vip.height_m
    in_img = np.zeros(len(log.t), dtype=bool)
    for i in np.flatnonzero(m):
        pts = np.array([log.vip_p[i] + [0, 0, -vip_h], log.vip_p[i] + [0, 0, -vip_h / 3.0]])
        uv, _z = camera.project(pts, log.drone_p[i], float(log.drone_yaw[i]))
        in_img[i] = bool(np.all(camera.in_image(uv)))
    out = {
        "distance_rms_m": float(np.sqrt(np.mean((dist[m] - log.target_distance_m) ** 2))),
        "distance_min_m": float(dist[m].min()),
        "distance_max_m": float(dist[m].max()),
        "height_rms_m": float(np.sqrt(np.mean((height[m] - log.target_height_m) ** 2))),
        "behind_angle_rms_deg": float(np.sqrt(np.mean(behind_angle[m] ** 2))),
        "behind_angle_max_deg": float(behind_angle[m].max()),
        "yaw_error_rms_deg": float(np.sqrt(np.mean(yaw_err[m] ** 2))),
        "yaw_error_max_deg": float(yaw_err[m].max()),
        "jerk_rms_m_s3": float(np.sqrt(np.mean(jerk[mj] ** 2))),
        "jerk_peak_m_s3": float(jerk[mj].max()),
        "time_back_after_turn_s": _time_back_after_turn(log, legs, fp_err),
        "in_band_share": float(np.mean(in_band[m])),
        "vip_in_image_share": float(np.mean(in_img[m])),
        "min_horizontal_clearance_m": float(dist.min()),
        "follow_point_rms_m": float(np.sqrt(np.mean(fp_err[m] ** 2))),
        "max_speed_m_s": float(np.linalg.norm(log.drone_v[:, :2], axis=1).max()),
    }
    return out


def _time_back_after_turn(log: RunLog, legs: list, fp_err: np.ndarray, tol_m: float = 0.5, hold_s: float = 2.0) -> float:
    from sitl.walker import Turn

    idx = [i for i, leg in enumerate(legs) if isinstance(leg, Turn) and abs(abs(leg.angle_deg) - 90.0) < 1.0]
    if not idx:
        return float("nan")
    legs_seen = np.array([li for li, _k in log.vip_leg])
    start = np.flatnonzero(legs_seen == idx[0])
    if len(start) == 0:
        return float("nan")
    i0 = int(start[0])
    t0 = log.t[i0]
    ok = fp_err < tol_m
    need = round(hold_s / float(np.median(np.diff(log.t))))
    for i in range(i0, len(ok) - need):
        if ok[i:i + need].all():
            return float(log.t[i] - t0)
    return float("inf")


def plot_runs(logs: list[RunLog], metrics: list[dict], path: str, title: str = "") -> None:
    """Top view and time series of several runs side by side, saved as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5))
    ax = axes[0, 0]
    ax.plot(logs[0].vip_p[:, 1], logs[0].vip_p[:, 0], "k-", lw=2, label="VIP")
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:red"]
    for log, c in zip(logs, colours):
        ax.plot(log.drone_p[:, 1], log.drone_p[:, 0], color=c, lw=1, label=log.name)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("top view")
    ax.legend(fontsize=8)
    series = [
        ("horizontal distance (m)", lambda run: np.linalg.norm(run.drone_p[:, :2] - run.vip_p[:, :2], axis=1), axes[0, 1]),
        ("height above ground (m)", lambda run: run.vip_p[:, 2] - run.drone_p[:, 2], axes[0, 2]),
        ("angle off behind (deg)", _behind_angle, axes[1, 0]),
        ("yaw error to VIP (deg)", _yaw_error, axes[1, 1]),
        ("horizontal jerk (m/s^3)", lambda run: np.append(np.linalg.norm(np.diff(run.drone_a[:, :2], axis=0), axis=1) / np.diff(run.t), np.nan), axes[1, 2]),
    ]
    for label, fn, a in series:
        for log, c in zip(logs, colours):
            a.plot(log.t, fn(log), color=c, lw=0.8, label=log.name)
        a.set_title(label)
        a.set_xlabel("time (s)")
        a.grid(alpha=0.3)
    axes[0, 1].axhline(logs[0].target_distance_m, color="k", ls="--", lw=0.7)
    axes[0, 2].axhline(logs[0].target_height_m, color="k", ls="--", lw=0.7)
    text = "\n".join(
        f"{log.name}: dist RMS {mt['distance_rms_m']:.2f} m, behind RMS {mt['behind_angle_rms_deg']:.0f} deg, "
        f"jerk RMS/peak {mt['jerk_rms_m_s3']:.2f}/{mt['jerk_peak_m_s3']:.1f}, band {100 * mt['in_band_share']:.1f} %, "
        f"in image {100 * mt['vip_in_image_share']:.1f} %"
        for log, mt in zip(logs, metrics))
    fig.suptitle((title + "\n" if title else "") + text, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _behind_angle(log: RunLog) -> np.ndarray:
    return behind_angle_deg(log.drone_p, log.vip_p, log.vip_heading)


def _yaw_error(log: RunLog) -> np.ndarray:
    return yaw_error_deg(log.drone_p, log.vip_p, log.drone_yaw)
