"""Offboard setpoint stream: rate and interval jitter while the event loop is busy.

A real PX4-faithful mock autopilot and a wire sniffer run in a *separate
process* (so their timestamps do not share our GIL); flightstack streams
position setpoints through unmodified MAVSDK to it, in OFFBOARD, hovering.
For each ``--rates`` value one offboard session runs through three loads,
``--seconds`` each:

* ``idle``      nothing else on the event loop (the baseline);
* ``blocking``  a CPU-heavy pure-Python task runs *on the event loop* every
  100 ms (``--work-ms`` of computation; it blocks the loop, as a careless
  planner would);
* ``threaded``  the same work every 100 ms, sent to a worker thread with
  ``asyncio.to_thread`` (the recommended pattern; it still competes for the GIL).

Reported per rate and load: rate and interval median / p99 / max, measured
on the receiving side (datagrams reaching the autopilot's socket, MAVSDK's
own 20 Hz re-sends included, i.e. what PX4 sees) and on the sending side
(flightstack's send times), plus the longest gap on the wire against PX4's
COM_OF_LOSS_T of 1 s.  JSON and a PNG of the interval distributions go to ``--out``.

    python bench/offboard_stream.py                 # 60 s per load, 50 and 100 Hz (about 7 minutes)
    python bench/offboard_stream.py --seconds 10    # quick look
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import multiprocessing as mp
import socket
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
from tqdm import tqdm

INSTANCE = 50  # ports 14590, 14630, 18620: clear of the test suites (instances 0-3 and 20-39)
MAVSDK_PORT = 15580
LOADS = ("idle", "blocking", "threaded")


# --- autopilot + sniffer process ------------------------------------------------------------
def _autopilot_process(conn, speedup: float) -> None:
    """Run the mock and a relay that timestamps every SET_POSITION_TARGET_LOCAL_NED MAVSDK sends."""
    from pymavlink.dialects.v20 import common as mavlink

    from sitl import MockAutopilot, SitlConfig

    ap = MockAutopilot(SitlConfig(instance=INSTANCE, speedup=speedup)).start()
    mock_addr = ("127.0.0.1", 14580 + INSTANCE)
    mavsdk_addr = ("127.0.0.1", MAVSDK_PORT)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 14540 + INSTANCE))
    sock.settimeout(0.1)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    arrivals: list[float] = []
    stop = threading.Event()

    def relay() -> None:
        nonlocal mavsdk_addr
        while not stop.is_set():
            try:
                data, addr = sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            now = time.monotonic()
            if addr == mock_addr:
                sock.sendto(data, mavsdk_addr)
                continue
            mavsdk_addr = addr
            try:
                for m in parser.parse_buffer(data) or []:
                    if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                        arrivals.append(now)
            except Exception:  # noqa: BLE001, S110 - a garbled datagram is still relayed, just not timed
                pass
            sock.sendto(data, mock_addr)

    thread = threading.Thread(target=relay, daemon=True)
    thread.start()
    conn.send("ready")
    conn.recv()  # "stop"
    stop.set()
    thread.join(2.0)
    snap = ap.snapshot()
    ap.stop()
    conn.send({"arrivals": arrivals, "failsafe": bool(snap.failsafe), "mode": snap.mode.name})


# --- figures --------------------------------------------------------------------------------
def interval_stats(times_s: list[float]) -> dict:
    t = np.asarray(sorted(times_s))
    if len(t) < 3:
        return {"count": len(t), "rate_hz": math.nan, "median_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan}
    d = np.diff(t) * 1000.0
    return {
        "count": len(t),
        "rate_hz": float((len(t) - 1) / (t[-1] - t[0])),
        "median_ms": float(np.median(d)),
        "p99_ms": float(np.percentile(d, 99)),
        "max_ms": float(d.max()),
        "intervals_ms": d,
    }


def busy_work(work_ms: float) -> int:
    """Pure-Python arithmetic for about ``work_ms`` (holds the GIL, like a planner in Python)."""
    end = time.perf_counter() + work_ms / 1000.0
    x = 0
    while time.perf_counter() < end:
        for i in range(2000):
            x = (x * 31 + i) % 1_000_003
    return x


async def load_task(kind: str, work_ms: float, stop: asyncio.Event) -> None:
    loop = asyncio.get_running_loop()
    next_s = loop.time()
    while not stop.is_set():
        next_s += 0.1
        if kind == "blocking":
            busy_work(work_ms)
        elif kind == "threaded":
            await asyncio.to_thread(busy_work, work_ms)
        await asyncio.sleep(max(0.0, next_s - loop.time()))


# --- main -------------------------------------------------------------------------------------
async def run(args) -> dict:
    from flightstack import Geofence, Vehicle

    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_autopilot_process, args=(child, args.speedup), daemon=True)
    proc.start()
    if not parent.poll(30) or parent.recv() != "ready":
        raise SystemExit("the mock autopilot process did not start")
    windows: list[dict] = []
    vehicle = await Vehicle.connect(f"udpin://127.0.0.1:{MAVSDK_PORT}", timeout_s=15.0)
    try:
        await vehicle.arm()
        await vehicle.takeoff(3.0)
        for rate in args.rates:
            async with vehicle.offboard(rate_hz=rate, fence=Geofence(max_horizontal_distance_m=20.0)) as session:
                for load in args.loads:
                    stop = asyncio.Event()
                    task = asyncio.create_task(load_task(load, args.work_ms, stop))
                    t0 = time.monotonic()
                    with tqdm(total=int(args.seconds), desc=f"{rate:g} Hz, {load}", unit="s", leave=False) as bar:
                        while (elapsed := time.monotonic() - t0) < args.seconds:
                            await asyncio.sleep(min(1.0, args.seconds - elapsed))
                            bar.n = int(time.monotonic() - t0)
                            bar.refresh()
                    t1 = time.monotonic()
                    stop.set()
                    await task
                    sent = [s for s in session.send_times_s if t0 <= s < t1]
                    windows.append({"rate_hz": rate, "load": load, "t0": t0, "t1": t1, "sender": interval_stats(sent),
                                    "active": session.active})
            await asyncio.sleep(1.0)
        await vehicle.land(wait=False)
    finally:
        await vehicle.close()
        parent.send("stop")
        result = parent.recv() if parent.poll(10) else {"arrivals": [], "failsafe": None, "mode": "?"}
        proc.join(5)
    arrivals = result["arrivals"]
    for w in windows:
        w["receiver"] = interval_stats([a for a in arrivals if w["t0"] <= a < w["t1"]])
    return {"windows": windows, "failsafe_at_end": result["failsafe"], "mode_at_end": result["mode"]}


def report(result: dict, args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"\noffboard stream over MAVSDK to the mock autopilot, {args.seconds:g} s per load, "
          f"load = {args.work_ms:g} ms of Python work every 100 ms")
    print(f"{'rate':>6} {'load':>9} | {'wire Hz':>8} {'median':>7} {'p99':>7} {'max':>7} | "
          f"{'sent Hz':>8} {'median':>7} {'p99':>7} {'max':>7} | p99 vs idle")
    idle_p99 = {}
    for w in result["windows"]:
        r, s = w["receiver"], w["sender"]
        if w["load"] == "idle":
            idle_p99[w["rate_hz"]] = r["p99_ms"]
        ratio = r["p99_ms"] / idle_p99.get(w["rate_hz"], math.nan)
        print(f"{w['rate_hz']:>5g}  {w['load']:>9} | {r['rate_hz']:8.1f} {r['median_ms']:6.2f}ms {r['p99_ms']:6.2f}ms "
              f"{r['max_ms']:6.1f}ms | {s['rate_hz']:8.1f} {s['median_ms']:6.2f}ms {s['p99_ms']:6.2f}ms "
              f"{s['max_ms']:6.1f}ms | x{ratio:.2f}")
    worst = max((w["receiver"]["max_ms"] for w in result["windows"]), default=math.nan)
    print(f"longest gap on the wire: {worst:.1f} ms (PX4 COM_OF_LOSS_T = 1000 ms); "
          f"failsafe at end: {result['failsafe_at_end']}; sessions stayed active: "
          f"{all(w['active'] for w in result['windows'])}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates = sorted({w["rate_hz"] for w in result["windows"]})
    fig, axes = plt.subplots(1, len(rates), figsize=(6 * len(rates), 4), squeeze=False)
    for ax, rate in zip(axes[0], rates):
        for w in (w for w in result["windows"] if w["rate_hz"] == rate):
            d = w["receiver"].get("intervals_ms")
            if d is not None and len(d):
                ax.plot(np.sort(d), np.linspace(0, 1, len(d)), label=w["load"])
        ax.axvline(1000.0 / rate, color="grey", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_xlabel("interval between setpoints at the autopilot [ms]")
        ax.set_ylabel("fraction of intervals")
        ax.set_title(f"{rate:g} Hz stream")
        ax.legend()
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "offboard_stream.png", dpi=110)
    plt.close(fig)

    def clean(stats: dict) -> dict:
        return {k: v for k, v in stats.items() if k != "intervals_ms"}

    payload = {
        "seconds_per_load": args.seconds, "work_ms": args.work_ms, "speedup": args.speedup,
        "failsafe_at_end": result["failsafe_at_end"],
        "windows": [{"rate_hz": w["rate_hz"], "load": w["load"], "receiver": clean(w["receiver"]),
                     "sender": clean(w["sender"]), "session_active": w["active"]} for w in result["windows"]],
    }
    (out / "offboard_stream.json").write_text(json.dumps(payload, indent=2))
    print(f"wrote {out / 'offboard_stream.json'} and {out / 'offboard_stream.png'}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=60.0, help="wall seconds measured per rate and load")
    parser.add_argument("--rates", type=float, nargs="+", default=[50.0, 100.0], help="stream rates in Hz")
    parser.add_argument("--loads", nargs="+", choices=LOADS, default=list(LOADS))
    parser.add_argument("--work-ms", type=float, default=30.0, help="CPU work per 100 ms period")
    parser.add_argument("--speedup", type=float, default=1.0, help="mock autopilot speed factor")
    parser.add_argument("--out", default="bench/out", help="folder for JSON and PNG")
    args = parser.parse_args(argv)
    if not (args.seconds > 1 and all(2 < r <= 500 for r in args.rates) and 0 <= args.work_ms < 100):
        parser.error("need --seconds > 1, rates in (2, 500] Hz and 0 <= --work-ms < 100")
    import logging

    logging.basicConfig(level=logging.WARNING)
    result = asyncio.run(run(args))
    report(result, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
