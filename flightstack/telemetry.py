"""Background telemetry: MAVSDK streams folded into one :class:`VehicleState`.

Why a cache: every consumer (offboard session, mission manager, logger)
needs the same facts at different rates.  One task per MAVSDK stream keeps
the latest value and its arrival time; readers take an immutable snapshot
or await a condition, and nothing polls MAVSDK in a busy loop.  Units are
converted here, once (MAVSDK degrees -> radians, percent -> fraction).
"""

from __future__ import annotations

import asyncio
import logging
import math
import statistics
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, replace

from flightstack.state import (
    FlightMode,
    GlobalPosition,
    Health,
    HomePosition,
    LandedState,
    VehicleState,
)

log = logging.getLogger("flightstack.telemetry")

GROUND_SAMPLES = 30  # local positions while landed that make the take-off ground (1 s at PX4's 30 Hz)

#: The rates the cache asks of the autopilot (MAVSDK ``set_rate_*``: SET_MESSAGE_INTERVAL on our link only) for
#: the streams PX4's API link sends faster than anything here reads them: ATTITUDE at 100 Hz, GLOBAL_POSITION_INT
#: at 50 Hz.  Each message is a Python callback through the event loop; at PX4's rates that is 194 a second
#: (simulated), and in walks faster than real time MAVSDK's callback queue overflowed ("Dropping subscription
#: callbacks"; the queue is shared, so a STATUSTEXT may go as well as an attitude).  The 50 Hz loop reads yaw once a tick; the
#: global position serves pre-flight checks, the fence and, on real PX4, the simulated camera's pose (20 Hz: at
#: most 50 ms old).  With these, 114 callbacks a second; LOCAL_POSITION_NED stays at PX4's 30 Hz.
STREAM_RATES_HZ: dict[str, float] = {"attitude_euler": 50.0, "position": 20.0}
RATE_REQUEST_TIMEOUT_S = 3.0  # per stream: MAVSDK's command retries, then the autopilot's default rate stays


@dataclass(frozen=True)
class StatusText:
    """One STATUSTEXT from the autopilot, with its severity name and arrival time."""

    monotonic_s: float
    severity: str
    text: str


