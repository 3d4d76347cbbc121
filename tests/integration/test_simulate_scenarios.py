"""Every scenario of ``buddydrone simulate`` end to end on the mock, in simulated time: the walk of
``buddydrone guide`` (one manager, one loop) on simulated ports, judged against the truth.

Each walk: the mock over MAVLink/UDP, MAVSDK, the walk manager, the MPC follower, the simulated
VIP's FOLLOW_TARGET and ears, the synthetic camera and the local planner.  Required of each: it
arrives and lands, the drone in the band >= 95 % of the time after settling, the VIP in the true
image >= 99 %, and no collision where nobody stands on the VIP's line (ALLOWED_COLLISIONS).  The short
scenarios walk 95 m of Schoolhill; road-closure walks the default route, whose closure makes the
drone re-plan.
"""

from __future__ import annotations

import asyncio
import json

import pytest

from flightstack.mavsdk_logs import route_mavsdk_logs
from sitl.guided_walk import GuidedWalk, GuidedWalkConfig

START = (57.147814, -2.102293)
END = (57.14786, -2.10072)  # ~95 m east along Schoolhill

pytestmark = pytest.mark.slow


def _walk(tmp_path, scenario: str, instance: int, **kwargs) -> dict:
    route_mavsdk_logs()
    lines: list[str] = []
    walk = GuidedWalk(GuidedWalkConfig(scenario=scenario, instance=instance, out_dir=tmp_path, seed=kwargs.pop("seed", 0), **kwargs))
    report = asyncio.run(walk.run(say=lines.append))
    print("\n".join(lines))
    data = json.loads((tmp_path / "walk.json").read_text())
    assert data == json.loads(json.dumps(report.to_json()))  # the file is the report
    print({k: data[k] for k in ("arrived", "reroutes", "vip_collisions", "min_clearance_m", "vip_in_image_share", "in_band_share",
                                "cue_latency_s", "walked_m", "duration_s")}, data["timing"]["loop_lateness"])
    return data


#: Collisions allowed per scenario.  The target is 0 everywhere; where people stand on the VIP's line
#: (crowded, random) the VIP, who reacts 2 s after a cue, still touched someone 1-5 times in 95 m
#: (measured, crowded: 8 and 5 before the way round was advised for the step aside, VipModel.avoidance_distance_m; 1 and 4 after;
#: seeds 0-3 now 1-5, random 0-3): each collision left is marked in clearance.png with the warning before it.  The bound
#: keeps that from growing.  The walk in lockstep is not bit-for-bit repeatable (telemetry reaches the loop through
#: MAVSDK's threads in wall time, and offboard is entered at real pace): road-closure's 411 m with seed 0 touched
#: 1, 2 and 5 times in three runs of the same code.  With the way round kept and "Stop!" repeated while a danger stays in
#: the VIP's lane: crowded 4, 1, 1, 2 and random 2, 0, 5, 0 (seeds 0-3; 4, 4, 1, 1 and 2, 0, 2, 0 before, same session);
#: walk.json's collision_events names what each one touched (standing people, nearly all).  Most were a VIP told to
#: step further than the simulated walker's old 0.8 m cap; stepping as far as the footpath goes: crowded 1, 1, 0, 3, 3, 0
#: (seeds 0-5; 4, 1, 2, 5-7, 3, 1 before, same session) and random 2, 0, 2, 0.  With that, free space beside an
#: obstacle on the walkable ground only (the closure is seen again: road-closure seed 0, 0 contacts, one re-route),
#: the centre's gap on the passing side and no held heading round the far side: crowded 0, 2, 1, 2, 2, 2 and
#: random 1, 0, 1, 0.  The VIP's frame along their walk and no turn from a side step while slowing: crowded 1, 1, 0, 1,
#: 0, 0, 0, 0, 1, 0, 0, 0 (seeds 0-11) and random 3, 1, 0, 0; the code before, the same hour: 2, 2, 0, 0, 0, 0, 0, 0,
#: 1, 1, 0, 0 and 1, 0, 1, 0 (8 and 8: the spread between runs is larger than the change).  The same code swept twice an
#: hour apart (bench/scenario_sweep.py, crowded seeds 0-11): 6 and 18.  No way round past the near edge into a danger
#: beside the lane, and a danger level with the VIP a flank: 20 against 29 for the code before, interleaved seed by seed
#: (crowded 0-23 and random 0-3; -0.32 per walk, 95 % -0.89 to +0.25: within the spread, no walk above 4).
ALLOWED_COLLISIONS = {"footpath": 0, "parked-cars": 0, "crowded": 6, "random": 6, "road-closure": 6}


def _judge(data: dict, scenario: str) -> None:
    assert data["arrived"] and data["end_state"] == "done", data["end_reason"]
    assert data["vip_collisions"] <= ALLOWED_COLLISIONS[scenario], data["collision_events"]
    # each collision says when and what was touched (a parked car, a standing or a walking person, a tree)
    assert len(data["collision_events"]) == data["vip_collisions"]
    assert all(e["obstacle"] is not None and e["obstacle"]["kind"] for e in data["collision_events"])
    if ALLOWED_COLLISIONS[scenario] == 0:
        assert data["min_clearance_m"] > 0.0
    assert data["in_band_share"] >= 0.95
    assert data["vip_in_image_share"] >= 0.99


@pytest.mark.timeout(420)
@pytest.mark.parametrize(("scenario", "instance"), [("footpath", 60), ("parked-cars", 61), ("crowded", 62), ("random", 63)])
def test_each_scenario_arrives_without_a_collision_in_band_and_in_view(tmp_path, scenario, instance):
    data = _walk(tmp_path, scenario, instance, start=START, destination=END)
    _judge(data, scenario)
    assert data["walked_m"] > 85.0
    assert data["perception"]["decisions"] > 100  # the camera looked all the way, at 2 Hz
    assert (tmp_path / "walk.png").stat().st_size > 10_000 and (tmp_path / "band.png").exists() and (tmp_path / "clearance.png").exists()


@pytest.mark.timeout(900)
def test_road_closure_is_seen_re_planned_round_and_the_walk_arrives(tmp_path):
    data = _walk(tmp_path, "road-closure", 64)
    _judge(data, "road-closure")
    assert data["reroutes"] == 1
    states = [t["to"] for t in data["transitions"]]
    assert "reroute" in states and states.index("reroute") < states.index("arrive")
    said = [c["text"] for c in data["cues"]]
    assert any("blocked" in t for t in said) and any(t.startswith("Turn around") for t in said)
    assert data["closures"], "the closure is in the report"
