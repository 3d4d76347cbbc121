"""Every way out of a flight leaves the vehicle holding or landed, and says which.

Why one module: ``buddydrone follow`` and ``buddydrone guide`` end on errors,
Ctrl-C, a lost target or a lost link; each way out must leave a flying vehicle
in Hold (or in whatever a pilot, the GCS or a PX4 failsafe chose) and tell the
user in one line.  Written once, both commands say the same thing.
"""

from __future__ import annotations

from flightstack import FlightMode, FlightstackError, Vehicle

__all__ = ["leave_holding"]

_SAFE_MODES = (FlightMode.HOLD, FlightMode.LAND, FlightMode.RETURN_TO_LAUNCH)


async def leave_holding(vehicle: Vehicle) -> str:
    """Leave a flying vehicle holding (never in OFFBOARD with nobody streaming); returns the line printed."""
    state = vehicle.state()
    if not (state.armed and state.in_air):
        return _say(f"vehicle on the ground ({'armed' if state.armed else 'disarmed'})")
    if state.flight_mode not in _SAFE_MODES and state.flight_mode != FlightMode.OFFBOARD:
        return _say(f"vehicle in {state.flight_mode.value}, chosen by the pilot, GCS or failsafe: left to it")
    if state.flight_mode == FlightMode.OFFBOARD:  # our session is gone: never leave OFFBOARD to the loss failsafe
        try:
            state = await vehicle.hold()
        except FlightstackError as exc:
            return _say(f"could not switch to Hold ({exc}): PX4's offboard-loss failsafe takes over")
    return _say(f"vehicle left in {state.flight_mode.value}, {state.height_m:.1f} m above the take-off ground")


def _say(line: str) -> str:
    print(line, flush=True)
    return line
