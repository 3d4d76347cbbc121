"""``async with vehicle.offboard() as session``: PX4 offboard control that is safe by construction.

Why a session object with its own streaming task: PX4 leaves OFFBOARD
(failsafe, COM_OF_LOSS_T = 1 s by default) as soon as setpoints stop, and a
planner that blocks for a moment must not cause that.  So the session
streams the *latest accepted* setpoint at a fixed rate from its own task,
pre-streams before asking for OFFBOARD (PX4 refuses OFFBOARD without a
stream), proves the mode change in telemetry (MAVSDK reports the first of
PX4's two COMMAND_ACKs, which is always ACCEPTED), and stops commanding the
moment the mode leaves OFFBOARD: a pilot, GCS or failsafe always wins.
On leaving the block it puts the vehicle in Hold (or Land) before it stops
the stream, so there is no gap in which the offboard failsafe could fire.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import math
import time
from collections import deque
from dataclasses import dataclass, field
from enum import Enum
from typing import Self

from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.plugins.offboard import (
    AccelerationNed,
    OffboardError,
    PositionNedYaw,
    VelocityNedYaw,
)

from flightstack.errors import (
    CommandRejected,
    ModeChangeRejected,
    OffboardSessionEnded,
    SetpointRejected,
)
from flightstack.link import LinkEventKind, LinkMonitor
from flightstack.setpoints import (
    Geofence,
    Setpoint,
    check_setpoint,
    make_setpoint,
    velocity_leaves_fence,
)
from flightstack.state import FlightMode
from flightstack.telemetry import TelemetryCache

log = logging.getLogger("flightstack.offboard")


class ExitAction(Enum):
    """What the session leaves the vehicle doing when the block ends."""

    HOLD = "hold"
    LAND = "land"


@dataclass(frozen=True)
class OffboardConfig:
    """Tunables of an offboard session (all durations wall-clock seconds)."""

    # setpoints per second from the session's own task: PX4 needs more than 2 Hz to stay in
    # OFFBOARD; 50 Hz is the follower's Ruckig period, so every new setpoint goes out at once
    rate_hz: float = 50.0
    prestream_s: float = 1.2  # setpoints flow this long before OFFBOARD is requested: recent PX4 wants the signal present for more than 1 s
    # how long telemetry may take to show a mode change: PX4 reports it in its 1 Hz HEARTBEAT, and
    # SITL at 0.7x real time sends that every 1.46 s; 4 s allows for a lost one too
    mode_timeout_s: float = 4.0
    exit_action: ExitAction = ExitAction.HOLD  # leaving the block: Hold where the session ended (LAND: land there)
    # stop commanding when the link monitor declares the link lost, so PX4's own failsafe
    # (COM_OBL_RC_ACT) takes over; False leaves the link-loss policy to the caller
    stop_on_link_loss: bool = True
    # the "hold here" first setpoint needs a local position at most this old, waiting that long
    # for one (PX4 sends LOCAL_POSITION_NED at 30 Hz on the API link: 1 s is 30 missed in a row)
    fresh_position_s: float = 1.0
    fence: Geofence = field(default_factory=Geofence)  # what every setpoint is checked against (flightstack.setpoints)
    keep_send_times: int = 200_000  # send times kept for stats(): 66 min at 50 Hz, a few MB; older ones drop off

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 2.0 < self.rate_hz <= 500.0):
            raise ValueError(f"rate_hz must be within (2, 500] (PX4 needs more than 2 Hz), got {self.rate_hz}")
        if not (math.isfinite(self.prestream_s) and 0.0 <= self.prestream_s <= 10.0):
            raise ValueError(f"prestream_s must be within [0, 10], got {self.prestream_s}")
        if not (math.isfinite(self.mode_timeout_s) and self.mode_timeout_s > 0):
            raise ValueError(f"mode_timeout_s must be positive, got {self.mode_timeout_s}")
        if not (math.isfinite(self.fresh_position_s) and self.fresh_position_s > 0):
            raise ValueError(f"fresh_position_s must be positive, got {self.fresh_position_s}")


@dataclass(frozen=True)
class StreamStats:
    """Sender-side timing of the setpoint stream (intervals between sends, milliseconds)."""

    sent: int
    duration_s: float
    rate_hz: float
    interval_median_ms: float
    interval_p99_ms: float
    interval_max_ms: float


def stream_stats(send_times_s: list[float]) -> StreamStats:
    """Rate and interval jitter from monotonic send times."""
    if len(send_times_s) < 2:
        return StreamStats(len(send_times_s), 0.0, math.nan, math.nan, math.nan, math.nan)
    intervals = sorted(b - a for a, b in itertools.pairwise(send_times_s))
    duration = send_times_s[-1] - send_times_s[0]

    def pct(q: float) -> float:
        return intervals[min(len(intervals) - 1, round(q * (len(intervals) - 1)))] * 1000.0

    return StreamStats(len(send_times_s), duration, (len(send_times_s) - 1) / duration if duration > 0 else math.nan,
                       pct(0.5), pct(0.99), intervals[-1] * 1000.0)


async def send_setpoint(offboard, sp: Setpoint) -> None:
    """One setpoint through MAVSDK's offboard setters (degrees at this edge only)."""
    yaw_deg = math.degrees(sp.yaw_rad) if sp.yaw_rad is not None else 0.0
    kind = sp.kind
    # sp.kind names exactly the parts that are set, so each branch's parts are not None
    pos, vel, acc = sp.position_ned_m, sp.velocity_ned_m_s, sp.acceleration_ned_m_s2
    if kind == "position":
        assert pos is not None
        await offboard.set_position_ned(PositionNedYaw(*pos, yaw_deg))
    elif kind == "velocity":
        assert vel is not None
        await offboard.set_velocity_ned(VelocityNedYaw(*vel, yaw_deg))
    elif kind == "acceleration":
        assert acc is not None
        await offboard.set_acceleration_ned(AccelerationNed(*acc))
    elif kind == "position+velocity":
        assert pos is not None and vel is not None
        await offboard.set_position_velocity_ned(PositionNedYaw(*pos, yaw_deg), VelocityNedYaw(*vel, yaw_deg))
    elif kind == "position+velocity+acceleration":
        assert pos is not None and vel is not None and acc is not None
        await offboard.set_position_velocity_acceleration_ned(
            PositionNedYaw(*pos, yaw_deg), VelocityNedYaw(*vel, yaw_deg), AccelerationNed(*acc))
    else:  # make_setpoint never lets one through, but never send garbage
        raise SetpointRejected(f"unsupported setpoint kind {kind}")