class TelemetryCache:
    """Latest value of every stream we use, kept current by background tasks."""

    def __init__(self, status_text_history: int = 50) -> None:
        self._state = VehicleState()
        self._changed = asyncio.Event()
        self._texts: deque[StatusText] = deque(maxlen=status_text_history)
        self._tasks: list[asyncio.Task] = []
        self._ground_downs: deque[float] = deque(maxlen=GROUND_SAMPLES)

    # --- lifecycle -------------------------------------------------------------------------
    def start(self, telemetry) -> None:
        """Subscribe to the MAVSDK telemetry plugin (a ``TelemetryAsync``)."""
        streams: list[tuple[Callable[[], AsyncIterator], Callable[[object], None]]] = [
            (telemetry.subscribe_flight_mode, self._on_flight_mode),
            (telemetry.subscribe_armed, self._on_armed),
            (telemetry.subscribe_in_air, self._on_in_air),
            (telemetry.subscribe_landed_state, self._on_landed_state),
            (telemetry.subscribe_position_velocity_ned, self._on_position_velocity),
            (telemetry.subscribe_position, self._on_global_position),
            (telemetry.subscribe_attitude_euler, self._on_attitude),
            (telemetry.subscribe_battery, self._on_battery),
            (telemetry.subscribe_gps_info, self._on_gps_info),
            (telemetry.subscribe_home, self._on_home),
            (telemetry.subscribe_health, self._on_health),
            (telemetry.subscribe_status_text, self._on_status_text),
        ]
        for subscribe, handler in streams:
            self._tasks.append(asyncio.create_task(self._pump(subscribe, handler), name=f"telemetry-{handler.__name__}"))

    async def request_rates(self, telemetry) -> dict[str, float]:
        """Ask for :data:`STREAM_RATES_HZ`; a stream the autopilot refuses keeps its default (logged, not raised).

        Returns the rates granted.  Why not raise: the cache works at any rate, only its cost changes.
        """
        granted: dict[str, float] = {}
        for stream, rate_hz in STREAM_RATES_HZ.items():
            try:
                await asyncio.wait_for(getattr(telemetry, f"set_rate_{stream}")(rate_hz), RATE_REQUEST_TIMEOUT_S)
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # TelemetryError (denied, unsupported) or no answer in time
                log.warning("the autopilot kept its own rate for %s (asked %g Hz): %s", stream, rate_hz,
                            str(exc) or type(exc).__name__)
            else:
                granted[stream] = rate_hz
        return granted

    async def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks.clear()

    async def _pump(self, subscribe: Callable[[], AsyncIterator], handler: Callable[[object], None]) -> None:
        try:
            async for value in subscribe():
                try:
                    handler(value)
                except Exception:  # one odd message must not end the stream
                    log.exception("telemetry handler %s failed", handler.__name__)
        except asyncio.CancelledError:
            raise
        except Exception:
            log.exception("telemetry stream %s ended", handler.__name__)

    # --- reading -------------------------------------------------------------------------------
    def state(self) -> VehicleState:
        """An immutable snapshot; ``taken_s`` is now."""
        return replace(self._state, taken_s=time.monotonic())

    def status_texts(self, since_s: float = -math.inf) -> list[str]:
        """Texts received since ``since_s`` (monotonic), oldest first, PX4's trailing tabs stripped."""
        return [t.text for t in self._texts if t.monotonic_s >= since_s]

    def status_text_log(self) -> list[StatusText]:
        return list(self._texts)

    async def wait_for(self, predicate: Callable[[VehicleState], bool], timeout_s: float) -> VehicleState | None:
        """The first snapshot satisfying ``predicate`` within ``timeout_s``, else None."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            snap = self.state()
            if predicate(snap):
                return snap
            remaining = deadline - loop.time()
            if remaining <= 0:
                return None
            try:
                await asyncio.wait_for(self._changed.wait(), min(remaining, 0.5))
            except TimeoutError:
                pass

    async def texts_after(self, since_s: float, timeout_s: float = 0.5) -> list[str]:
        """Texts since ``since_s``, waiting up to ``timeout_s`` for the first one.

        PX4 sends the STATUSTEXT explaining a refusal right beside the ACK, so
        an error built the instant the ACK arrives would miss it.
        """
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while not self.status_texts(since_s) and loop.time() < deadline:
            try:
                await asyncio.wait_for(self._changed.wait(), deadline - loop.time())
            except TimeoutError:
                break
        return self.status_texts(since_s)

    async def states(self) -> AsyncIterator[VehicleState]:
        """Every update as a snapshot (the latest one when the reader is slower)."""
        while True:
            await self._changed.wait()
            yield self.state()

    def mark_connected(self, connected: bool) -> None:
        self._update(connected=connected)

    # --- stream handlers ---------------------------------------------------------------------------
    def _update(self, **changes) -> None:
        self._state = replace(self._state, **changes)
        event, self._changed = self._changed, asyncio.Event()
        event.set()

    def _on_flight_mode(self, mode) -> None:
        # MAVSDK reports the flight mode once per HEARTBEAT: this is our heartbeat clock.
        self._update(flight_mode=FlightMode.from_mavsdk(mode), heartbeat_stamp_s=time.monotonic())

    def _on_armed(self, armed) -> None:
        self._update(armed=bool(armed), heartbeat_stamp_s=time.monotonic())

    def _on_in_air(self, in_air) -> None:
        self._update(in_air=bool(in_air))

    def _on_landed_state(self, state) -> None:
        self._update(landed_state=LandedState.from_mavsdk(state))

    def _on_position_velocity(self, pv) -> None:
        p, v = pv.position, pv.velocity
        down = float(p.down_m)
        ground = {}
        if self._state.landed_state == LandedState.ON_GROUND and math.isfinite(down):
            self._ground_downs.append(down)
            ground = {"ground_down_m": float(statistics.median(self._ground_downs)), "ground_source": "take-off ground"}
        self._update(
            position_ned_m=(float(p.north_m), float(p.east_m), down),
            velocity_ned_m_s=(float(v.north_m_s), float(v.east_m_s), float(v.down_m_s)),
            position_stamp_s=time.monotonic(),
            **ground,
        )

    def _on_global_position(self, pos) -> None:
        self._update(global_position=GlobalPosition(
            float(pos.latitude_deg), float(pos.longitude_deg), float(pos.absolute_altitude_m), float(pos.relative_altitude_m)
        ))

    def _on_attitude(self, euler) -> None:
        self._update(
            roll_rad=math.radians(euler.roll_deg), pitch_rad=math.radians(euler.pitch_deg),
            yaw_rad=math.radians(euler.yaw_deg), attitude_stamp_s=time.monotonic(),
        )

    def _on_battery(self, battery) -> None:
        remaining = float(battery.remaining_percent)
        self._update(
            battery_remaining_fraction=remaining / 100.0 if math.isfinite(remaining) else math.nan,
            battery_voltage_v=float(battery.voltage_v),
        )

    def _on_gps_info(self, info) -> None:
        self._update(gps_fix_type=getattr(info.fix_type, "name", str(info.fix_type)), gps_satellites=int(info.num_satellites))

    def _on_home(self, home) -> None:
        changes: dict = {"home": HomePosition(
            float(home.latitude_deg), float(home.longitude_deg), float(home.absolute_altitude_m),
            (float(home.local_north_m), float(home.local_east_m), float(home.local_down_m)),
        )}
        down = float(home.local_down_m)
        if not math.isfinite(self._state.ground_down_m) and math.isfinite(down):
            changes.update(ground_down_m=down, ground_source="home at connect")  # until it is seen landed
        self._update(**changes)

    def _on_health(self, h) -> None:
        self._update(health=Health(
            bool(h.is_local_position_ok), bool(h.is_global_position_ok), bool(h.is_home_position_ok), bool(h.is_armable)
        ))

    def _on_status_text(self, st) -> None:
        text = str(st.text).rstrip("\t \n")
        severity = getattr(st.type, "name", str(st.type))
        self._texts.append(StatusText(time.monotonic(), severity, text))
        log.info("autopilot %s: %s", severity, text)
        self._update()
