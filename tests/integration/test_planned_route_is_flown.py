"""A route planned by ``buddydrone plan`` on the bundled OSM map, exported as a QGroundControl
``.plan``, imported by MAVSDK's own QGC importer, uploaded to the mock PX4 and flown to the end."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import subprocess
import sys

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from sitl import MockAutopilot, SitlConfig

START = (57.1478141, -2.1022926)  # Schoolhill, Aberdeen (on the bundled map)
END = (57.14786, -2.10072)  # ~95 m east along the same street


async def _wait(agen, predicate, timeout_s: float):
    async def inner():
        async with contextlib.aclosing(agen) as values:  # the subscription ends here, not at garbage collection
            async for value in values:
                if predicate(value):
                    return value
    return await asyncio.wait_for(inner(), timeout_s)


@pytest.mark.timeout(240)
async def test_qgc_plan_from_the_route_planner_flies_on_the_mock(tmp_path):
    plan_path = tmp_path / "route.plan"
    proc = subprocess.run(
        [sys.executable, "-m", "mission.cli", "plan", "--from", f"{START[0]},{START[1]}", "--to", f"{END[0]},{END[1]}",
         "--plan", str(plan_path)],
        capture_output=True, text=True, timeout=120, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    plan = json.loads(plan_path.read_text())
    n_items = len(plan["mission"]["items"])
    assert n_items >= 3

    ap = MockAutopilot(SitlConfig(speedup=8.0, home=(START[0], START[1], 60.0), estimator_noise_m=0.0)).start()
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    plugins: list = []
    try:
        await mavsdk.add_any_connection("udpin://0.0.0.0:14540")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        tel, mission, action = TelemetryAsync(system), MissionRawAsync(system), ActionAsync(system)
        plugins = [tel, mission, action]
        await _wait(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable, 30)
        imported = await mission.import_qgroundcontrol_mission(str(plan_path))
        assert len(imported.mission_items) == n_items
        await mission.upload_mission(imported.mission_items)
        await action.arm()
        await mission.start_mission()
        await _wait(mission.subscribe_mission_progress(), lambda p: p.total == n_items and p.current >= n_items - 1, 180)
        await asyncio.sleep(0.5)
        finished = await mission.is_mission_finished()
        position = await tel.position()
    finally:
        for plugin in plugins:  # plugins before the instance they live in
            plugin.destroy()
        mavsdk.destroy()
        ap.stop()
    assert finished
    metres_from_end = math.hypot((position.latitude_deg - END[0]) * 111_111.0,
                                 (position.longitude_deg - END[1]) * 111_111.0 * math.cos(math.radians(END[0])))
    assert metres_from_end < 6.0  # the end of the route (the destination is snapped onto the street)
