"""``flightstack.Vehicle``: one PX4 vehicle over MAVSDK 4 (``mavsdk.asyncio``).

Why a facade: the rest of buddydrone speaks in intentions (take off, go
here, hold, land) and never in MAVLink.  Every action here is *verified* in
telemetry, because PX4's first COMMAND_ACK to a mode change is always
ACCEPTED and MAVSDK reports that one; a refusal therefore shows up only as
"the mode did not change" plus a STATUSTEXT, and both end up in a typed
exception.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
import weakref
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, replace
from typing import Self, TypedDict

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.exceptions import MavsdkError

from flightstack.errors import CommandRejected, HealthTimeout, ModeChangeRejected
from flightstack.link import LinkEvent, LinkMonitor, discover_autopilot
from flightstack.missions import Missions
from flightstack.offboard import ExitAction, OffboardConfig, OffboardSession
from flightstack.parameters import Parameters
from flightstack.setpoints import Geofence, Setpoint
from flightstack.state import FlightMode, VehicleState
from flightstack.telemetry import TelemetryCache

log = logging.getLogger("flightstack.vehicle")


@dataclass(frozen=True)
class GlobalOrigin:
    """WGS84 position of the local NED frame's origin (PX4's EKF origin); altitude AMSL."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float


class _OffboardChanges(TypedDict, total=False):
    """The :class:`OffboardConfig` fields :meth:`Vehicle.offboard`'s keywords override."""

    fence: Geofence
    exit_action: ExitAction
    rate_hz: float


def _result_name(exc: BaseException) -> str | None:
    result = getattr(exc, "result", None)
    return getattr(result, "name", None) if result is not None else None


#: seconds between setting MIS_TAKEOFF_ALT and the take-off command (see :meth:`Vehicle.takeoff`)
TAKEOFF_PARAM_SETTLE_S = 0.5


