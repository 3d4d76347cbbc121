"""``buddydrone follow``: a drop-in alternative to PX4's Follow-Me.

It listens for FOLLOW_TARGET (the message QGroundControl's and MAVSDK's follow-me
send) on its own MAVLink endpoint, which answers the sender as PX4 would
(``flightstack.follow_me_peer``: HEARTBEAT in AUTO.FOLLOW_TARGET, so those senders
send at all; their Hold request pauses the following, a Follow-Me request resumes
it), takes off if the vehicle is on the ground, and flies the follower (band target, MPC, Ruckig) through a
``flightstack`` offboard session at 50 Hz.  Target lost for ``--lost-timeout-s``
-> Hold and report; Ctrl-C -> Hold.  At the end it prints the figures PX4
Follow-Me is judged on (distance, height, behind angle, yaw error, jerk),
computed from telemetry and the target fixes.  The setpoint stream stays
within the autopilot's own limits (MPC_XY_VEL_MAX, MPC_ACC_HOR, MPC_JERK_AUTO
..., read from it over the parameter protocol).

Why the height is measured from the ground the drone took off from (flightstack's
``VehicleState.ground_down_m``: its landed position; home if it was already flying) and not from the target's altitude:
a phone's GPS altitude wanders by metres, and PX4 Follow-Me's frozen height
reference is one of its measured failures; the VIP walks on that ground.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import signal
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mission.cli import UserError

if TYPE_CHECKING:
    from controllers.smoothing import MotionLimits

log = logging.getLogger("controllers.follow")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", default="udpin://0.0.0.0:14540", help="vehicle MAVSDK URL (default udpin://0.0.0.0:14540)")
    parser.add_argument("--target", default="udpin://0.0.0.0:14560", help="where FOLLOW_TARGET arrives (default udpin://0.0.0.0:14560; "
                        "udpout://PHONE:14550 calls a sender that listens, as QGroundControl does)")
    parser.add_argument("--distance-m", type=float, default=None, help="horizontal distance to the target (default: the camera band's best point)")
    parser.add_argument("--height-m", type=float, default=None, help="height above the target's ground (default: the camera band's best point)")
    parser.add_argument("--angle-deg", type=float, default=180.0, help="position around the target, PX4 FLW_TGT_FA convention: 180 = behind (default)")
    parser.add_argument("--takeoff-altitude-m", type=float, default=3.0, help="take-off altitude if on the ground (default 3)")
    parser.add_argument("--lost-timeout-s", type=float, default=6.0, help="target silent this long after the follower reports it lost -> Hold (default 6)")
    parser.add_argument("--first-fix-timeout-s", type=float, default=30.0, help="wait this long for the first FOLLOW_TARGET (default 30)")
    parser.add_argument("--duration-s", type=float, default=None, help="stop following (Hold) after this many seconds")
    parser.add_argument("--report", default=None, metavar="FILE.json", help="also write the figures as JSON")
    parser.add_argument("--target-sysid", type=int, default=1,
                        help="MAVLink system id the target endpoint answers the sender with, as a vehicle (default 1, PX4's)")


def _check(args: argparse.Namespace) -> None:
    for name, lo, hi in (("distance_m", 1.0, 10.0), ("height_m", 1.0, 30.0), ("takeoff_altitude_m", 1.0, 30.0),
                         ("lost_timeout_s", 0.5, 120.0), ("first_fix_timeout_s", 0.5, 600.0), ("duration_s", 1.0, 86400.0)):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and lo <= value <= hi):
            raise UserError(f"--{name.replace('_', '-')} must be within [{lo:g}, {hi:g}], got {value}", 2)
    if not 1 <= args.target_sysid <= 254:
        raise UserError(f"--target-sysid must be within [1, 254], got {args.target_sysid}", 2)
    if not (math.isfinite(args.angle_deg) and -360.0 <= args.angle_deg <= 360.0):
        raise UserError(f"--angle-deg must be within [-360, 360], got {args.angle_deg}", 2)
    from flightstack.follow_target import to_pymavlink_url

    try:
        to_pymavlink_url(args.target)
    except ValueError as exc:
        raise UserError(f"--target: {exc}", 2) from exc


def run(args: argparse.Namespace) -> int:
    from flightstack.mavsdk_logs import route_mavsdk_logs

    _check(args)
    route_mavsdk_logs()
    try:
        return asyncio.run(_follow(args))
    except KeyboardInterrupt:
        return 130


def _figures(rows: list[tuple], target_d: float, target_h: float, period_s: float = 0.02) -> dict[str, float]:
    """PX4 Follow-Me's figures from (t, drone p, drone yaw, setpoint v, target p, target heading,
    following) samples; those not following (held at the sender's request) are left out.

    Positions come from telemetry (the autopilot's estimate) and the target's
    filtered fixes; the jerk is that of the commanded motion, the second
    difference of the velocity setpoints (differentiating an estimated position
    three times measures the estimator, not the flight; the acceleration
    setpoints also carry the drag feed-forward, which is thrust, not motion).
    """
    from controllers.follow_quality import behind_angle_deg, yaw_error_deg

    following = np.array([r[6] for r in rows], dtype=bool)
    if following.sum() < 10:
        return {}
    sv = np.array([r[3] for r in rows])
    # consecutive rows are consecutive 20 ms steps of the setpoint stream (its own clock); the jerk
    # is taken over the whole stream, then kept where all three of its samples were following
    jerk = np.linalg.norm(np.diff(sv[:, :2], n=2, axis=0), axis=1) / period_s**2
    jerk = jerk[following[:-2] & following[1:-1] & following[2:]]
    rows = [r for r, f in zip(rows, following) if f]
    t = np.array([r[0] for r in rows])
    dp = np.array([r[1] for r in rows])
    yaw = np.array([r[2] for r in rows])
    vp = np.array([r[4] for r in rows])
    head = np.array([r[5] for r in rows])
    dist = np.linalg.norm(dp[:, :2] - vp[:, :2], axis=1)
    height = vp[:, 2] - dp[:, 2]
    ang = behind_angle_deg(dp, vp, head)
    yaw_err = yaw_error_deg(dp, vp, yaw)
    return {
        "samples": len(t), "duration_s": float(t[-1] - t[0]),
        "distance_rms_m": float(np.sqrt(np.mean((dist - target_d) ** 2))), "distance_min_m": float(dist.min()),
        "distance_max_m": float(dist.max()), "height_rms_m": float(np.sqrt(np.mean((height - target_h) ** 2))),
        "behind_angle_rms_deg": float(np.sqrt(np.mean(ang**2))), "behind_angle_max_deg": float(ang.max()),
        "yaw_error_rms_deg": float(np.sqrt(np.mean(yaw_err**2))), "yaw_error_max_deg": float(yaw_err.max()),
        "setpoint_jerk_rms_m_s3": float(np.sqrt(np.mean(jerk**2))) if jerk.size else math.nan,
        "setpoint_jerk_peak_m_s3": float(jerk.max()) if jerk.size else math.nan,
    }


async def _autopilot_limits(vehicle) -> tuple[MotionLimits, dict[str, float]]:
    """The stream's limits from the autopilot's own parameters (see controllers.autopilot_limits)."""
    from controllers.autopilot_limits import read_autopilot_limits

    try:
        limits, values, failures = await read_autopilot_limits(vehicle)
    except ValueError as exc:
        raise UserError(f"the autopilot's motion limits are unusable: {exc}", 5) from exc
    if failures:
        print(f"could not read {', '.join(f'{n} ({why})' for n, why in failures.items())} from the autopilot: "
              "using PX4's defaults for them", flush=True)
    print("autopilot limits: " + ", ".join(f"{n} {v:g}" for n, v in values.items()), flush=True)
    return limits, values


async def _follow(args: argparse.Namespace) -> int:
    from controllers.autopilot_limits import with_autopilot_gains
    from controllers.follower import (
        STOP,
        VIP_LOST,
        Follower,
        FollowerConfig,
    )
    from flightstack import FlightstackError, Vehicle
    from flightstack.follow_me_peer import FOLLOW, HOLD, FollowMePeerConfig
    from flightstack.follow_target import FollowTargetReceiver
    from flightstack.local_frame import LocalFrame
    from mission.follow_stream import FollowStream
    from mission.ports import WallClock
    from mission.safe_exit import leave_holding

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    try:
        loop.add_signal_handler(signal.SIGINT, stop.set)
        loop.add_signal_handler(signal.SIGTERM, stop.set)
    except (NotImplementedError, RuntimeError):
        pass
    try:
        receiver = FollowTargetReceiver(args.target, FollowMePeerConfig(system_id=args.target_sysid, angle_deg=args.angle_deg))
    except OSError as exc:
        raise UserError(f"cannot listen on {args.target}: {exc}", 3) from exc
    rows: list[tuple] = []
    reason = "stopped"
    try:
        try:
            vehicle = await Vehicle.connect(args.connect, timeout_s=15.0)
        except FlightstackError as exc:
            raise UserError(f"cannot connect to the vehicle at {args.connect}: {exc}", 3) from exc
        try:
            origin = await vehicle.gps_global_origin()
            limits, limit_params = await _autopilot_limits(vehicle)
            frame = LocalFrame(origin.latitude_deg, origin.longitude_deg, origin.altitude_m)
            # wait for the target before flying anywhere
            print(f"waiting for FOLLOW_TARGET on {args.target} ...", flush=True)
            deadline = time.monotonic() + args.first_fix_timeout_s
            pending = []
            while not pending and time.monotonic() < deadline and not stop.is_set():
                await asyncio.sleep(0.1)
                receiver.peer.armed = vehicle.state().armed
                pending = receiver.drain()
            if not pending:
                raise UserError(f"no FOLLOW_TARGET received on {args.target} within {args.first_fix_timeout_s:g} s", 4)
            if not vehicle.state().in_air:
                print(f"taking off to {args.takeoff_altitude_m:g} m", flush=True)
                await vehicle.arm()
                await vehicle.takeoff(args.takeoff_altitude_m)
            # the VIP walks on the ground the drone took off from (flightstack's one definition of height)
            state = vehicle.state()
            ground_down, ground_from = state.ground_down_m, state.ground_source
            if not math.isfinite(ground_down):
                ground_down, ground_from = 0.0, "the local origin"
            cfg = with_autopilot_gains(FollowerConfig(target_distance_m=args.distance_m, target_height_m=args.height_m,
                                                         follow_angle_deg=args.angle_deg), limit_params)
            # building the MPC takes ~1 s of CPU: off the event loop, so telemetry and the link monitor run on
            follower = await asyncio.to_thread(Follower, cfg, limits)
            target_h = follower.target_height_above_head_m + cfg.vip.height_m
            # what a sender reading FLW_TGT_* sees: what is flown
            receiver.peer.config = replace(receiver.peer.config, distance_m=follower.target_distance_m, height_m=target_h,
                                           max_tangential_speed_m_s=cfg.max_speed_xy_m_s)
            print(f"following at {follower.target_distance_m:.2f} m, {target_h:.2f} m high (above {ground_from}, local "
                  f"down {ground_down:+.2f} m), angle {args.angle_deg:g} deg", flush=True)
            clock = WallClock()
            stream = FollowStream(follower, frame, clock)  # the guided walk's tick too
            lost_since = None
            resume_pending = False  # the sender asked to follow again: resume at its next fix
            stream.observe(pending, ground_down, clock.now())
            async with vehicle.offboard() as session:
                tick = 0
                t_start = clock.now()
                while not stop.is_set():
                    t = clock.now()
                    for request in receiver.peer.take_requests():
                        if request == HOLD and follower.state != STOP:
                            print(f"Hold requested by the target's sender at {t:.1f} s: holding position", flush=True)
                            follower.stop(t)
                            resume_pending = False
                        elif request == FOLLOW and follower.state == STOP:
                            resume_pending = True
                    fixes = receiver.drain()
                    if resume_pending and fixes:
                        print(f"Follow-Me requested by the target's sender: following again at {t:.1f} s", flush=True)
                        follower.resume(t)
                        resume_pending = False
                    stream.observe(fixes, ground_down, t)
                    s = vehicle.state()
                    receiver.peer.armed = s.armed
                    sent = await stream.send(session, s, t)
                    est = follower.estimator.estimate(t)
                    if est is not None and sent is not None:
                        sp, kin = sent
                        rows.append((t, kin.position_ned_m.copy(), kin.yaw_rad, sp.velocity_ned_m_s.copy(),
                                     est.position_ned_m.copy(), est.heading_rad, follower.state != STOP))
                    if follower.state == VIP_LOST:
                        lost_since = t if lost_since is None else lost_since
                        if t - lost_since > args.lost_timeout_s:
                            reason = f"target lost for {cfg.vip_lost_after_s + t - lost_since:.1f} s"
                            break
                    else:
                        lost_since = None
                    if args.duration_s is not None and t >= args.duration_s:
                        reason = "duration reached"
                        break
                    tick += 1
                    await clock.sleep_until(t_start + tick / follower.config.setpoint_rate_hz)
            receiver.peer.show_hold()
            print(f"Hold: {reason}", flush=True)
            for e in follower.events:
                if e.kind != "state_change" or "vip_lost" in e.message:
                    print(f"  {e.time_s:7.2f} s {e.kind}: {e.message}")
            figures = _figures(rows, follower.target_distance_m, target_h)
            figures["mpc_statuses"] = dict(follower.mpc_statuses)
            # what the drag feed-forward learnt (1/s; PX4 SIH: 1, real quads ~0.2-0.5)
            figures["drag_coefficient_1_s"] = round(follower.drag.coefficient_1_s, 3)
            figures["autopilot_limits"] = limit_params
            figures["height_reference"] = {"from": ground_from, "down_m": round(ground_down, 3)}
            figures["end_reason"] = reason
            print(json.dumps(figures, indent=2))
            if args.report:
                Path(args.report).write_text(json.dumps(figures, indent=2), encoding="utf-8")
        except FlightstackError as exc:
            await leave_holding(vehicle)
            raise UserError(f"flight stack: {exc}", 5) from exc
        except BaseException:
            await leave_holding(vehicle)
            raise
        finally:
            await vehicle.close()
    finally:
        receiver.close()
    return 0
