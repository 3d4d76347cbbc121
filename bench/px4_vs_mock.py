"""The mock's fidelity in figures: one offboard flight on real PX4 SITL and on the mock, side by side.

The flight (``sitl.differential``'s raw client, a ground station on the GCS link, both autopilots at once):
take off to 3 m (MIS_TAKEOFF_ALT), hold, OFFBOARD with 20 Hz position setpoints (type mask 2552) at the hover
point, a 5 m step north, then a 2 m/s north velocity setpoint (type mask 3527), then the stream stops and the
offboard-loss failsafe takes over (COM_OBL_RC_ACT as given; PX4's default 0 gives Return without RC).

Printed for each autopilot, and the ratio mock/PX4 (1.00 = the same; these are the fidelity figures):

* the step: rise time 10-90 %, peak horizontal speed, overshoot, settle time into ``--settle-band``;
* the velocity tracked at the 2 m/s command (mean over the command's last 2 s) and its peak;
* the failsafe delay: last setpoint sent -> the mode change (CURRENT_MODE at 20 Hz) and -> "Failsafe activated".

Everything is measured from LOCAL_POSITION_NED and in each autopilot's own clock (``time_boot_ms``): PX4 SITL
runs in lockstep at ~0.7x real time on this 2-core machine, so wall seconds would make PX4 look 1.4x slower.
PX4 is instance 9, the mock instance 86 by default (instances 80-89 are this module's).

    python bench/px4_vs_mock.py                    # about 50 s
    python bench/px4_vs_mock.py --json fidelity.json
    python bench/px4_vs_mock.py --follow           # and the follower's figures on both (about 5 minutes)
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from flightstack.px4_modes import Px4Mode
from sitl.differential import (
    MASK_POSITION_YAW,
    MASK_VELOCITY,
    PX4_INSTANCE,
    Flight,
    Outcome,
    run_both,
    run_scenario,
    take_off_to_hold,
)

STEP_M = 5.0
VELOCITY_M_S = 2.0
VELOCITY_S = 5.0
STEP_WINDOW_S = 8.0

# (key in Outcome.figures, label, unit) in the order printed
FIGURES = [
    ("step_rise_s", "step 5 m N: rise 10-90 %", "s"),
    ("step_peak_speed_m_s", "step 5 m N: peak speed", "m/s"),
    ("step_overshoot_m", "step 5 m N: overshoot", "m"),
    ("step_settle_s", "step 5 m N: settle into --settle-band", "s"),
    ("step_settle_0.5_s", "step 5 m N: settle into 0.5 m", "s"),
    ("velocity_tracked_m_s", "2 m/s command: speed tracked", "m/s"),
    ("velocity_peak_m_s", "2 m/s command: peak speed", "m/s"),
    ("failsafe_text_delay_s", "last setpoint -> 'Failsafe activated'", "s"),
    ("failsafe_mode_delay_s", "last setpoint -> mode change", "s"),
    ("realtime_factor", "autopilot time / wall time", "x"),
]


# --- the flight ----------------------------------------------------------------------------------------------
def offboard_flight(settle_band_m: float, loss_action: int | None):
    """The scenario: a function of a :class:`Flight` that leaves its figures in ``flight.outcome.figures``."""

    def fly(f: Flight) -> None:
        wall0, boot0 = time.monotonic(), f.client.boot_s
        f.client.set_param("MIS_TAKEOFF_ALT", 3.0)
        if loss_action is not None:
            f.client.set_param_int("COM_OBL_RC_ACT", loss_action)
        if not take_off_to_hold(f, 25.0):
            raise RuntimeError(f"{f.outcome.autopilot}: no Hold above 2 m after the takeoff")
        f.wait_height(2.8, 6.0)
        f.wait(1.0)
        hover = f.client.position()[1:4]
        f.client.stream(MASK_POSITION_YAW, tuple(hover))
        f.wait(0.5)
        f.set_mode("OFFBOARD", Px4Mode.OFFBOARD)
        if not f.wait_mode(Px4Mode.OFFBOARD, 3.0):
            raise RuntimeError(f"{f.outcome.autopilot}: OFFBOARD refused: {f.outcome.acks['OFFBOARD']}")
        f.wait(2.0)
        start = f.client.position()[1:4]
        f.client.stream(MASK_POSITION_YAW, (start[0] + STEP_M, start[1], start[2]))
        step_s = f.mark("step")
        f.wait(STEP_WINDOW_S)
        f.client.stream(MASK_VELOCITY, velocity_ned_m_s=(VELOCITY_M_S, 0.0, 0.0))
        velocity_s = f.mark("velocity")
        f.wait(VELOCITY_S)
        last_s = f.client.stop_stream()
        f.client.wait_for(lambda: f.client.custom_mode() != Px4Mode.OFFBOARD.custom_mode, 5.0)
        f.wait(1.0)
        track = f.client.track(step_s - 1.0)
        f.outcome.figures.update(step_figures(track, step_s, start[0], settle_band_m))
        f.outcome.figures.update(velocity_figures(track, velocity_s))
        f.outcome.figures["failsafe_text_delay_s"] = _delay(last_s, f.text_time("Failsafe activated", last_s))
        f.outcome.figures["failsafe_mode_delay_s"] = _delay(last_s, _mode_left(f, Px4Mode.OFFBOARD, last_s))
        f.outcome.figures["realtime_factor"] = (f.client.boot_s - boot0) / (time.monotonic() - wall0)
        f.outcome.figures["failsafe_mode"] = f.client.custom_mode() or math.nan

    return fly


# --- figures (pure functions of a LOCAL_POSITION_NED track: rows of boot_s, x, y, z, vx, vy, vz) -----------------
def step_figures(track: np.ndarray, step_s: float, start_north_m: float, band_m: float) -> dict[str, float]:
    """Rise 10-90 %, peak horizontal speed, overshoot and settle times of the north step begun at ``step_s``.

    Settle also into 0.5 m: PX4's estimate wanders ±0.2-0.4 m, so into 0.2 m it settles in some runs only.
    """
    rows = track[(track[:, 0] >= step_s) & (track[:, 0] <= step_s + STEP_WINDOW_S)]
    t, north = rows[:, 0] - step_s, rows[:, 1] - start_north_m
    t10, t90 = _first_at_least(t, north, 0.1 * STEP_M), _first_at_least(t, north, 0.9 * STEP_M)
    return {
        "step_rise_s": t90 - t10,
        "step_peak_speed_m_s": float(np.hypot(rows[:, 4], rows[:, 5]).max()),
        "step_overshoot_m": max(0.0, float(north.max()) - STEP_M),
        "step_settle_s": settle_time(t, north - STEP_M, band_m),
        "step_settle_0.5_s": settle_time(t, north - STEP_M, 0.5),
    }


def settle_time(t: np.ndarray, error: np.ndarray, band: float) -> float:
    """The time after which ``|error|`` stays within ``band`` to the end of the window (NaN: still outside at the end)."""
    outside = np.nonzero(np.abs(error) > band)[0]
    if not len(outside):
        return 0.0
    return float(t[outside[-1] + 1]) if outside[-1] < len(t) - 1 else math.nan


def velocity_figures(track: np.ndarray, velocity_s: float) -> dict[str, float]:
    """Mean north speed over the command's last 2 s (what it settles to) and the peak speed."""
    rows = track[(track[:, 0] >= velocity_s) & (track[:, 0] <= velocity_s + VELOCITY_S)]
    tail = rows[rows[:, 0] >= velocity_s + VELOCITY_S - 2.0]
    return {"velocity_tracked_m_s": float(tail[:, 4].mean()) if len(tail) else math.nan,
            "velocity_peak_m_s": float(np.hypot(rows[:, 4], rows[:, 5]).max()) if len(rows) else math.nan}