class Vehicle:
    """A connected PX4 vehicle; create with ``await Vehicle.connect(url)``.

    Use as ``async with await Vehicle.connect(...) as vehicle:`` or call
    :meth:`close`.  ``vehicle.state()`` is the latest :class:`VehicleState`,
    ``vehicle.missions`` the mission capability, ``vehicle.params`` the
    autopilot's parameters, ``vehicle.offboard()`` an
    offboard session, ``vehicle.link_events()`` link lost/restored events.
    """

    def __init__(self, mavsdk: Mavsdk, system, *, link_loss_timeout_s: float, mode_timeout_s: float) -> None:
        self._mavsdk = mavsdk
        self.system = system
        self.mode_timeout_s = mode_timeout_s
        self._telemetry = TelemetryAsync(system)
        self._action = ActionAsync(system)
        self._mission_raw = MissionRawAsync(system)
        self._param = ParamAsync(system)
        self.params = Parameters(self._param)
        self._cache = TelemetryCache()
        self.link = LinkMonitor(self._cache, link_loss_timeout_s)
        self.missions = Missions(self._mission_raw, self._cache, self._change_mode)
        self._closed = False
        self._sessions: weakref.WeakSet[OffboardSession] = weakref.WeakSet()

    # --- connection ---------------------------------------------------------------------------
    @classmethod
    async def connect(cls, url: str = "udpin://0.0.0.0:14540", timeout_s: float = 10.0, *,
                      wait_healthy: bool = True, health_timeout_s: float = 30.0,
                      link_loss_timeout_s: float = 1.5, mode_timeout_s: float = 4.0,
                      ground_station: bool = False) -> Vehicle:
        """Connect, discover the autopilot and (by default) wait until it can fly.

        ``url``: MAVSDK connection URL (``udpin://0.0.0.0:14540`` for PX4 SITL,
        ``serial:///dev/ttyUSB0:57600`` for a telemetry radio).  We identify as
        a companion computer unless ``ground_station``.  Raises
        :class:`ConnectionFailed` or :class:`HealthTimeout` (naming what is missing).
        """
        kind = ComponentType.GROUND_STATION if ground_station else ComponentType.COMPANION_COMPUTER
        mavsdk = Mavsdk(Configuration.create_with_component_type(kind))
        try:
            system = await discover_autopilot(mavsdk, url, timeout_s)
            vehicle = cls(mavsdk, system, link_loss_timeout_s=link_loss_timeout_s, mode_timeout_s=mode_timeout_s)
        except BaseException:
            mavsdk.destroy()
            raise
        vehicle._cache.start(vehicle._telemetry)
        vehicle._cache.mark_connected(True)
        vehicle.link.start()
        try:
            await vehicle._cache.request_rates(vehicle._telemetry)
            if wait_healthy:
                await vehicle.wait_until_healthy(health_timeout_s)
        except BaseException:
            await vehicle.close()
            raise
        return vehicle

    async def close(self) -> None:
        """Stop background tasks and release MAVSDK (the vehicle keeps doing what it does)."""
        if self._closed:
            return
        self._closed = True
        for session in list(self._sessions):
            await session.abort("vehicle closed")  # no stream may outlive the MAVSDK instance
        await self.link.stop()
        await self._cache.stop()
        await self.params.drain()  # a parameter request still in MAVSDK's thread must end first
        for plugin in (self._telemetry, self._action, self._mission_raw, self._param):
            try:
                plugin.destroy()
            except Exception:  # destroying twice or after a lost system must not hide the real error
                log.debug("plugin destroy failed", exc_info=True)
        self._mavsdk.destroy()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # --- telemetry -----------------------------------------------------------------------------
    def state(self) -> VehicleState:
        """The latest telemetry snapshot (see :attr:`VehicleState.age_s`)."""
        return self._cache.state()

    def states(self) -> AsyncIterator[VehicleState]:
        """Snapshots as telemetry arrives (a slow reader gets the newest)."""
        return self._cache.states()

    async def wait_for(self, predicate: Callable[[VehicleState], bool], timeout_s: float) -> VehicleState | None:
        return await self._cache.wait_for(predicate, timeout_s)

    def status_texts(self, since_s: float = -math.inf) -> list[str]:
        """STATUSTEXTs received since a :func:`time.monotonic` time."""
        return self._cache.status_texts(since_s)

    def link_events(self) -> AsyncIterator[LinkEvent]:
        """Link lost (no HEARTBEAT for ``link_loss_timeout_s``) and restored events."""
        return self.link.events()

    async def wait_until_healthy(self, timeout_s: float = 30.0, require_armable: bool = True) -> VehicleState:
        """Until local and global position, home (reported and received) and the pre-arm checks are ready; else :class:`HealthTimeout`."""
        state = await self._cache.wait_for(lambda s: not s.not_ready(require_armable), timeout_s)
        if state is None:
            missing = self.state().not_ready(require_armable)
            raise HealthTimeout(f"vehicle not ready after {timeout_s:g} s: missing {', '.join(missing)}",
                                missing, status_texts=self.status_texts()[-5:])
        return state

    async def gps_global_origin(self, timeout_s: float = 5.0) -> GlobalOrigin:
        """The local frame's origin; MAVSDK asks PX4 with MAV_CMD_REQUEST_MESSAGE(49).

        PX4 sends GPS_GLOBAL_ORIGIN only when it changes, so a client that
        connects later must request it.
        """
        try:
            origin = await asyncio.wait_for(self._telemetry.get_gps_global_origin(), timeout_s)
        except (TimeoutError, MavsdkError) as exc:
            raise CommandRejected("the autopilot did not report its GPS global origin", result=_result_name(exc),
                                  status_texts=self.status_texts()[-5:]) from exc
        return GlobalOrigin(float(origin.latitude_deg), float(origin.longitude_deg), float(origin.altitude_m))

    # --- actions -------------------------------------------------------------------------------
    async def _command(self, label: str, call: Callable[[], Awaitable[object]]) -> float:
        since = time.monotonic()
        try:
            await call()
        except MavsdkError as exc:
            texts = await self._cache.texts_after(since - 0.2)
            raise CommandRejected(f"{label} refused", result=_result_name(exc), status_texts=texts) from exc
        return since

    def _texts_after(self, since_s: float) -> list[str]:
        return self._cache.status_texts(since_s - 0.2)

    async def _change_mode(self, label: str, call: Callable[[], Awaitable[object]], target: FlightMode,
                           accept: Callable[[VehicleState], bool] | None = None) -> VehicleState:
        """Send, then prove the mode change in telemetry (MAVSDK only sees PX4's first ACK)."""
        since = await self._command(label, call)
        ok = accept or (lambda s: s.flight_mode == target)
        state = await self._cache.wait_for(ok, self.mode_timeout_s)
        if state is None:
            texts = await self._cache.texts_after(since - 0.2)
            actual = self.state().flight_mode
            raise ModeChangeRejected(f"{label}: mode stayed {actual.value}", expected=target.value, actual=actual.value,
                                     status_texts=texts)
        return state

    async def arm(self) -> None:
        """Arm (PX4 refuses until the pre-arm checks pass; the reason comes with the error)."""
        since = await self._command("arm", self._action.arm)
        if await self._cache.wait_for(lambda s: s.armed, self.mode_timeout_s) is None:
            raise CommandRejected("arm acknowledged but the vehicle is not armed", status_texts=self._texts_after(since))

    async def disarm(self) -> None:
        since = await self._command("disarm", self._action.disarm)
        if await self._cache.wait_for(lambda s: not s.armed, self.mode_timeout_s) is None:
            raise CommandRejected("disarm acknowledged but the vehicle is still armed", status_texts=self._texts_after(since))

    async def takeoff(self, altitude_m: float = 2.5, *, wait: bool = True, timeout_s: float = 60.0) -> VehicleState:
        """Take off to ``altitude_m`` (PX4 parameter MIS_TAKEOFF_ALT) and, by default, wait for it.

        The wait reads the height above the take-off ground (:attr:`VehicleState.height_m`), not the
        relative altitude: that is GPS altitude minus home's, and on real PX4 it read 2.7 m while the
        vehicle was 0.77 m up, so ``takeoff(3.0)`` returned during the climb.
        """
        if not (isinstance(altitude_m, (int, float)) and math.isfinite(altitude_m) and 0.5 <= altitude_m <= 100.0):
            raise CommandRejected(f"takeoff altitude must be within [0.5, 100] m, got {altitude_m!r}")
        if not self.state().armed:
            raise CommandRejected("takeoff needs an armed vehicle: call arm() first")
        await self._command("set takeoff altitude", lambda: self._action.set_takeoff_altitude(float(altitude_m)))
        # PX4's navigator takes MIS_TAKEOFF_ALT on its next parameter update, not when the set is acknowledged:
        # a take-off sent at once flew the old value ("Using default takeoff altitude: 2.5 m" after 5.3 was set,
        # in CI and here, ending at 2.2 m).  Half a second is many navigator cycles.
        await asyncio.sleep(TAKEOFF_PARAM_SETTLE_S)
        state = await self._change_mode(
            "takeoff", self._action.takeoff, FlightMode.TAKEOFF,
            accept=lambda s: s.flight_mode == FlightMode.TAKEOFF or (s.in_air and s.flight_mode == FlightMode.HOLD),
        )
        if not wait:
            return state
        target_m = altitude_m - max(0.3, 0.1 * altitude_m)

        def climbed(s: VehicleState) -> bool:
            height = s.height_m if math.isfinite(s.height_m) else s.global_position.relative_altitude_m
            return height >= target_m or not s.armed

        reached = await self._cache.wait_for(climbed, timeout_s)
        if reached is None or not reached.armed:
            raise CommandRejected(f"takeoff did not reach {altitude_m:g} m within {timeout_s:g} s",
                                  status_texts=self.status_texts()[-5:])
        return reached

    async def land(self, *, wait: bool = False, timeout_s: float = 120.0) -> VehicleState:
        """Land where the vehicle is; with ``wait``, until PX4 has auto-disarmed on the ground."""
        state = await self._change_mode("land", self._action.land, FlightMode.LAND,
                                        accept=lambda s: s.flight_mode == FlightMode.LAND or not s.armed)
        if wait:
            done = await self._cache.wait_for(lambda s: not s.armed, timeout_s)
            if done is None:
                raise CommandRejected(f"still armed {timeout_s:g} s after land", status_texts=self.status_texts()[-5:])
            return done
        return state

    async def return_to_launch(self) -> VehicleState:
        return await self._change_mode("return to launch", self._action.return_to_launch, FlightMode.RETURN_TO_LAUNCH)

    async def hold(self) -> VehicleState:
        """Hover in place (PX4 AUTO.LOITER)."""
        return await self._change_mode("hold", self._action.hold, FlightMode.HOLD)

    # --- offboard ------------------------------------------------------------------------------
    def offboard(self, config: OffboardConfig | None = None, *, fence: Geofence | None = None,
                 exit_action: ExitAction | str | None = None, rate_hz: float | None = None,
                 initial: Setpoint | None = None) -> OffboardSession:
        """An offboard session for ``async with``; see :mod:`flightstack.offboard`.

        ``initial`` is the first streamed setpoint (default: hold the current
        position and heading); ``exit_action`` ``"hold"`` (default) or ``"land"``.
        """
        cfg = config or OffboardConfig()
        changes: _OffboardChanges = {}
        if fence is not None:
            changes["fence"] = fence
        if exit_action is not None:
            changes["exit_action"] = ExitAction(exit_action) if isinstance(exit_action, str) else exit_action
        if rate_hz is not None:
            changes["rate_hz"] = rate_hz
        if changes:
            cfg = replace(cfg, **changes)
        session = OffboardSession(self.system, self._action, self._cache, self.link, cfg, initial)
        self._sessions.add(session)
        return session
