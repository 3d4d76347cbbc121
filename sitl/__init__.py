"""sitl: a PX4-faithful mock autopilot, simulated world, walker and camera.

``from sitl import MockAutopilot, SitlConfig`` runs the mock in-process::

    with MockAutopilot(SitlConfig(speedup=5)) as ap:
        ...  # connect MAVSDK to udpin://0.0.0.0:14540

Imports are lazy so that ``sitl.camera`` or ``sitl.walker`` do not pull in
the MAVLink stack.
"""

from __future__ import annotations

from typing import Any

__all__ = ["MockAutopilot", "SitlConfig", "FaultInjection", "SimulatedVehicle", "TrajectorySetpoint"]


def __getattr__(name: str) -> Any:
    if name in ("MockAutopilot", "SitlConfig"):
        from sitl import autopilot

        return getattr(autopilot, name)
    if name == "FaultInjection":
        from sitl.faults import FaultInjection

        return FaultInjection
    if name in ("SimulatedVehicle", "TrajectorySetpoint"):
        from sitl import simulated_vehicle

        return getattr(simulated_vehicle, name)
    raise AttributeError(f"module 'sitl' has no attribute {name!r}")
