"""Flies the square with the gRPC MAVSDK-Python (``mavsdk<4``, ``from mavsdk import System``).

Run by ``test_mavsdk_grpc.py`` with the interpreter of a separate virtualenv,
because the two MAVSDK generations cannot share one environment.  Prints one
JSON line with what it saw; exit code 0 on success.
"""

import asyncio
import json
import math
import sys

from mavsdk import System
from mavsdk.offboard import PositionNedYaw
from mavsdk.telemetry import FlightMode


async def wait_for(agen, predicate, timeout_s):
    async def inner():
        async for value in agen:
            if predicate(value):
                return value
    return await asyncio.wait_for(inner(), timeout_s)


async def main(port: int) -> dict:
    drone = System(port=50051 + port - 14540)
    await drone.connect(system_address=f"udpin://0.0.0.0:{port}")
    await wait_for(drone.core.connection_state(), lambda s: s.is_connected, 30)
    info = {"autopilot_seen": True}
    await wait_for(drone.telemetry.health(), lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable, 60)
    info["health_ok"] = True
    await drone.action.arm()
    await drone.action.takeoff()
    takeoff_alt = await drone.action.get_takeoff_altitude()
    await wait_for(drone.telemetry.position(), lambda p: p.relative_altitude_m > 0.9 * takeoff_alt, 60)
    pv = await wait_for(drone.telemetry.position_velocity_ned(), lambda _: True, 5)
    down = pv.position.down_m
    await drone.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, down, 0.0))
    await drone.offboard.start()
    await wait_for(drone.telemetry.flight_mode(), lambda m: m == FlightMode.OFFBOARD, 10)
    corners = []
    for north, east in [(10.0, 0.0), (10.0, 10.0), (0.0, 10.0), (0.0, 0.0)]:
        await drone.offboard.set_position_ned(PositionNedYaw(north, east, down, 0.0))
        pv = await wait_for(
            drone.telemetry.position_velocity_ned(),
            lambda p, north=north, east=east: math.hypot(p.position.north_m - north, p.position.east_m - east) < 0.5, 60,
        )
        corners.append([pv.position.north_m, pv.position.east_m])
    info["corners"] = corners
    await drone.offboard.stop()
    mode = await wait_for(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, 10)
    info["mode_after_stop"] = str(mode)
    await drone.action.land()
    await wait_for(drone.telemetry.armed(), lambda a: not a, 120)
    info["disarmed"] = True
    info["takeoff_altitude_m"] = takeoff_alt
    return info


if __name__ == "__main__":
    result = asyncio.run(main(int(sys.argv[1]) if len(sys.argv) > 1 else 14540))
    print(json.dumps(result))
