"""Missions of shared MissionItem dataclasses: upload, download, start, progress, clear."""

from __future__ import annotations

import asyncio
import math

import pytest

from flightstack import FlightMode, InvalidMission, MissionItem, Vehicle
from flightstack.px4_modes import Px4Mode

pytestmark = pytest.mark.timeout(150)


def _square(lat: float, lon: float, side_m: float = 15.0, alt_m: float = 5.0) -> list[MissionItem]:
    d_lat = side_m / 111_111.0
    d_lon = side_m / (111_111.0 * math.cos(math.radians(lat)))
    return [
        MissionItem.takeoff(0, lat, lon, alt_m),
        MissionItem.waypoint(1, lat + d_lat, lon, alt_m),
        MissionItem.waypoint(2, lat + d_lat, lon + d_lon, alt_m),
        MissionItem.waypoint(3, lat, lon + d_lon, alt_m),
        MissionItem.return_to_launch(4),
    ]


async def test_upload_download_fly_with_progress_then_clear(sitl):
    ap, instance = sitl(speedup=8.0)
    vehicle = await Vehicle.connect(f"udpin://0.0.0.0:{14540 + instance}", timeout_s=10.0)
    try:
        home = vehicle.state().home
        items = _square(home.latitude_deg, home.longitude_deg)
        await vehicle.missions.upload(items)
        downloaded = await vehicle.missions.download()
        key = lambda i: (i.seq, i.frame, i.command, i.x, i.y, round(i.z, 3))
        assert [key(i) for i in downloaded] == [key(i) for i in items]
        assert all(isinstance(i, MissionItem) for i in downloaded)

        await vehicle.arm()
        await vehicle.missions.start()
        assert ap.snapshot().mode == Px4Mode.MISSION
        seen = []

        async def follow():
            async for progress in vehicle.missions.progress():
                seen.append(progress)

        await asyncio.wait_for(follow(), 120.0)
        currents = [p.current for p in seen]
        assert currents == sorted(currents) and currents[-1] >= 3 and seen[-1].finished
        assert all(p.total == len(items) for p in seen)
        rtl = await vehicle.wait_for(lambda s: s.flight_mode == FlightMode.RETURN_TO_LAUNCH, 30.0)
        assert rtl is not None
        await vehicle.land(wait=True)

        await vehicle.missions.clear()
        assert await vehicle.missions.download() == []
    finally:
        await vehicle.close()


async def test_a_malformed_mission_is_refused_before_upload(sitl):
    _ap, instance = sitl(speedup=5.0)
    vehicle = await Vehicle.connect(f"udpin://0.0.0.0:{14540 + instance}", timeout_s=10.0)
    try:
        home = vehicle.state().home
        items = _square(home.latitude_deg, home.longitude_deg)
        with pytest.raises(InvalidMission, match="seq"):
            await vehicle.missions.upload([items[0], items[2]])
        assert await vehicle.missions.download() == []  # nothing reached the vehicle
    finally:
        await vehicle.close()
