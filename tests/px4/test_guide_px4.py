"""``buddydrone guide`` on real PX4 SITL (home at the walk's start, a ground station connected): the VIP's
phone walks the route sending FOLLOW_TARGET; PX4 takes off, follows in OFFBOARD, lands at the destination."""

from __future__ import annotations

import json
import time

from flightstack.px4_modes import Px4Mode
from mission.cli import main
from mission.osm_map import load_walk_graph
from mission.routing import RoutePlanner
from sitl.route_target_sender import RouteTargetSender

START = (57.1478141, -2.1022926)  # Schoolhill, Aberdeen (on the bundled map)
END = (57.14786, -2.10072)  # ~95 m east along the same street


def test_guide_walks_the_vip_to_the_destination_on_real_px4(px4_factory, tmp_path, capsys):
    sim, gcs = px4_factory(home=(START[0], START[1], 60.0))
    route = RoutePlanner(load_walk_graph()).route(START, END)
    port = 14690 + sim.instance
    vip = RouteTargetSender(list(zip(route.latitudes_deg, route.longitudes_deg)), port,
                            walk_when=lambda: gcs.snapshot().mode == Px4Mode.OFFBOARD)
    vip.start()
    try:
        code = main(["guide", "--connect", sim.ports.api_url, "--to", f"{END[0]},{END[1]}", "--from", f"{START[0]},{START[1]}",
                     "--vip", f"udpin://0.0.0.0:{port}", "--out", str(tmp_path / "out")])
    finally:
        vip.stop()
    out = capsys.readouterr().out
    print(out[-3000:])
    report = json.loads((tmp_path / "out" / "walk.json").read_text())
    assert code == 0 and report["arrived"] and report["end_state"] == "done", report["transitions"][-3:]
    assert report["fence"]["px4_state"] == "set"  # PX4's own GF_* accepted the corridor
    assert report["in_band_share"] > 0.9, report["in_band_share"]
    assert report["walked_m"] > 80.0
    # landed and disarmed by PX4 at the destination; the ground station learns it from PX4's 1 Hz HEARTBEAT,
    # which may come up to a second (1.5 s at SITL's 0.7x here) after MAVSDK's telemetry ended the walk
    deadline = time.monotonic() + 3.0
    while gcs.snapshot().armed and time.monotonic() < deadline:
        time.sleep(0.1)
    seen = gcs.snapshot()
    assert not seen.armed, seen
    assert gcs.messages("STATUSTEXT")  # the ground station heard PX4 throughout
