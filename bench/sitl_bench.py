"""How fast the mock autopilot runs: simulated-time factor and CPU per simulated second.

For each ``--speedup`` K the mock runs in this process while a separate
process streams offboard position setpoints at 50 Hz *of simulated time*
(50*K datagrams per wall second), as a companion computer would, after
arming in OFFBOARD.  Reported: the factor actually reached (simulated s per
wall s; K if the CPU keeps up), the CPU seconds this process spent per
simulated second, and the fraction of the wall clock the loop was behind.

    python bench/sitl_bench.py [--seconds 10] [--speedups 1 10 50]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink import mavutil  # noqa: E402

from sitl import MockAutopilot, SitlConfig  # noqa: E402


def _client(speedup: float, seconds: float, ready: mp.Event) -> None:
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:14540", source_system=255, dialect="development")
    conn.wait_heartbeat(timeout=10)
    period = 1.0 / (50.0 * speedup)
    def send() -> None:
        conn.mav.set_position_target_local_ned_send(0, 1, 1, 1, 2552, 0, 0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0)
    # Wait for "ready to arm", then OFFBOARD + arm with the stream running.
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        m = conn.recv_match(type="SYS_STATUS", blocking=True, timeout=0.5)
        if m and m.onboard_control_sensors_health & 268435456:
            break
    t_next = time.monotonic()
    for _ in range(int(0.3 / period) + 5):
        send()
        time.sleep(period)
    conn.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
    conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    ready.set()
    end = time.monotonic() + seconds + 2.0
    t_next = time.monotonic()
    while time.monotonic() < end:
        send()
        while conn.recv_match(blocking=False) is not None:
            pass
        t_next += period
        delay = t_next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            t_next = time.monotonic()
    conn.close()


def run_one(speedup: float, seconds: float) -> dict:
    ap = MockAutopilot(SitlConfig(speedup=speedup)).start()
    ready = mp.Event()
    proc = mp.Process(target=_client, args=(speedup, seconds, ready), daemon=True)
    proc.start()
    try:
        if not ready.wait(60):
            raise RuntimeError("client never armed the mock")
        time.sleep(1.0)
        samples = []
        t_wall0, t_cpu0, t_sim0 = time.monotonic(), time.process_time(), ap.snapshot().time_s
        last_wall, last_sim = t_wall0, t_sim0
        while time.monotonic() - t_wall0 < seconds:
            time.sleep(0.5)
            now, sim = time.monotonic(), ap.snapshot().time_s
            samples.append((sim - last_sim) / (now - last_wall))
            last_wall, last_sim = now, sim
        wall = time.monotonic() - t_wall0
        cpu = time.process_time() - t_cpu0
        sim = ap.snapshot().time_s - t_sim0
        snap = ap.snapshot()
    finally:
        proc.join(timeout=15)
        ap.stop()
    return {
        "speedup_requested": speedup,
        "factor_reached": sim / wall,
        "factor_median_0p5s": statistics.median(samples),
        "factor_p1_0p5s": sorted(samples)[max(0, int(0.01 * len(samples)) - 1)],
        "cpu_s_per_sim_s": cpu / sim,
        "armed_in_offboard": bool(snap.armed and snap.mode.name == "OFFBOARD"),
        "height_m": float(-snap.position_ned_m[2]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=10.0, help="wall seconds measured per speedup")
    parser.add_argument("--speedups", type=float, nargs="+", default=[1.0, 10.0, 50.0])
    args = parser.parse_args()
    print(f"{'speedup':>8} {'reached':>8} {'median':>8} {'p1':>8} {'cpu/sim s':>10}  state")
    for k in args.speedups:
        r = run_one(k, args.seconds)
        state = f"OFFBOARD, armed, {r['height_m']:.1f} m" if r["armed_in_offboard"] else "NOT in offboard"
        print(f"{k:8.1f} {r['factor_reached']:8.2f} {r['factor_median_0p5s']:8.2f} {r['factor_p1_0p5s']:8.2f} {r['cpu_s_per_sim_s']:10.3f}  {state}")


if __name__ == "__main__":
    main()