def _first_at_least(t: np.ndarray, values: np.ndarray, level: float) -> float:
    hits = np.nonzero(values >= level)[0]
    return float(t[hits[0]]) if len(hits) else math.nan


def _mode_left(f: Flight, mode: Px4Mode, since_s: float) -> float | None:
    """The autopilot's time of the first CURRENT_MODE (else HEARTBEAT) that is not ``mode`` after ``since_s``."""
    for kind in ("CURRENT_MODE", "HEARTBEAT"):
        for h in f.client.messages(kind, f.start_wall_s):
            if h.boot_s >= since_s and int(h.fields["custom_mode"]) != mode.custom_mode:
                return h.boot_s
    return None


def _delay(start: float, end: float | None) -> float:
    return math.nan if end is None or not math.isfinite(start) else end - start


# --- output ----------------------------------------------------------------------------------------------------
def ratio(mock: float, px4: float) -> float:
    return mock / px4 if math.isfinite(mock) and math.isfinite(px4) and px4 != 0 else math.nan


def table(px4: Outcome, mock: Outcome) -> str:
    lines = [f"{'figure':<40} {'unit':>4} {'PX4':>8} {'mock':>8} {'mock/PX4':>9}", "-" * 73]
    for key, label, unit in FIGURES:
        p, m = px4.figures.get(key, math.nan), mock.figures.get(key, math.nan)
        lines.append(f"{label:<40} {unit:>4} {_fmt(p):>8} {_fmt(m):>8} {_fmt(ratio(m, p)):>9}")
    modes = [Px4Mode.from_custom_mode(int(o.figures.get("failsafe_mode", 0) or 0)) for o in (px4, mock)]
    lines.append(f"{'failsafe mode':<40} {'':>4} {_name(modes[0]):>8} {_name(modes[1]):>8}")
    return "\n".join(lines)


