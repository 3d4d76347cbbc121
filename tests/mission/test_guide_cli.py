"""``buddydrone guide`` against the mock autopilot over its MAVSDK URL, the VIP walking the route with a
phone that sends FOLLOW_TARGET (real MAVLink/UDP both ways, real MAVSDK, the real manager and follower).

Wall-clock time: the mock runs at real speed, as PX4 does.  The short walk (~95 m along Schoolhill) takes
about two minutes with take-off and landing.
"""

from __future__ import annotations

import json
import threading

import pytest

from flightstack.px4_modes import Px4Mode
from mission.cli import main
from mission.osm_map import load_walk_graph
from mission.routing import RoutePlanner
from sitl import MockAutopilot, SitlConfig
from sitl.ground_station import GroundStation
from sitl.route_target_sender import RouteTargetSender

START = (57.1478141, -2.1022926)  # Schoolhill, Aberdeen (on the bundled map)
END = (57.14786, -2.10072)  # ~95 m east along the same street
INSTANCE = 49  # clear of the other suites' mock instances
VIP_PORT = 14649


def _route_points() -> list[tuple[float, float]]:
    route = RoutePlanner(load_walk_graph()).route(START, END)
    return list(zip(route.latitudes_deg, route.longitudes_deg))


def _guide(tmp_path, *extra: str) -> int:
    return main(["guide", "--connect", f"udpin://0.0.0.0:{14540 + INSTANCE}", "--to", f"{END[0]},{END[1]}",
                 "--vip", f"udpin://0.0.0.0:{VIP_PORT}", "--out", str(tmp_path / "out"), *extra])


def test_bad_arguments_and_a_silent_vip_are_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["guide", "--connect", "udpin://0.0.0.0:14540", "--to", "91,0"])
    assert "latitude" in capsys.readouterr().err
    assert main(["guide", "--connect", "tcp:nowhere", "--to", f"{END[0]},{END[1]}"]) == 2
    assert "error:" in capsys.readouterr().err
    with MockAutopilot(SitlConfig(instance=INSTANCE, home=(START[0], START[1], 60.0))) as ap:
        code = _guide(tmp_path, "--first-fix-timeout-s", "2")
        assert code == 4
        err = capsys.readouterr().err
        assert "no FOLLOW_TARGET" in err and "Traceback" not in err
        assert not ap.snapshot().armed  # nothing flew


def test_a_vip_far_from_the_start_is_refused_before_take_off(tmp_path, capsys):
    far = RouteTargetSender([(START[0] + 0.001, START[1]), (START[0] + 0.0011, START[1])], VIP_PORT, walk_when=lambda: False)
    with MockAutopilot(SitlConfig(instance=INSTANCE, home=(START[0], START[1], 60.0))) as ap:
        far.start()
        try:
            code = _guide(tmp_path, "--from", f"{START[0]},{START[1]}")
        finally:
            far.stop()
        assert code == 4
        assert "from the start" in capsys.readouterr().err
        assert not ap.snapshot().armed


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_guide_walks_the_vip_to_the_destination_and_lands(tmp_path, capsys):
    with MockAutopilot(SitlConfig(instance=INSTANCE, home=(START[0], START[1], 60.0))) as ap:
        gcs = GroundStation(ap.config.gcs_local_port, target_system=ap.config.system_id).start()
        vip = RouteTargetSender(_route_points(), VIP_PORT, walk_when=lambda: ap.snapshot().mode == Px4Mode.OFFBOARD)
        vip.start()
        try:
            code = _guide(tmp_path, "--from", f"{START[0]},{START[1]}")
        finally:
            vip.stop()
            gcs.close()
        end = ap.snapshot()
    out = capsys.readouterr().out
    print(out[-3000:])
    report = json.loads((tmp_path / "out" / "walk.json").read_text())
    assert code == 0, out[-2000:]
    assert report["arrived"] and report["end_state"] == "done"
    path = [t["to"] for t in report["transitions"]]
    for state in ("takeoff", "acquire", "guide", "arrive", "land", "done"):
        assert state in path, path
    assert path.index("guide") < path.index("arrive") < path.index("land")
    assert report["walked_m"] > 80.0
    assert report["in_band_share"] > 0.9, report["in_band_share"]
    assert any("arrived" in c["text"].lower() for c in report["cues"])
    assert report["fence"]["px4"]["GF_MAX_HOR_DIST"] > report["fence"]["radius_m"]
    assert not end.armed and end.position_ned_m[2] > -0.5  # landed and disarmed
    assert (tmp_path / "out" / "walk.png").stat().st_size > 10_000


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_a_ground_station_taking_over_ends_the_walk_without_fighting_it(tmp_path, capsys):
    with MockAutopilot(SitlConfig(instance=INSTANCE, home=(START[0], START[1], 60.0))) as ap:
        gcs = GroundStation(ap.config.gcs_local_port, target_system=ap.config.system_id).start()
        vip = RouteTargetSender(_route_points(), VIP_PORT, walk_when=lambda: ap.snapshot().mode == Px4Mode.OFFBOARD)
        taken = threading.Event()

        def take_over() -> None:  # 8 s into the following, the operator switches to Hold (Position mode's LOITER)
            while not vip.stop_event.is_set():
                if vip.walking_since is not None:
                    vip.stop_event.wait(8.0)
                    gcs.set_mode(4, 3)  # AUTO.LOITER: Hold
                    taken.set()
                    return
                vip.stop_event.wait(0.2)

        watcher = threading.Thread(target=take_over, daemon=True)
        vip.start()
        watcher.start()
        try:
            code = _guide(tmp_path)
        finally:
            vip.stop()
            gcs.close()
        end = ap.snapshot()
    report = json.loads((tmp_path / "out" / "walk.json").read_text())
    assert taken.is_set()
    assert code == 1 and report["end_state"] == "taken_over", report["transitions"][-3:]
    assert end.mode == Px4Mode.LOITER and end.armed  # left to the ground station: nothing switched it back
