"""flightstack: the PX4 link over MAVSDK 4, safe by construction.

The one place where PX4 offboard traps are handled (no stream before
OFFBOARD, a stuttering stream, commands after a pilot took over, NaN in a
setpoint, disagreeing telemetry), so that the rest of buddydrone speaks in
intentions::

    from flightstack import Vehicle

    async with await Vehicle.connect("udpin://0.0.0.0:14540") as vehicle:
        await vehicle.arm()
        await vehicle.takeoff(3.0)
        async with vehicle.offboard() as session:
            await session.set(position_ned_m=(5.0, 0.0, -3.0), yaw_rad=0.0)
            await session.wait_until_reached((5.0, 0.0, -3.0))
        await vehicle.land(wait=True)

See docs/flightstack.md.
"""

from flightstack.errors import (
    CommandRejected,
    ConnectionFailed,
    FlightstackError,
    HealthTimeout,
    InvalidMission,
    MissionTransferError,
    ModeChangeRejected,
    OffboardSessionEnded,
    ParameterError,
    SetpointRejected,
)
from flightstack.link import LinkEvent, LinkEventKind, check_connection_url
from flightstack.mission_items import MissionItem
from flightstack.missions import MissionProgress
from flightstack.offboard import (
    ExitAction,
    OffboardConfig,
    OffboardSession,
    StreamStats,
)
from flightstack.parameters import ParameterReadout, Parameters
from flightstack.setpoints import Geofence, Setpoint
from flightstack.state import (
    FlightMode,
    GlobalPosition,
    Health,
    HomePosition,
    LandedState,
    VehicleState,
)
from flightstack.vehicle import GlobalOrigin, Vehicle

__all__ = [
    "CommandRejected",
    "ConnectionFailed",
    "ExitAction",
    "FlightMode",
    "FlightstackError",
    "Geofence",
    "GlobalOrigin",
    "GlobalPosition",
    "Health",
    "HealthTimeout",
    "HomePosition",
    "InvalidMission",
    "LandedState",
    "LinkEvent",
    "LinkEventKind",
    "MissionTransferError",
    "MissionItem",
    "MissionProgress",
    "ModeChangeRejected",
    "OffboardConfig",
    "OffboardSession",
    "OffboardSessionEnded",
    "ParameterError",
    "ParameterReadout",
    "Parameters",
    "Setpoint",
    "SetpointRejected",
    "StreamStats",
    "Vehicle",
    "VehicleState",
    "check_connection_url",
]
