"""``buddydrone follow`` over real MAVLink/UDP against the mock autopilot, in wall-clock time,
on PX4 Follow-Me's walk, fed by the senders it will meet in the field.

* ``pymavlink``: a hand-written sender, each fix stamped with its own clock;
* ``mavsdk``: MAVSDK's follow_me plugin (real C++ core), which sends only to a vehicle in
  AUTO.FOLLOW_TARGET, stamps every fix 0 and re-sends the last one every second;
* ``mavsdk, copies fused``: the same sender with the receiver's re-send filter off (the
  receiver as it was before it), the baseline run in the same process.

Run:  .venv/bin/python bench/follow_link_bench.py [--rate HZ] [--estimate-noise-m M] [--out DIR]

About 105 s per flight, three flights.  Prints PX4 Follow-Me's figures for each (from the
mock's ground truth after the first 10 s of walking; the jerk from the command's own report,
as the truth carries no acceleration) beside PX4's measured column for that rate, and writes
``follow_link_bench.json`` and ``follow_link.png`` to ``--out``
(default /tmp/buddydrone-follow-link-bench).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import sys
import tempfile
from pathlib import Path

from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers.follower import FollowerConfig
from flightstack.follow_target import FollowTargetReceiver
from flightstack.local_frame import LocalFrame
from flightstack.mavsdk_logs import route_mavsdk_logs
from mission.cli import follow as follow_cli
from sitl import MockAutopilot, SitlConfig
from sitl.evaluation import (
    PX4_FOLLOW_ME_1HZ,
    PX4_FOLLOW_ME_10HZ,
    follow_metrics,
    log_from_truth,
    plot_runs,
)
from sitl.target_sender import TargetSender
from sitl.walker import px4_followme_walk

INSTANCE, TARGET_PORT = 52, 14652  # clear of the tests' instances and ports
DISTANCE_M = HEIGHT_M = 5.0


def fly(via: str, rate_hz: float, drop_resends: bool, estimate_noise_m: float) -> tuple[dict, object]:
    """One flight of the walk; the figures and the truth's RunLog."""
    legs = px4_followme_walk()
    ap = MockAutopilot(SitlConfig(instance=INSTANCE, estimator_noise_m=estimate_noise_m)).start()
    sender = TargetSender(ap, LocalFrame(*SitlConfig().home), legs, (6.0, 0.0, 0.0), TARGET_PORT, rate_hz=rate_hz, via=via)
    sender.start()
    FollowTargetReceiver.drop_resends = drop_resends
    parser = argparse.ArgumentParser()
    follow_cli.add_arguments(parser)
    args = parser.parse_args([])
    with tempfile.TemporaryDirectory() as tmp:
        args.connect, args.target = f"udpin://0.0.0.0:{14540 + INSTANCE}", f"udpin://0.0.0.0:{TARGET_PORT}"
        args.distance_m, args.height_m, args.duration_s = DISTANCE_M, HEIGHT_M, 100.0
        args.report = str(Path(tmp) / "report.json")
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                rc = follow_cli.run(args)
            report = json.loads(Path(args.report).read_text()) if rc == 0 else {}
        finally:
            FollowTargetReceiver.drop_resends = True
            sender.stop()
            ap.stop()
    if rc != 0 or sender.error is not None:
        raise RuntimeError(f"flight with {via} failed: rc {rc}, sender {sender.error!r}")
    log = log_from_truth(via, [s for s in sender.truth if s.time_s <= 95.0], DISTANCE_M, HEIGHT_M)
    figures = follow_metrics(log, legs, settle_s=10.0, config=FollowerConfig(target_distance_m=DISTANCE_M, target_height_m=HEIGHT_M))
    figures["jerk_rms_m_s3"] = report.get("setpoint_jerk_rms_m_s3", math.nan)
    figures["jerk_peak_m_s3"] = report.get("setpoint_jerk_peak_m_s3", math.nan)
    figures["drag_coefficient_1_s"] = report.get("drag_coefficient_1_s", math.nan)  # learnt (SIH: 1)
    return figures, log


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rate", type=float, default=1.0, help="fixes per second (default 1, as phones send)")
    parser.add_argument("--out", default="/tmp/buddydrone-follow-link-bench")
    parser.add_argument("--estimate-noise-m", type=float, default=SitlConfig().estimator_noise_m,
                        help="the mock's position-estimate wander (std, m; default the mock's, 0: the truth)")
    args = parser.parse_args()
    route_mavsdk_logs()  # the senders' and the command's MAVSDK cores would print every debug line
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    px4 = PX4_FOLLOW_ME_1HZ if args.rate <= 2.0 else PX4_FOLLOW_ME_10HZ
    flights = [("pymavlink", "pymavlink", True), ("mavsdk", "mavsdk", True), ("mavsdk, copies fused", "mavsdk", False)]
    results, logs = {}, []
    for name, via, drop in tqdm(flights, desc="flights (~105 s each)", unit="flight"):
        results[name], log = fly(via, args.rate, drop, args.estimate_noise_m)
        log.name = name
        logs.append(log)
    names = list(results)
    print(f"\nbuddydrone follow over MAVLink, PX4 walk, FOLLOW_TARGET at {args.rate:g} Hz, 5 m / 5 m, the mock's position "
          f"estimate wandering {args.estimate_noise_m:g} m (ground truth after 10 s; PX4 column from px4-facts.md):")
    print(f"{'figure':30s}" + "".join(f"{n:>22s}" for n in names) + f"{'PX4 Follow-Me':>16s}")
    for key in px4:
        print(f"{key:30s}" + "".join(f"{results[n][key]:22.2f}" for n in names) + f"{px4[key]:16.2f}")
    print(f"{'drag_coefficient_1_s (SIH: 1)':30s}" + "".join(f"{results[n]['drag_coefficient_1_s']:22.2f}" for n in names))
    for n in names:
        beaten = [k for k in px4 if (results[n][k] > px4[k] if k == "distance_min_m" else results[n][k] < px4[k])]
        print(f"{n}: beats PX4's {args.rate:g} Hz column on {len(beaten)} of {len(px4)} figures")
    base, new = results["mavsdk, copies fused"], results["mavsdk"]
    print(f"MAVSDK sender, re-sent copies dropped vs fused: distance RMS {new['distance_rms_m']:.2f} vs "
          f"{base['distance_rms_m']:.2f} m ({base['distance_rms_m'] / new['distance_rms_m']:.1f}x), behind angle RMS "
          f"{new['behind_angle_rms_deg']:.1f} vs {base['behind_angle_rms_deg']:.1f} deg")
    (out / "follow_link_bench.json").write_text(json.dumps({"rate_hz": args.rate, "estimate_noise_m": args.estimate_noise_m,
                                                           "figures": results, "px4": px4}, indent=2))
    plot_runs(logs, [results[n] for n in names], str(out / "follow_link.png"),
              title=f"buddydrone follow over MAVLink, FOLLOW_TARGET at {args.rate:g} Hz (mock autopilot, wall clock)")
    print(f"wrote {out / 'follow_link_bench.json'}, {out / 'follow_link.png'}")


if __name__ == "__main__":
    main()