class OffboardSession:
    """A running offboard session; get one from :meth:`flightstack.Vehicle.offboard`.

    ``await session.set(position_ned_m=..., yaw_rad=...)`` replaces the
    streamed setpoint (or raises :class:`SetpointRejected` and keeps the old
    one); after the session ended, ``set`` raises :class:`OffboardSessionEnded`.
    """

    def __init__(self, system, action, cache: TelemetryCache, link: LinkMonitor | None,
                 config: OffboardConfig, initial: Setpoint | None = None) -> None:
        self._system = system
        self._offboard: OffboardAsync | None = None
        self._action = action
        self._cache = cache
        self._link = link
        self.config = config
        self._initial = initial
        self._latest: Setpoint | None = None
        self._last_yaw_rad = 0.0
        self._stream_task: asyncio.Task | None = None
        self._link_task: asyncio.Task | None = None
        self._in_offboard = False  # telemetry has shown OFFBOARD since start
        self._closing = False
        self._ended = asyncio.Event()
        self.end_reason: str | None = None
        self.send_times_s: deque[float] = deque(maxlen=config.keep_send_times)
        self.refused: list[str] = []
        self.fence_guard_trips = 0

    # --- public --------------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        """True while the session still commands the vehicle."""
        return not self._ended.is_set()

    @property
    def setpoint(self) -> Setpoint | None:
        """The setpoint being streamed now."""
        return self._latest

    async def set(self, position_ned_m=None, velocity_ned_m_s=None, acceleration_ned_m_s2=None,
                  yaw_rad: float | None = None) -> Setpoint:
        """Validate and stream a new setpoint (NED metres, m/s, m/s^2, radians).

        Refused setpoints raise :class:`SetpointRejected`, are recorded in
        :attr:`refused` and never reach the wire; the previous one keeps flying.
        """
        if self._ended.is_set():
            raise OffboardSessionEnded(self.end_reason or "session closed")
        try:
            sp = make_setpoint(position_ned_m, velocity_ned_m_s, acceleration_ned_m_s2, yaw_rad)
            state = self._cache.state()
            check_setpoint(sp, self.config.fence, state.fence_reference_ned_m, state.position_ned_m)
        except SetpointRejected as exc:
            self.refused.append(exc.reason)
            log.warning("%s", exc)
            raise
        if sp.yaw_rad is None:
            sp = Setpoint(sp.position_ned_m, sp.velocity_ned_m_s, sp.acceleration_ned_m_s2, self._last_yaw_rad)
        else:
            self._last_yaw_rad = sp.yaw_rad
        self._latest = sp
        return sp

    async def wait_until_reached(self, position_ned_m, tolerance_m: float = 0.5, timeout_s: float = 30.0) -> bool:
        """Wait until the vehicle is within ``tolerance_m`` of a point; False on timeout.

        Raises :class:`OffboardSessionEnded` if the session ends meanwhile.
        """
        target = tuple(float(v) for v in position_ned_m)

        def reached(s) -> bool:
            return (not self.active) or math.dist(s.position_ned_m, target) <= tolerance_m

        state = await self._cache.wait_for(reached, timeout_s)
        if not self.active:
            raise OffboardSessionEnded(self.end_reason or "session closed")
        return state is not None

    async def wait_ended(self, timeout_s: float | None = None) -> str | None:
        """Wait until the session stops commanding; returns the reason (None on timeout)."""
        try:
            await asyncio.wait_for(self._ended.wait(), timeout_s)
        except TimeoutError:
            return None
        return self.end_reason

    async def abort(self, reason: str) -> None:
        """End the session from outside the block (e.g. the vehicle is closing): Hold first, then stop."""
        if self.active:
            try:
                await self._leave_safely()
            except Exception as exc:  # a message for the user, the traceback for debugging
                log.error("could not leave offboard cleanly (%s): %s", reason, exc)
                log.debug("leaving offboard failed", exc_info=True)
        await self._end(self.end_reason or reason)

    async def stop_commanding(self, reason: str) -> None:
        """Stop streaming at once and command nothing more: a pilot, the GCS or PX4's failsafe has the vehicle.

        Unlike :meth:`abort` no Hold is requested: switching modes on top of a take-over
        would fight whoever took over."""
        self._stop_commanding(reason)
        await self._end(self.end_reason or reason)

    def stats(self) -> StreamStats:
        return stream_stats(list(self.send_times_s))

    # --- lifecycle -------------------------------------------------------------------------------
    async def __aenter__(self) -> Self:
        try:
            initial = await self._initial_setpoint()
            await self.set(initial.position_ned_m, initial.velocity_ned_m_s, initial.acceleration_ned_m_s2,
                           initial.yaw_rad)
        except BaseException:
            await self._end("offboard could not start")  # never a half-built session for close() to "leave"
            raise
        started_s = time.monotonic()
        # A plugin of our own: destroying it is the only way to end MAVSDK's 20 Hz re-send of the
        # last setpoint without a mode command (which would override a pilot who took over).
        self._offboard = OffboardAsync(self._system)
        self._stream_task = asyncio.create_task(self._stream(), name="flightstack-offboard-stream")
        try:
            await asyncio.sleep(self.config.prestream_s)
            self._raise_if_ended()
            try:
                await self._offboard.start()
            except OffboardError as exc:
                raise CommandRejected("PX4 refused offboard", result=exc.result.name,
                                      status_texts=self._cache.status_texts(started_s)) from exc
            seen = await self._cache.wait_for(lambda s: s.flight_mode == FlightMode.OFFBOARD or not self.active,
                                              self.config.mode_timeout_s)
            self._raise_if_ended()
            if seen is None:
                mode = self._cache.state().flight_mode
                raise ModeChangeRejected("the mode never became OFFBOARD", expected="OFFBOARD", actual=mode.value,
                                         status_texts=self._cache.status_texts(started_s))
        except BaseException:
            await self._end("offboard could not start")
            raise
        self._in_offboard = True
        if self._link is not None and self.config.stop_on_link_loss:
            self._link_task = asyncio.create_task(self._watch_link(), name="flightstack-offboard-link")
        log.info("offboard active, streaming at %g Hz", self.config.rate_hz)
        return self

    async def __aexit__(self, exc_type, exc, tb) -> bool:
        try:
            if self.active:
                await self._leave_safely()
        except Exception as leave_error:
            if exc is None:
                raise
            log.error("could not leave offboard cleanly while handling %r: %s", exc, leave_error)
            log.debug("leaving offboard failed", exc_info=True)
        finally:
            await self._end(self.end_reason or "session closed")
            if self._link_task is not None:
                self._link_task.cancel()
                await asyncio.gather(self._link_task, return_exceptions=True)
        return False

    # --- internals ------------------------------------------------------------------------------
    async def _initial_setpoint(self) -> Setpoint:
        """``initial``, or "hold here, keep heading" from a position at most ``fresh_position_s`` old.

        Why wait instead of reading one snapshot: telemetry reaches the cache
        through the event loop, so right after the caller blocked it (building
        a solver, loading a model) the snapshot is as old as the block even
        though PX4 streams on, and the callbacks that refresh it are queued
        behind the check.  Real PX4 with a ground station connected showed
        exactly that (``buddydrone follow``: 4 of 4 refused).  A position that
        stays stale for ``fresh_position_s`` after the loop runs again is a
        real loss and is refused.
        """
        state = self._cache.state()
        if not state.armed:
            raise CommandRejected("offboard needs an armed vehicle: arm and take off first")
        if self._link is not None and self._link.lost:
            raise CommandRejected("the link to the autopilot is lost: not starting offboard")
        if self._initial is not None:
            return self._initial
        limit_s = self.config.fresh_position_s
        fresh = await self._cache.wait_for(lambda s: s.age_s() <= limit_s, limit_s)
        if fresh is None:
            age = self._cache.state().age_s()
            raise CommandRejected(f"no fresh local position (the last is {age:.1f} s old): "
                                  "cannot hold the current position in offboard")
        yaw = fresh.yaw_rad if math.isfinite(fresh.yaw_rad) else 0.0
        return Setpoint(position_ned_m=fresh.position_ned_m, yaw_rad=yaw)

    def _raise_if_ended(self) -> None:
        if self._ended.is_set():
            raise OffboardSessionEnded(self.end_reason or "session closed")

    async def _leave_safely(self) -> None:
        """Hold (or land) while still streaming, then stop: no gap for the failsafe.

        A session that never streamed (it failed before its plugin existed)
        commanded nothing, so it leaves the vehicle as it was.
        """
        if self._offboard is None:
            await self._end(self.end_reason or "session never started streaming")
            return
        self._closing = True
        since = time.monotonic()
        if self.config.exit_action is ExitAction.LAND:
            target, label = FlightMode.LAND, "land"
            call = self._action.land
        else:
            target, label = FlightMode.HOLD, "hold"
            call = self._offboard.stop  # switches to Hold and ends MAVSDK's own 20 Hz re-send
        try:
            await call()
        except Exception as exc:
            raise CommandRejected(f"could not {label} when leaving offboard", result=getattr(getattr(exc, "result", None), "name", None),
                                  status_texts=self._cache.status_texts(since)) from exc
        seen = await self._cache.wait_for(lambda s: s.flight_mode != FlightMode.OFFBOARD, self.config.mode_timeout_s)
        if seen is None:
            await self._end("left the session, but the mode stayed OFFBOARD: PX4's offboard failsafe takes over")
            raise ModeChangeRejected(f"{label} was not accepted on leaving offboard", expected=target.value,
                                     actual="OFFBOARD", status_texts=self._cache.status_texts(since))
        await self._end(f"session closed, vehicle in {seen.flight_mode.value}")

    async def _end(self, reason: str) -> None:
        if not self._ended.is_set():
            self.end_reason = reason
            self._ended.set()
            log.info("offboard session ended: %s", reason)
        task, self._stream_task = self._stream_task, None
        if task is not None and task is not asyncio.current_task():
            # Let the stream finish its send in flight (a MAVSDK call in an executor thread
            # cannot be cancelled), then release the plugin.
            done, _ = await asyncio.wait({task}, timeout=1.0)
            if not done:
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
        self._release_plugin()

    def _release_plugin(self) -> None:
        plugin, self._offboard = self._offboard, None
        if plugin is not None:
            plugin.destroy()

    def _stop_commanding(self, reason: str) -> None:
        """From the stream task: end without awaiting ourselves."""
        if not self._ended.is_set():
            self.end_reason = reason
            self._ended.set()
            log.warning("offboard session stopped commanding: %s", reason)

    async def _watch_link(self) -> None:
        link = self._link
        assert link is not None  # started only with a link monitor
        queue = link.on_change()
        try:
            while self.active:
                event = await queue.get()
                if event.kind is LinkEventKind.LOST:
                    self._stop_commanding(f"link lost ({event.silent_s:.1f} s without telemetry); PX4's failsafe takes over")
                    return
        finally:
            link.forget(queue)

    def _guard(self, sp: Setpoint) -> Setpoint:
        """A streamed velocity setpoint may carry the vehicle out of the fence over time: hold instead."""
        if sp.position_ned_m is not None or sp.velocity_ned_m_s is None:
            return sp
        state = self._cache.state()
        if velocity_leaves_fence(sp.velocity_ned_m_s, self.config.fence, state.fence_reference_ned_m,
                                 state.position_ned_m):
            self.fence_guard_trips += 1
            log.warning("velocity setpoint would leave the geofence: holding position instead")
            hold = Setpoint(position_ned_m=state.position_ned_m, yaw_rad=sp.yaw_rad)
            self._latest = hold
            return hold
        return sp

    async def _stream(self) -> None:
        await self._stream_loop()
        if self._ended.is_set():
            self._release_plugin()  # we stopped commanding: MAVSDK must stop re-sending too

    async def _stream_loop(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.config.rate_hz
        next_s = loop.time()
        while not self._ended.is_set():
            delay = next_s - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            if self._ended.is_set():
                return
            mode = self._cache.state().flight_mode
            if self._in_offboard and mode != FlightMode.OFFBOARD:
                if self._closing:
                    return  # our own hold/land took effect; _leave_safely records the reason
                self._stop_commanding(f"mode changed to {mode.value} (pilot, GCS or failsafe)")
                return
            sp = self._latest
            if sp is not None and self._offboard is not None:
                sp = self._guard(sp)
                try:
                    await send_setpoint(self._offboard, sp)
                    self.send_times_s.append(time.monotonic())
                except OffboardError as exc:  # e.g. NO_SYSTEM during a link glitch: keep the schedule
                    log.debug("setpoint send failed: %s", exc)
            next_s += period
            now = loop.time()
            if next_s < now - period:
                next_s = now  # fell far behind (blocked loop): resume the rate, no burst