def report(px4: Outcome, mock: Outcome, settle_band_m: float) -> dict:
    """The figures, their ratios and the mode sequences as JSON-ready data (NaN, "did not happen", as null)."""
    keys = [key for key, _, _ in FIGURES]
    both = {"px4": px4.figures, "mock": mock.figures}
    doc: dict = {name: {k: _json_number(fig.get(k, math.nan)) for k in keys} for name, fig in both.items()}
    ratios = {k: ratio(mock.figures.get(k, math.nan), px4.figures.get(k, math.nan)) for k in keys}
    doc["ratio_mock_over_px4"] = {k: _json_number(v) for k, v in ratios.items()}
    doc["settle_band_m"] = settle_band_m
    doc["modes"] = {"px4": px4.modes, "mock": mock.modes}
    return doc


def _json_number(value: float) -> float | None:
    return round(float(value), 4) if math.isfinite(value) else None


def _fmt(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{value:.2f}"


def _name(mode: Px4Mode | None) -> str:
    return "-" if mode is None else mode.px4_name.removeprefix("AUTO.")


# --- the follower on both ------------------------------------------------------------------------------------------
FOLLOW_FIGURES = [
    ("distance_rms_m", "distance RMS error vs 5 m", "m"),
    ("distance_min_m", "distance min", "m"),
    ("distance_max_m", "distance max", "m"),
    ("height_rms_m", "height RMS error vs 5 m", "m"),
    ("behind_angle_rms_deg", "angle off behind, RMS", "deg"),
    ("behind_angle_max_deg", "angle off behind, max", "deg"),
    ("yaw_error_rms_deg", "yaw error, RMS", "deg"),
    ("yaw_error_max_deg", "yaw error, max", "deg"),
    ("setpoint_jerk_rms_m_s3", "setpoint jerk RMS", "m/s3"),
    ("setpoint_jerk_peak_m_s3", "setpoint jerk peak", "m/s3"),
    ("drag_coefficient_1_s", "drag learnt (SIH: 1)", "1/s"),
]


def follow_on(autopilot: str, instance: int, port: int) -> dict[str, float]:
    """``buddydrone follow`` through PX4 Follow-Me's walk (10 Hz FOLLOW_TARGET, Hold on target loss) on one
    autopilot, a ground station connected to PX4; the command's own report (the same definitions on both)."""
    import contextlib
    import io
    import tempfile

    from flightstack.local_frame import LocalFrame
    from mission.cli import follow as follow_cli
    from sitl import MockAutopilot, SitlConfig
    from sitl.ground_station import GroundStation
    from sitl.px4_sitl import Px4Sitl
    from sitl.target_sender import TargetSender
    from sitl.walker import px4_followme_walk

    parser = argparse.ArgumentParser()
    follow_cli.add_arguments(parser)
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        report_path = Path(tmp) / "follow.json"
        if autopilot == "px4":
            sim = stack.enter_context(Px4Sitl(instance))
            gcs = stack.enter_context(GroundStation(sim.ports.gcs_local_port, sim.ports.system_id))
            origin, source, url = gcs.global_origin(), gcs, sim.ports.api_url
        else:
            ap = MockAutopilot(SitlConfig(instance=instance)).start()
            stack.callback(ap.stop)
            origin, source, url = SitlConfig().home, ap, f"udpin://0.0.0.0:{14540 + instance}"
        sender = TargetSender(source, LocalFrame(*origin), px4_followme_walk(), (6.0, 0.0, 0.0), port, rate_hz=10.0,
                              silent_after_walk=True)
        sender.start()
        stack.callback(sender.stop)
        args = parser.parse_args(["--connect", url, "--target", f"udpin://0.0.0.0:{port}", "--distance-m", "5",
                                  "--height-m", "5", "--lost-timeout-s", "3", "--duration-s", "150",
                                  "--report", str(report_path)])
        with contextlib.redirect_stdout(io.StringIO()):
            rc = follow_cli.run(args)
        if rc != 0 or not report_path.exists():
            raise RuntimeError(f"follow on {autopilot} ended with {rc}")
        return json.loads(report_path.read_text())


def follow_table(px4: dict, mock: dict) -> str:
    from sitl.evaluation import PX4_FOLLOW_ME_10HZ

    lines = [f"{'buddydrone follow, PX4 Follow-Me walk, 10 Hz':<40} {'unit':>4} {'PX4':>8} {'mock':>8} {'mock/PX4':>9}"
             f" {'PX4 Follow-Me':>13}", "-" * 87]
    baseline = {"setpoint_jerk_rms_m_s3": PX4_FOLLOW_ME_10HZ.get("jerk_rms_m_s3"),
                "setpoint_jerk_peak_m_s3": PX4_FOLLOW_ME_10HZ.get("jerk_peak_m_s3")}
    for key, label, unit in FOLLOW_FIGURES:
        p, m = float(px4.get(key, math.nan)), float(mock.get(key, math.nan))
        ref = baseline.get(key, PX4_FOLLOW_ME_10HZ.get(key))
        lines.append(f"{label:<40} {unit:>4} {_fmt(p):>8} {_fmt(m):>8} {_fmt(ratio(m, p)):>9} "
                     f"{_fmt(float(ref)) if ref is not None else '':>13}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mock-instance", type=int, default=86, help="mock instance, 80-89 (default 86)")
    parser.add_argument("--px4-instance", type=int, default=PX4_INSTANCE, help="PX4 SITL instance (default 9)")
    parser.add_argument("--settle-band", type=float, default=0.2,
                        help="settle band of the step in m (default 0.2, as in the SIH traces' SUMMARY.md)")
    parser.add_argument("--loss-action", type=int, default=None, help="COM_OBL_RC_ACT to set (default: PX4's own, 0)")
    parser.add_argument("--sequential", action="store_true", help="fly PX4 and then the mock, not both at once")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the figures and ratios here")
    parser.add_argument("--follow", action="store_true",
                        help="also fly buddydrone follow through PX4 Follow-Me's walk on both, one after the other "
                             "(about 4 more minutes), and print its figures side by side")
    args = parser.parse_args(argv)
    scenario = offboard_flight(args.settle_band, args.loss_action)
    started = time.monotonic()
    if args.sequential:
        px4 = run_scenario(scenario, "px4", args.px4_instance)
        mock = run_scenario(scenario, "mock", args.mock_instance)
    else:
        px4, mock = run_both(scenario, mock_instance=args.mock_instance, px4_instance=args.px4_instance)
    print(f"PX4 SITL (SIH quad, instance {args.px4_instance}) vs mock (instance {args.mock_instance}, speedup 1.0); "
          f"{'sequential' if args.sequential else 'concurrent'}, {time.monotonic() - started:.0f} s wall; "
          f"times in each autopilot's own clock")
    print(table(px4, mock))
    doc = report(px4, mock, args.settle_band)
    if args.follow:
        follow = {"mock": follow_on("mock", args.mock_instance, 14690), "px4": follow_on("px4", args.px4_instance, 14699)}
        print(follow_table(follow["px4"], follow["mock"]))
        doc["follow"] = {name: {k: _json_number(float(f.get(k, math.nan))) for k, _, _ in FOLLOW_FIGURES}
                         for name, f in follow.items()}
    if args.json is not None:
        args.json.write_text(json.dumps(doc, indent=2))
        print(f"figures -> {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
