"""A route planned by ``buddydrone plan`` on the bundled OSM map, exported as a QGroundControl ``.plan``,
imported by MAVSDK's QGC importer and flown to the end by real PX4 SITL (home at the route's start),
a ground station connected; every waypoint is passed within 3 m."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import subprocess
import sys
import time

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from flightstack.px4_modes import Px4Mode

pytestmark = pytest.mark.timeout(420)
MISSION_TIMEOUT_S = 240.0  # the flight takes 44 s at PX4's 0.9x real time here; CI once ran past 180 s (cause unseen)

START = (57.1478141, -2.1022926)  # Schoolhill, Aberdeen (on the bundled map)
END = (57.14786, -2.10072)  # ~95 m east along the same street
NAV_WAYPOINT = 16


async def _start_until_in_mission_mode(gcs, mission: MissionRawAsync, action: ActionAsync, timeout_s: float = 40.0) -> None:
    """Start the mission as a pilot in QGC would: again while PX4 says "Switching to Mission is currently
    not available" (once in CI, a moment after the upload: the mode switch is acknowledged, then refused),
    re-arming if PX4's preflight auto-disarm came first.  The ground station's heartbeats tell."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not gcs.snapshot().armed:
            await action.arm()
        await mission.start_mission()
        until = time.monotonic() + 3.0
        while time.monotonic() < until:
            if gcs.snapshot().mode is Px4Mode.MISSION:
                return
            await asyncio.sleep(0.1)
    pytest.fail(f"PX4 did not enter mission mode in {timeout_s:g} s: {gcs.snapshot().mode}")


def _metres(lat_a: float, lon_a: float, lat_b: float, lon_b: float) -> float:
    return math.hypot((lat_a - lat_b) * 111_111.0, (lon_a - lon_b) * 111_111.0 * math.cos(math.radians(lat_a)))


async def test_qgc_plan_from_the_route_planner_is_flown_by_real_px4(px4_factory, tmp_path):
    plan_path = tmp_path / "route.plan"
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "plan", "--from", f"{START[0]},{START[1]}", "--to",
                           f"{END[0]},{END[1]}", "--plan", str(plan_path)],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    plan = json.loads(plan_path.read_text())
    waypoints = [(i["params"][4], i["params"][5]) for i in plan["mission"]["items"] if i["command"] == NAV_WAYPOINT]
    assert len(waypoints) >= 2
    sim, gcs = px4_factory(home=(START[0], START[1], 60.0))
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    closest = [math.inf] * len(waypoints)
    plugins: list = []
    watcher: asyncio.Task | None = None
    try:
        await mavsdk.add_any_connection(sim.ports.api_url)
        system = await mavsdk.first_autopilot(timeout_s=15.0)
        tel, mission, action = TelemetryAsync(system), MissionRawAsync(system), ActionAsync(system)
        plugins = [tel, mission, action]
        async with contextlib.aclosing(tel.subscribe_health()) as healths:
            async for health in healths:
                if health.is_global_position_ok and health.is_home_position_ok and health.is_armable:
                    break
        imported = await mission.import_qgroundcontrol_mission(str(plan_path))
        await mission.upload_mission(imported.mission_items)
        await action.arm()
        await _start_until_in_mission_mode(gcs, mission, action)

        async def watch() -> None:
            async with contextlib.aclosing(tel.subscribe_position()) as positions:
                async for pos in positions:
                    for k, (lat, lon) in enumerate(waypoints):
                        closest[k] = min(closest[k], _metres(pos.latitude_deg, pos.longitude_deg, lat, lon))

        watcher = asyncio.create_task(watch())
        total = len(imported.mission_items)

        last_progress: list = []

        async def progress() -> None:
            async with contextlib.aclosing(mission.subscribe_mission_progress()) as progresses:
                async for p in progresses:
                    last_progress[:] = [(p.current, p.total)]

        # Done when MAVSDK says current == total, or when the ground station heard the last item
        # reached (its own path, the way QGC sees it): either is PX4's word that the mission ended.
        progress_task = asyncio.create_task(progress())
        try:
            deadline = time.monotonic() + MISSION_TIMEOUT_S
            while time.monotonic() < deadline:
                if last_progress and last_progress[0][1] == total and last_progress[0][0] >= total:
                    break
                if any(int(h.fields["seq"]) == total - 1 for h in gcs.messages("MISSION_ITEM_REACHED")):
                    break
                await asyncio.sleep(0.2)
            else:
                pytest.fail(f"the mission did not finish in {MISSION_TIMEOUT_S:g} s: progress {last_progress}, "
                            f"items reached {sorted({int(h.fields['seq']) for h in gcs.messages('MISSION_ITEM_REACHED')})} "
                            f"of {total}, mode {gcs.snapshot().mode}, closest {[round(c, 1) for c in closest]}")
        finally:
            progress_task.cancel()
            await asyncio.gather(progress_task, return_exceptions=True)
        await action.return_to_launch()
    finally:
        # Every subscription ends and every plugin goes before the MAVSDK instance: a callback
        # still live in MAVSDK's thread while mavsdk_destroy runs aborted the process in CI.
        if watcher is not None:
            watcher.cancel()
            await asyncio.gather(watcher, return_exceptions=True)
        for plugin in plugins:
            plugin.destroy()
        mavsdk.destroy()
    print("closest approach to each waypoint (m):", [round(c, 2) for c in closest])
    assert all(c < 3.0 for c in closest), closest
    reached = sorted({int(h.fields["seq"]) for h in gcs.messages("MISSION_ITEM_REACHED")})
    assert reached, "the ground station saw no MISSION_ITEM_REACHED"
