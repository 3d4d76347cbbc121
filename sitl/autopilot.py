"""The mock autopilot: PX4 SITL on the wire, a simulated quadrotor underneath.

Why: CI cannot build PX4, yet everything we ship talks to PX4.  This process
behaves like ``px4_sitl`` instance N to any MAVLink client (MAVSDK, pymavlink,
QGroundControl): same ports, identity, modes, ACK patterns, parameter and
mission protocols, failsafes and stream rates, as recorded on real PX4 SIH
(``px4-sih-traces``).  It runs one loop in a thread: read datagrams, step the
simulation at ``physics_rate_hz`` of simulated time (``speedup`` times faster
than the wall clock), send what is due.

Structure (as in PX4): :class:`~sitl.commander.Commander` (arming, modes,
failsafes), :class:`~sitl.navigator.Navigator` (AUTO modes),
:class:`~sitl.position_control.PositionController` and the airframe model in
:class:`~sitl.simulated_vehicle.SimulatedVehicle`, joined by
:class:`~sitl.status.VehicleStatus`.
"""

from __future__ import annotations

import logging
import math
import select
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from sitl import messages, setpoint_receiver
from sitl.commander import ACCEPTED, DENIED, TEMPORARILY_REJECTED, UNSUPPORTED, Commander
from sitl.estimator import PositionEstimator
from sitl.faults import FaultInjection
from sitl.geodesy import LocalFrame
from sitl.mavlink_link import MavlinkLink
from sitl.mission_protocol import MissionProtocol
from sitl.navigator import Navigator, Phase
from sitl.position_control import TrajectorySetpoint
from flightstack.px4_modes import Px4Mode
from flightstack.param_encoding import MAV_PARAM_TYPE_INT32, decode_param_value, encode_param_value
from sitl.px4_params import ParameterStore
from sitl.setpoint_receiver import Dropped
from sitl.simulated_vehicle import SimulatedVehicle
from sitl.status import (
    LANDED_IN_AIR,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    SEVERITY_CRITICAL,
    SEVERITY_INFO,
    SEVERITY_NOTICE,
    SEVERITY_WARNING,
    HomePosition,
    VehicleStatus,
)
from sitl.telemetry import GCS_LINK_RATES_HZ, NAME_BY_ID, ONBOARD_LINK_RATES_HZ, StreamSchedule
from sitl.vehicle_model import WindModel, wrap_pi

log = logging.getLogger("sitl.autopilot")

PX4_DEFAULT_HOME = (47.397742, 8.545594, 488.0)

# How far simulated time may fall behind its wall-clock target before the mock lets it slip.
MAX_SIM_LAG_S = 0.1

# PX4 re-sends the last MISSION_ITEM_REACHED this many times (mavlink_mission.cpp, _reached_sent_count < 10).
REACHED_RESENDS = 10


@dataclass
class SitlConfig:
    """How to run the mock; defaults match ``make px4_sitl sihsim_quadx`` instance 0."""

    instance: int = 0
    home: tuple[float, float, float] = PX4_DEFAULT_HOME  # latitude deg, longitude deg, AMSL m
    speedup: float = 1.0
    physics_rate_hz: float = 200.0
    host: str = "127.0.0.1"
    seed: int = 0
    estimator_noise_m: float = 0.15
    home_local_z_m: float = -0.3  # PX4 reports home a little above the EKF origin
    boot_time_s: float = 4.0  # "Ready for takeoff!" this long after start
    wind: WindModel = field(default_factory=WindModel)
    params: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (isinstance(self.instance, int) and 0 <= self.instance <= 255):
            raise ValueError(f"instance must be an integer in [0, 255], got {self.instance!r}")
        lat, lon, alt = self.home
        if not (math.isfinite(lat) and -90.0 < lat < 90.0):
            raise ValueError(f"home latitude must be within (-90, 90) degrees, got {lat}")
        if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
            raise ValueError(f"home longitude must be within [-180, 180] degrees, got {lon}")
        if not (math.isfinite(alt) and -500.0 <= alt <= 9000.0):
            raise ValueError(f"home altitude must be within [-500, 9000] m AMSL, got {alt}")
        if not (math.isfinite(self.speedup) and 0.1 <= self.speedup <= 1000.0):
            raise ValueError(f"speedup must be within [0.1, 1000], got {self.speedup}")
        if not (20.0 <= self.physics_rate_hz <= 1000.0):
            raise ValueError(f"physics_rate_hz must be within [20, 1000], got {self.physics_rate_hz}")

    @property
    def system_id(self) -> int:
        return self.instance + 1

    @property
    def gcs_local_port(self) -> int:
        return 18570 + self.instance

    @property
    def gcs_remote_port(self) -> int:
        return 14550

    @property
    def api_local_port(self) -> int:
        return 14580 + self.instance

    @property
    def api_remote_port(self) -> int:
        return 14540 + self.instance


@dataclass(frozen=True)
class AutopilotSnapshot:
    """A consistent copy of the mock's state, for tests and logs (truth, not estimate)."""

    time_s: float
    armed: bool
    mode: Px4Mode
    user_mode: Px4Mode
    landed_state: int
    failsafe: bool
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    yaw_rad: float
    battery_remaining: float
    offboard_setpoints_ignored: int
    bad_datagrams: int


class _LinkEndpoint:
    """A link plus the per-link services PX4 runs on it (streams, mission transfer)."""

    def __init__(self, link: MavlinkLink, rates: dict[str, float], ap: "MockAutopilot") -> None:
        self.link = link
        self.streams = StreamSchedule(rates)
        self.mission = MissionProtocol(link.send, link.mav, ap._mission_items, ap._store_mission, ap._announce_now)
        self.param_queue: list[int] = []
        # PX4's STATUSTEXT stream sends only while the link hears a MAV_TYPE_GCS HEARTBEAT
        # (streams/STATUSTEXT.hpp: ``if (_mavlink->is_gcs_connected())``; mavlink_main.h: is_gcs_connected() is
        # telemetry_status.heartbeat_type_gcs, which MavlinkReceiver::CheckHeartbeats keeps true for
        # telemetry_status_s::HEARTBEAT_TIMEOUT_US = 2.5 s after the last one).  Texts published meanwhile stay
        # in the link's mavlink_log subscription and go out once a GCS beats, unless older than 5 s (stale).
        self.gcs_heartbeat_wall_s = -math.inf
        self.gcs_heartbeat_boot_s = -math.inf
        self.pending_texts: deque[tuple[float, float, int, str, int]] = deque(maxlen=8)  # mavlink_log's ORB queue

    def gcs_connected(self, boot_s: float) -> bool:
        """PX4's is_gcs_connected(): a GCS HEARTBEAT within HEARTBEAT_TIMEOUT_US (either clock, for speedups)."""
        return (time.monotonic() - self.gcs_heartbeat_wall_s <= GCS_HEARTBEAT_TIMEOUT_S
                or boot_s - self.gcs_heartbeat_boot_s <= GCS_HEARTBEAT_TIMEOUT_S)


GCS_HEARTBEAT_TIMEOUT_S = 2.5  # msg/TelemetryStatus.msg HEARTBEAT_TIMEOUT_US = 2500000
STALE_TEXT_S = 5.0  # STATUSTEXT.hpp: "don't send stale messages" (hrt_elapsed_time(&timestamp) < 5_s)


class MockAutopilot:
    """PX4-faithful MAVLink autopilot; ``start()`` runs it in a background thread."""

    def __init__(self, config: SitlConfig | None = None, faults: FaultInjection | None = None) -> None:
        self.config = config or SitlConfig()
        self.faults = faults or FaultInjection(seed=self.config.seed)
        cfg = self.config
        self.params = ParameterStore({"MAV_SYS_ID": cfg.system_id, **cfg.params})
        self.dt_s = 1.0 / cfg.physics_rate_hz
        self.frame = LocalFrame(*cfg.home)
        self.status = VehicleStatus()
        self.vehicle = SimulatedVehicle(seed=cfg.seed, params=self.params, wind=cfg.wind, physics_rate_hz=cfg.physics_rate_hz)
        self.vehicle.reset(np.zeros(3), 0.0, in_air=False)
        self.vehicle.armed = False
        self.estimator = PositionEstimator(cfg.estimator_noise_m, seed=cfg.seed + 1)
        self.commander = Commander(self.params, self.status)
        self.navigator = Navigator(self.params, self.frame, self.dt_s)
        self._geofence: list = []
        self._rally: list = []
        self._offboard_sp: TrajectorySetpoint | None = None
        self._offboard_attitude: tuple[float, float, float, float] | None = None  # roll, pitch, yaw, thrust
        self._offboard_rates: tuple[float, float, float] | None = None  # body rates being flown, if any
        self._offboard_ignored = 0
        self._offboard_warned_s = -math.inf
        self._last_setpoint = TrajectorySetpoint()
        self._est_pos = np.zeros(3)
        self._est_vel = np.zeros(3)
        self._origin_sent = False
        self._boot_param_pushed = False
        self._statustext_id = 0
        self._reached_resend_s = math.nan
        self._reached_resends_left = 0
        self._endpoints: list[_LinkEndpoint] = []
        self._broken_streams: set[str] = set()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._started = threading.Event()
        self._error: BaseException | None = None
        self.wall_start_s = 0.0
        self.sim_lag_s = 0.0

    # --- lifecycle ----------------------------------------------------------------------
    def open_links(self) -> None:
        cfg = self.config
        if self._endpoints:
            return
        api = MavlinkLink("api", cfg.api_local_port, cfg.api_remote_port, cfg.system_id, 1, cfg.host, self.faults)
        try:
            gcs = MavlinkLink("gcs", cfg.gcs_local_port, cfg.gcs_remote_port, cfg.system_id, 1, cfg.host, self.faults)
        except OSError:
            api.close()
            raise
        self._endpoints = [_LinkEndpoint(api, ONBOARD_LINK_RATES_HZ, self), _LinkEndpoint(gcs, GCS_LINK_RATES_HZ, self)]
        log.info(
            "instance %d (system id %d): API link udp %d -> %s:%d, GCS link udp %d -> %s:%d, home %.6f, %.6f, %.1f m, speedup %g",
            cfg.instance, cfg.system_id, cfg.api_local_port, cfg.host, cfg.api_remote_port,
            cfg.gcs_local_port, cfg.host, cfg.gcs_remote_port, *cfg.home, cfg.speedup,
        )

    def start(self) -> "MockAutopilot":
        """Bind the ports and run the loop in a daemon thread; returns self."""
        self.open_links()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run_guarded, name=f"sitl-{self.config.instance}", daemon=True)
        self._thread.start()
        self._started.wait(5.0)
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        for ep in self._endpoints:
            ep.link.close()
        self._endpoints = []

    def __enter__(self) -> "MockAutopilot":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def run_forever(self) -> None:
        """Run in the calling thread until :meth:`request_stop` (the CLI's way)."""
        self.open_links()
        try:
            self._run()
        finally:
            for ep in self._endpoints:
                ep.link.close()
            self._endpoints = []

    def request_stop(self) -> None:
        self._stop.set()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def snapshot(self) -> AutopilotSnapshot:
        with self._lock:
            s = self.vehicle.state
            return AutopilotSnapshot(
                self.status.time_s, self.status.armed, self.status.nav_mode, self.status.user_mode,
                self.status.landed_state, self.status.failsafe, s.position_ned_m.copy(), s.velocity_ned_m_s.copy(),
                s.yaw_rad, self._battery_fraction(), self._offboard_ignored,
                sum(ep.link.stats.bad_data for ep in self._endpoints),
            )

    def set_param(self, name: str, value: float) -> None:
        """Set a parameter from the test's side (as if from a GCS)."""
        with self._lock:
            self.params.set(name, value)

    # --- loop ---------------------------------------------------------------------------
    def _run_guarded(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # keep the thread's failure visible to tests
            self._error = exc
            log.exception("mock autopilot loop crashed")
            raise

    def _run(self) -> None:
        cfg = self.config
        self.wall_start_s = time.monotonic()
        sim_base_s = self.status.time_s
        wall_base_s = self.wall_start_s
        self._started.set()
        socks = [ep.link for ep in self._endpoints]
        while not self._stop.is_set():
            target_sim = sim_base_s + (time.monotonic() - wall_base_s) * cfg.speedup
            steps = 0
            while self.status.time_s + self.dt_s <= target_sim + 1e-9 and steps < 50:
                with self._lock:
                    self._step()
                steps += 1
                if steps % 5 == 0:
                    self._receive_all()
            lag = target_sim - self.status.time_s
            if lag > MAX_SIM_LAG_S:
                # The CPU cannot keep up (or the process was starved): let simulated time slow
                # down instead of bursting ahead, as PX4's lockstep waits for its simulator.
                # A burst would age every client's last setpoint by the whole stall at once.
                self.sim_lag_s += lag
                sim_base_s = self.status.time_s
                wall_base_s = time.monotonic()
            self._receive_all()
            wait_s = max(0.0, (self.status.time_s + self.dt_s - (sim_base_s + (time.monotonic() - wall_base_s) * cfg.speedup)) / cfg.speedup)
            if wait_s > 0:
                try:
                    select.select(socks, [], [], min(wait_s, 0.05))
                except (OSError, ValueError):
                    time.sleep(min(wait_s, 0.05))

    def _receive_all(self) -> None:
        for ep in self._endpoints:
            ep.link.flush_delayed()
            for msg in ep.link.receive():
                try:
                    with self._lock:
                        self._handle(ep, msg)
                except Exception:  # a malformed but CRC-valid message must never stop the autopilot
                    log.exception("error handling %s", msg.get_type())
            ep.mission.poll()

    # --- simulation step -------------------------------------------------------------------
    def _step(self) -> None:
        dt = self.dt_s
        st = self.status
        st.time_s += dt
        self._boot_sequence()
        truth = self.vehicle.state
        self._est_pos = self.estimator.update(dt, truth.position_ned_m)
        self._est_vel = truth.velocity_ned_m_s.copy()
        gps_available = not self.faults.gps_lost and st.time_s >= self.config.boot_time_s * 0.4
        on_ground = truth.on_ground
        self.commander.update(on_ground, self._battery_fraction(), gps_available)
        self.commander.apply_pending_failsafe()
        self._detect_liftoff(on_ground)
        self._apply_activation()
        self.vehicle.armed = st.armed
        setpoint = self._current_setpoint()
        self._last_setpoint = setpoint
        if st.armed:
            if st.nav_mode == Px4Mode.OFFBOARD and self._offboard_attitude is not None:
                self.vehicle.attitude_step(dt, *self._attitude_command_step(dt))
            elif self.navigator.phase == Phase.SPOOLUP or (st.landed_state == LANDED_ON_GROUND and truth.on_ground and not self._climb_commanded(setpoint)):
                self.vehicle.controller.reset()  # PX4 holds the integrators at zero while landed
                self.vehicle.physics_step(dt, setpoint)
            else:
                self.vehicle.physics_step(dt, setpoint)
        else:
            self.vehicle.model.step(dt, np.zeros(3), 0.0, armed=False)
            self.vehicle.controller.reset()
        self._after_navigation()
        self._send_due()

    def _boot_sequence(self) -> None:
        """GPS fix, EKF origin, home, "Ready for takeoff!" as PX4 SITL does in its first seconds."""
        st = self.status
        boot = self.config.boot_time_s
        if not self._boot_param_pushed and st.time_s >= 0.5:
            # PX4 pushes one PARAM_VALUE unrequested at boot (baro calibration offset).
            self._boot_param_pushed = True
            p = self.params.lookup("CAL_BARO0_OFF")
            if p is not None:
                self._broadcast(lambda mav: self._param_msg(mav, p.name, p.value, p.param_type, p.index))
        if not st.gps_ok and not self.faults.gps_lost and st.time_s >= boot * 0.4 and not st.estimator_ok:
            st.gps_ok = True
        if st.gps_ok and not st.estimator_ok and st.time_s >= boot * 0.6:
            st.estimator_ok = True
            st.announce(SEVERITY_INFO, "EKF origin set")
            self._send_origin()
        if st.estimator_ok and st.home is None and st.time_s >= boot * 0.85:
            self._set_home_here()
        if st.home is not None and not st.ready_announced and st.time_s >= boot:
            st.ready_announced = True
            st.announce(SEVERITY_INFO, "Ready for takeoff!")

    def _set_home_here(self) -> None:
        pos = self.vehicle.state.position_ned_m
        local = np.array([pos[0], pos[1], min(pos[2], 0.0) + self.config.home_local_z_m])
        lat, lon, alt = self.frame.to_global(local)
        self.status.home = HomePosition(lat, lon, alt, local, self.vehicle.state.yaw_rad)
        self._broadcast(lambda mav: messages.home_position(mav, self.status, self._time_us()))

    def _detect_liftoff(self, on_ground: bool) -> None:
        st = self.status
        if st.armed and st.landed_state == LANDED_ON_GROUND and not on_ground and -self.vehicle.state.position_ned_m[2] > 0.3:
            st.landed_state = LANDED_TAKEOFF if st.nav_mode == Px4Mode.TAKEOFF else LANDED_IN_AIR
            if not (math.isfinite(st.takeoff_started_s) and st.takeoff_started_s >= st.arm_time_s):
                st.takeoff_started_s = st.time_s

    def _apply_activation(self) -> None:
        mode = self.commander.pending_activation
        if mode is None:
            return
        self.commander.pending_activation = None
        st = self.status
        pos, vel = self._est_pos, self._est_vel
        if mode.is_auto:
            if mode == Px4Mode.LOITER and self.navigator.phase == Phase.GOTO and st.in_air:
                return  # a reposition in progress keeps flying
            if st.armed or mode == Px4Mode.LOITER:
                self.navigator.activate(mode, st, pos, vel, self.vehicle.state.yaw_rad)
        elif mode == Px4Mode.OFFBOARD:
            self.navigator.phase = Phase.IDLE

    def _current_setpoint(self) -> TrajectorySetpoint:
        st = self.status
        pos, vel, yaw = self._est_pos, self._est_vel, self.vehicle.state.yaw_rad
        if not st.armed:
            return TrajectorySetpoint(position_ned_m=pos.copy(), yaw_rad=yaw)
        if st.nav_mode == Px4Mode.OFFBOARD:
            sp = self._offboard_sp
            if sp is None:
                return TrajectorySetpoint(position_ned_m=pos.copy(), yaw_rad=yaw)
            return sp
        if st.nav_mode.is_auto:
            if st.landed_state == LANDED_ON_GROUND and self.navigator.phase not in (Phase.SPOOLUP,):
                # Armed on the ground in TAKEOFF or MISSION (mode chosen before arming): start flying it,
                # but never restart a mission that has finished (it ends landed, then disarms).
                restart_ok = st.nav_mode == Px4Mode.TAKEOFF or not self.navigator.progress.finished
                if st.nav_mode in (Px4Mode.TAKEOFF, Px4Mode.MISSION) and self.navigator.phase == Phase.IDLE and restart_ok:
                    self.navigator.activate(st.nav_mode, st, pos, vel, yaw)
                if self.navigator.phase not in (Phase.SPOOLUP, Phase.CLIMB):
                    # On the ground, idle: push down gently so the vehicle stays put.
                    return TrajectorySetpoint(velocity_ned_m_s=np.array([0.0, 0.0, 0.5]), yaw_rad=yaw)
            return self.navigator.update(st, pos, vel, yaw)
        return TrajectorySetpoint(position_ned_m=pos.copy(), yaw_rad=yaw)

    @staticmethod
    def _climb_commanded(setpoint: TrajectorySetpoint) -> bool:
        """True if the setpoint asks to go up (otherwise a landed vehicle stays put)."""
        p, v, a = setpoint.arrays()
        return bool((np.isfinite(p[2]) and p[2] < -0.2) or (np.isfinite(v[2]) and v[2] < -0.05) or (np.isfinite(a[2]) and a[2] < -0.1))

    def _after_navigation(self) -> None:
        st = self.status
        events, self.navigator.events = self.navigator.events, []
        for ev in events:
            if ev == "takeoff_done" and st.nav_mode == Px4Mode.TAKEOFF:
                # PX4 hands over to Hold (AUTO.LOITER) while still climbing.
                st.set_nav_mode(Px4Mode.LOITER)
                if st.user_mode in (Px4Mode.TAKEOFF,):
                    st.set_user_mode(Px4Mode.LOITER)
            elif ev.startswith("reached:"):
                seq = int(ev.split(":")[1])
                self._broadcast(lambda mav, seq=seq: mav.mission_item_reached_encode(seq))
                self._reached_resend_s = st.time_s + 1.0
                self._reached_resends_left = REACHED_RESENDS
                self._broadcast(lambda mav: self._mission_current_msg(mav))
            elif ev == "mission_finished":
                self._broadcast(lambda mav: self._mission_current_msg(mav))
                if st.in_air and st.nav_mode == Px4Mode.MISSION and "rtl_requested" not in events:
                    # PX4 (v1.17 SITL, measured): "Mission finished, loitering", then the mode is AUTO.LOITER
                    # (the navigator reports the mission mode completed; commander takes Hold).
                    st.set_nav_mode(Px4Mode.LOITER)
                    st.set_user_mode(Px4Mode.LOITER)
                    self.navigator.activate(Px4Mode.LOITER, st, self._est_pos, self._est_vel, self.vehicle.state.yaw_rad)
            elif ev == "rtl_requested":
                st.set_user_mode(Px4Mode.LOITER)
                st.set_nav_mode(Px4Mode.RTL)
                st.announce(SEVERITY_INFO, "Returning to launch")
                self.navigator.activate(Px4Mode.RTL, st, self._est_pos, self._est_vel, self.vehicle.state.yaw_rad)
        self._resend_reached()
        if st.landed_state == LANDED_ON_GROUND and self.navigator.is_landing:
            self.navigator.on_landed()

    def _resend_reached(self) -> None:
        """PX4 re-sends the last MISSION_ITEM_REACHED another 10 times at its slow rate (~1 Hz).

        ``MavlinkMissionManager::send``: while a mission is stored, in any mode (the SIH
        trace shows all ten after the RTL item, with the vehicle in AUTO.RTL).
        """
        seq = self.navigator.progress.last_reached_seq
        if not (self.navigator.mission and seq >= 0 and self._reached_resends_left > 0):
            return
        if self.status.time_s < self._reached_resend_s:
            return
        self._broadcast(lambda mav, seq=seq: mav.mission_item_reached_encode(seq))
        self._reached_resend_s = self.status.time_s + 1.0
        self._reached_resends_left -= 1

    def _battery_fraction(self) -> float:
        override = self.faults.battery_remaining_override
        if override is not None:
            return max(0.0, min(1.0, float(override)))
        return self.vehicle.model.battery_remaining_fraction()

    # --- time ---------------------------------------------------------------------------
    def _boot_ms(self) -> int:
        return int(self.status.time_s * 1000) & 0xFFFFFFFF

    def _time_us(self) -> int:
        return int(self.status.time_s * 1e6)

    # --- sending ---------------------------------------------------------------------------
    def _broadcast(self, build) -> None:
        for ep in self._endpoints:
            msg = build(ep.link.mav)
            if msg is not None:
                ep.link.send(msg)

    def _announce_now(self, severity: int, text: str) -> None:
        self.status.announce(severity, text)

    def _send_origin(self) -> None:
        lat, lon, alt = self.config.home
        self._broadcast(lambda mav: messages.gps_global_origin(mav, lat, lon, alt, self._time_us()))

    def _global_estimate(self) -> tuple[float, float, float]:
        return self.frame.to_global(self._est_pos)

    def _send_due(self) -> None:
        st = self.status
        while st.announcements:
            a = st.announcements.popleft()
            self._statustext_id = (self._statustext_id % 65535) + 1
            level = {0: logging.CRITICAL, 2: logging.ERROR, 4: logging.WARNING}.get(a.severity, logging.INFO)
            log.log(level, "%s", a.text.rstrip("\t"))
            for ep in self._endpoints:
                ep.pending_texts.append((st.time_s, time.monotonic(), a.severity, a.text, self._statustext_id))
        for ep in self._endpoints:
            if ep.pending_texts and ep.gcs_connected(st.time_s):
                while ep.pending_texts:
                    at_s, at_wall_s, severity, text, text_id = ep.pending_texts.popleft()
                    if st.time_s - at_s < STALE_TEXT_S or time.monotonic() - at_wall_s < STALE_TEXT_S:  # either clock
                        for msg in messages.statustext_chunks(ep.link.mav, severity, text, text_id):
                            ep.link.send(msg)
        if st.mode_changed:
            st.mode_changed = False
            self._broadcast(lambda mav: messages.current_mode(mav, st))
        now = st.time_s
        cache: dict[str, object] = {}
        for ep in self._endpoints:
            for name in ep.streams.due(now):
                try:
                    msg = self._build_stream(ep.link.mav, name, cache)
                except Exception:  # a telemetry bug must not stop the autopilot; report it once
                    if name not in self._broken_streams:
                        self._broken_streams.add(name)
                        log.exception("cannot build %s; stream skipped", name)
                    continue
                if msg is not None:
                    ep.link.send(msg)

    def _build_stream(self, mav: mavlink.MAVLink, name: str, cache: dict):
        st = self.status
        truth = self.vehicle.state
        pos, vel = self._est_pos, self._est_vel
        yaw = truth.yaw_rad
        if "geo" not in cache:
            cache["geo"] = self._global_estimate()
        lat, lon, alt_amsl = cache["geo"]
        home_alt = st.home.altitude_amsl_m if st.home else self.config.home[2]
        if "rp" not in cache:
            cache["rp"] = truth.roll_pitch_rad
        roll, pitch = cache["rp"]
        if name == "HEARTBEAT":
            return messages.heartbeat(mav, st)
        if name == "SYS_STATUS":
            return messages.sys_status(mav, st, self.vehicle.model.battery_voltage_v(), truth.current_a, self._battery_fraction(), 0)
        if name == "SYSTEM_TIME":
            return messages.system_time(mav, self._boot_ms())
        if name == "GPS_RAW_INT":
            tlat, tlon, talt = self.frame.to_global(truth.position_ned_m)
            return messages.gps_raw_int(mav, self._time_us(), st.gps_ok, tlat, tlon, talt, truth.velocity_ned_m_s)
        if name == "ATTITUDE":
            return messages.attitude(mav, self._boot_ms(), roll, pitch, yaw, truth.yaw_rate_rad_s)
        if name == "ATTITUDE_QUATERNION":
            return messages.attitude_quaternion(mav, self._boot_ms(), roll, pitch, yaw, truth.yaw_rate_rad_s)
        if not st.estimator_ok and name in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ODOMETRY", "ALTITUDE", "VFR_HUD"):
            return None
        if name == "LOCAL_POSITION_NED":
            return messages.local_position_ned(mav, self._boot_ms(), pos, vel)
        if name == "GLOBAL_POSITION_INT":
            if not st.gps_ok:
                return None
            return messages.global_position_int(mav, self._boot_ms(), lat, lon, alt_amsl, alt_amsl - home_alt, vel, yaw)
        if name == "VFR_HUD":
            throttle = float(np.linalg.norm(truth.thrust_accel_ned_m_s2)) / self.vehicle.model.airframe.max_thrust_accel_m_s2 if st.armed else 0.0
            return messages.vfr_hud(mav, vel, yaw, throttle, alt_amsl)
        if name == "ALTITUDE":
            return messages.altitude(mav, self._time_us(), alt_amsl, pos[2], alt_amsl - home_alt, -truth.position_ned_m[2])
        if name == "HOME_POSITION":
            return messages.home_position(mav, st, self._time_us())
        if name == "EXTENDED_SYS_STATE":
            return messages.extended_sys_state(mav, st)
        if name == "BATTERY_STATUS":
            return messages.battery_status(mav, self.vehicle.model.battery_voltage_v(), truth.current_a, truth.battery_used_mah, self._battery_fraction())
        if name == "MISSION_CURRENT":
            return self._mission_current_msg(mav)
        if name == "CURRENT_MODE":
            return messages.current_mode(mav, st)
        if name == "HIGHRES_IMU":
            return messages.highres_imu(mav, self._time_us(), truth.acceleration_ned_m_s2, yaw, truth.yaw_rate_rad_s, alt_amsl)
        if name == "ODOMETRY":
            return messages.odometry(mav, self._time_us(), pos, vel, roll, pitch, yaw, truth.yaw_rate_rad_s)
        if name == "POSITION_TARGET_LOCAL_NED":
            p, v, a = self._last_setpoint.arrays()
            return messages.position_target_local_ned(mav, self._boot_ms(), p, v, a, self._last_setpoint.yaw_rad)
        if name == "ATTITUDE_TARGET":
            out = self.vehicle.last_output
            thrust = float(np.linalg.norm(out.thrust_accel_ned_m_s2)) / self.vehicle.model.airframe.max_thrust_accel_m_s2 if (out and st.armed) else 0.0
            return messages.attitude_target(mav, self._boot_ms(), roll, pitch, yaw, thrust)
        if name == "DISTANCE_SENSOR":
            return messages.distance_sensor(mav, self._boot_ms(), -truth.position_ned_m[2])
        if name == "SCALED_PRESSURE":
            return messages.scaled_pressure(mav, self._boot_ms(), alt_amsl)
        if name == "ESTIMATOR_STATUS":
            return messages.estimator_status(mav, self._time_us(), st.estimator_ok)
        if name == "TIMESYNC":
            return mav.timesync_encode(0, self._time_us() * 1000)
        return None

    def _mission_current_msg(self, mav: mavlink.MAVLink):
        items = self.navigator.mission
        prog = self.navigator.progress
        if not items:
            return messages.mission_current(mav, 0, 65535, 1, self.status.nav_mode == Px4Mode.MISSION)
        if prog.finished:
            state = 5
        elif self.status.nav_mode == Px4Mode.MISSION and prog.started:
            state = 3
        elif prog.started:
            state = 4
        else:
            state = 2
        return messages.mission_current(mav, prog.current_seq, len(items), state, self.status.nav_mode == Px4Mode.MISSION)

    # --- mission storage (callbacks of MissionProtocol) -------------------------------------
    def _mission_items(self, mission_type: int) -> list:
        if mission_type == 0:
            return list(self.navigator.mission)
        if mission_type == 1:
            return list(self._geofence)
        if mission_type == 2:
            return list(self._rally)
        return []

    def _store_mission(self, mission_type: int, items: list) -> None:
        if mission_type == 0:
            if self.status.nav_mode == Px4Mode.MISSION and self.status.armed and items != self.navigator.mission:
                log.info("mission replaced while flying it")
            self.navigator.set_mission(items)
            self.commander.mission_valid = bool(items)
            self._broadcast(lambda mav: self._mission_current_msg(mav))
        elif mission_type == 1:
            self._geofence = items
        elif mission_type == 2:
            self._rally = items

    # --- incoming messages -------------------------------------------------------------------
    def _targets_us(self, msg: mavlink.MAVLink_message) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.config.system_id) and tc in (0, 1)

    def _handle(self, ep: _LinkEndpoint, msg: mavlink.MAVLink_message) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            ep.link.last_partner_heartbeat_wall_s = time.monotonic()
            if msg.type == mavlink.MAV_TYPE_GCS:
                ep.gcs_heartbeat_wall_s = ep.link.last_partner_heartbeat_wall_s
                ep.gcs_heartbeat_boot_s = self.status.time_s
            return
        if hasattr(msg, "target_system") and not self._targets_us(msg):
            return
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._handle_command(ep, msg)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._handle_setpoint_local(msg)
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            self._handle_setpoint_global(msg)
        elif kind == "SET_ATTITUDE_TARGET":
            self._handle_attitude_target(msg)
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self._handle_param(ep, msg)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                ep.link.send(ep.link.mav.timesync_encode(self._time_us() * 1000, msg.ts1))
        elif kind == "SET_MODE":
            mode = Px4Mode.from_custom_mode(int(msg.custom_mode))
            if mode is not None:
                self.commander.set_mode(mode)
        elif kind == "MISSION_SET_CURRENT":
            if self.navigator.set_current(int(msg.seq)):
                self._broadcast(lambda mav: self._mission_current_msg(mav))
        elif kind == "FILE_TRANSFER_PROTOCOL":
            self._nak_ftp(ep, msg)
        elif ep.mission.handle(msg):
            pass

    def _nak_ftp(self, ep: _LinkEndpoint, msg: mavlink.MAVLink_message) -> None:
        """We have no file system: answer every FTP request with NAK (FileNotFound)."""
        payload = bytes(msg.payload)
        if len(payload) < 12:
            return
        seq = int.from_bytes(payload[0:2], "little")
        opcode = payload[3]
        reply = bytearray(251)
        reply[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        reply[2] = payload[2]
        reply[3] = 129  # NAK
        reply[4] = 1  # size
        reply[5] = opcode  # req_opcode
        reply[12] = 10  # FileNotFound
        ep.link.send(ep.link.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)))

    # --- commands ------------------------------------------------------------------------------
    def _ack(self, ep: _LinkEndpoint, msg: mavlink.MAVLink_message, result: int, progress: int = 0) -> None:
        ep.link.send(ep.link.mav.command_ack_encode(msg.command, result, progress, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _handle_command(self, ep: _LinkEndpoint, msg: mavlink.MAVLink_message) -> None:
        cmd = int(msg.command)
        is_int = msg.get_type() == "COMMAND_INT"
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if is_int:
            x, y, z = msg.x, msg.y, msg.z
            p += [x / 1e7, y / 1e7, z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        st = self.status
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - 21196.0) < 0.5
            if not math.isfinite(p[0]):
                self._ack(ep, msg, DENIED)
            elif p[0] > 0.5:
                self._ack(ep, msg, self.commander.arm(force))
            else:
                self._ack(ep, msg, self.commander.disarm(force))
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            # PX4: mavlink receiver ACKs first, commander sends its real verdict second.
            self._ack(ep, msg, ACCEPTED)
            mode = Px4Mode.from_main_sub(int(p[1]) if math.isfinite(p[1]) else -1, int(p[2]) if math.isfinite(p[2]) else 0)
            self._ack(ep, msg, DENIED if mode is None else self.commander.set_mode(mode))
        elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            self._ack(ep, msg, self._takeoff(p))
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            # Commander::handle_command, VEHICLE_CMD_NAV_LAND: "Landing at current position" once the
            # transition to AUTO_LAND is taken, "Landing denied! Please land manually" if not.
            result = self.commander.set_mode(Px4Mode.LAND, intended=False)
            if result == ACCEPTED:
                self.status.announce(SEVERITY_INFO, "Landing at current position")
            self._ack(ep, msg, result)
        elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._ack(ep, msg, self.commander.set_mode(Px4Mode.RTL, intended=False))
        elif cmd == mavlink.MAV_CMD_MISSION_START:
            first = int(p[0]) if math.isfinite(p[0]) else 0
            if self.navigator.mission and first > 0:
                self.navigator.set_current(first)
            self._ack(ep, msg, self.commander.set_mode(Px4Mode.MISSION))
        elif cmd == mavlink.MAV_CMD_DO_REPOSITION:
            self._ack(ep, msg, self._reposition(p, msg.frame if is_int else 0))
        elif cmd == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            ok = math.isfinite(p[0]) and self.navigator.set_current(int(p[0]))
            self._ack(ep, msg, ACCEPTED if ok else DENIED)
            if ok:
                self._broadcast(lambda mav: self._mission_current_msg(mav))
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = NAME_BY_ID.get(int(p[0])) if math.isfinite(p[0]) else None
            ok = name is not None and math.isfinite(p[1]) and ep.streams.set_interval(name, p[1], st.time_s)
            self._ack(ep, msg, ACCEPTED if ok else DENIED)
        elif cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = NAME_BY_ID.get(int(p[0])) if math.isfinite(p[0]) else None
            if name is None:
                self._ack(ep, msg, DENIED)
            else:
                self._ack(ep, msg, ACCEPTED)
                ep.link.send(ep.link.mav.message_interval_encode(int(p[0]), ep.streams.interval_us(name)))
        elif cmd in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, mavlink.MAV_CMD_GET_HOME_POSITION):
            msg_id = {mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: 148, mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: 300,
                      mavlink.MAV_CMD_GET_HOME_POSITION: 242}.get(cmd, int(p[0]) if math.isfinite(p[0]) else -1)
            reply = self._requested_message(ep.link.mav, msg_id)
            if reply is None:
                self._ack(ep, msg, UNSUPPORTED if msg_id not in NAME_BY_ID else DENIED)
            else:
                self._ack(ep, msg, ACCEPTED)
                ep.link.send(reply)
        elif cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(p[1]) and p[1] > 0:
                self.navigator.cruise_override_m_s = float(p[1])
                self._ack(ep, msg, ACCEPTED)
            else:
                self._ack(ep, msg, DENIED)
        elif cmd == mavlink.MAV_CMD_DO_SET_HOME:
            self._ack(ep, msg, self._set_home(p))
        elif cmd == mavlink.MAV_CMD_DO_FLIGHTTERMINATION:
            if math.isfinite(p[0]) and p[0] > 0.5:
                self.commander.flight_terminated = True
                self.commander.disarm(True, "Flight termination active")
            self._ack(ep, msg, ACCEPTED)
        else:
            self._ack(ep, msg, UNSUPPORTED)

    def _requested_message(self, mav: mavlink.MAVLink, msg_id: int):
        st = self.status
        if msg_id == 148:
            return messages.autopilot_version(mav, self.config.system_id)
        if msg_id == 242:
            return messages.home_position(mav, st, self._time_us())
        if msg_id == 49:
            if not st.estimator_ok:
                return None
            lat, lon, alt = self.config.home
            return messages.gps_global_origin(mav, lat, lon, alt, self._time_us())
        if msg_id == 300:
            return mav.protocol_version_encode(200, 100, 200, [0] * 8, [0] * 8)
        name = NAME_BY_ID.get(msg_id)
        if name is None:
            return None
        return self._build_stream(mav, name, {})

    def _takeoff(self, p: list[float]) -> int:
        st = self.status
        if st.in_air and st.nav_mode != Px4Mode.TAKEOFF:
            st.announce(SEVERITY_CRITICAL, "Takeoff denied! Already in air")
            return TEMPORARILY_REJECTED
        home_alt = st.home.altitude_amsl_m if st.home else self.config.home[2]
        if math.isfinite(p[6]):
            altitude = p[6] - home_alt
            if not 0.5 <= altitude <= 500.0:
                st.announce(SEVERITY_CRITICAL, f"Takeoff denied: altitude {altitude:.1f} m above home out of range")
                return DENIED
            self.navigator.requested_takeoff_alt_m = altitude
        else:
            self.navigator.requested_takeoff_alt_m = math.nan  # "Using default takeoff altitude" when it flies
        return self.commander.set_mode(Px4Mode.TAKEOFF, intended=False)

    def _reposition(self, p: list[float], frame: int) -> int:
        """DO_REPOSITION as PX4 splits it between commander and navigator.

        Commander (``Commander::handle_command``, VEHICLE_CMD_DO_REPOSITION) answers:
        UNSUPPORTED unless param2 is MAV_DO_REPOSITION_FLAGS_CHANGE_MODE alone, else it
        switches to Hold (AUTO.LOITER).  The navigator (``navigator_main.cpp``) takes the
        target whenever the vehicle is armed, flying or not, and ``Loiter::reposition``
        flies it, even from the ground: a reposition 1 s into a takeoff (MAVSDK's
        ``takeoff()`` then ``goto_location()``) lifts off and goes there.  Disarmed, the
        mode changes and the target is dropped.
        """
        st = self.status
        target = self._reposition_target(p, frame)
        if target is None:
            return DENIED
        flags = int(p[1]) if math.isfinite(p[1]) else 0
        if flags == mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
            verdict = self.commander.set_mode(Px4Mode.LOITER)
            self._apply_activation()
        else:
            verdict = UNSUPPORTED
        if st.armed and st.nav_mode == Px4Mode.LOITER:
            yaw = p[3] if math.isfinite(p[3]) else math.nan  # PX4 takes param4 in radians (MAVSDK sends radians)
            speed = p[0] if math.isfinite(p[0]) and p[0] > 0 else None
            self.navigator.activate(Px4Mode.LOITER, st, self._est_pos, self._est_vel, self.vehicle.state.yaw_rad)
            self.navigator.go_to(st, target, yaw, speed)
        return verdict

    def _reposition_target(self, p: list[float], frame: int) -> np.ndarray | None:
        """The local NED point of a DO_REPOSITION; NaN fields keep the current position (navigator_main.cpp).

        None for a target the mock refuses (coordinates out of range, over 50 km away).
        """
        st = self.status
        lat, lon, alt = p[4], p[5], p[6]
        cur_lat, cur_lon, cur_alt = self._global_estimate()
        if not math.isfinite(lat) or not math.isfinite(lon) or (lat == 0 and lon == 0):
            lat, lon = cur_lat, cur_lon
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return None
        home_alt = st.home.altitude_amsl_m if st.home else self.config.home[2]
        if not math.isfinite(alt):
            alt = cur_alt
        elif frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT or frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT:
            alt = home_alt + alt
        target = self.frame.to_ned(lat, lon, alt)
        if float(np.linalg.norm(target - self._est_pos)) > 50_000:
            st.announce(SEVERITY_CRITICAL, "Reposition denied: target too far")
            return None
        return target

    def _set_home(self, p: list[float]) -> int:
        st = self.status
        if p[0] > 0.5:
            if st.estimator_ok:
                self._set_home_here()
                return ACCEPTED
            return TEMPORARILY_REJECTED
        lat, lon, alt = p[4], p[5], p[6]
        if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt) and -90 <= lat <= 90 and -180 <= lon <= 180):
            return DENIED
        st.home = HomePosition(lat, lon, alt, self.frame.to_ned(lat, lon, alt), 0.0)
        self._broadcast(lambda mav: messages.home_position(mav, st, self._time_us()))
        return ACCEPTED

    # --- offboard setpoints ------------------------------------------------------------------
    def _drop_setpoint(self, dropped: Dropped) -> None:
        """Count a setpoint message that is not used and say why (at most every 5 s, not at the stream's rate)."""
        self._offboard_ignored += 1
        if self.status.time_s - self._offboard_warned_s > 5.0:
            self._offboard_warned_s = self.status.time_s
            self.status.announce(dropped.severity, dropped.text)
        log.debug("offboard setpoint dropped: %s", dropped.text)

    def _take_position_target(self, result: TrajectorySetpoint | Dropped | None) -> None:
        """Use what the receiver made of a SET_POSITION_TARGET_*: a setpoint is a sign of life."""
        if isinstance(result, Dropped):
            self._drop_setpoint(result)
        elif result is not None:
            self._offboard_sp = result
            self._offboard_attitude = None
            self._offboard_rates = None
            self._mark_offboard_signal()

    def _mark_offboard_signal(self) -> None:
        """A setpoint that counts as a sign of life arrived now (resets the offboard-loss timer)."""
        self.commander.last_offboard_setpoint_s = self.status.time_s
        self.status.offboard_signal = True

    def _vehicle_attitude(self) -> tuple[float, float, float]:
        roll, pitch = self.vehicle.state.roll_pitch_rad
        return roll, pitch, self.vehicle.state.yaw_rad

    def _handle_setpoint_local(self, msg: mavlink.MAVLink_message) -> None:
        self._take_position_target(setpoint_receiver.local_ned(msg, self._vehicle_attitude()))

    def _handle_setpoint_global(self, msg: mavlink.MAVLink_message) -> None:
        st = self.status
        frame = self.frame if st.estimator_ok else None
        home_alt = st.home.altitude_amsl_m if st.home else None
        terrain_alt = home_alt if home_alt is not None else self.config.home[2]
        self._take_position_target(setpoint_receiver.global_int(msg, frame, home_alt, terrain_alt))

    def _handle_attitude_target(self, msg: mavlink.MAVLink_message) -> None:
        """SET_ATTITUDE_TARGET: an attitude or body rates, with normalised thrust, as PX4 offboard takes it."""
        result = setpoint_receiver.attitude_target(msg)
        if isinstance(result, Dropped):
            self._drop_setpoint(result)
            return
        if result is None:
            return  # PX4 drops a message that ignores both the attitude and the roll/pitch rates, silently
        if result.attitude_rad is not None:
            self._offboard_attitude = (*result.attitude_rad, result.thrust)
            self._offboard_rates = None
        else:
            if self._offboard_rates is None or self._offboard_attitude is None:
                self._offboard_attitude = (*self._vehicle_attitude(), result.thrust)  # rates start from here
            roll, pitch, yaw, _ = self._offboard_attitude
            self._offboard_attitude = (roll, pitch, yaw, result.thrust)
            self._offboard_rates = tuple(0.0 if math.isnan(r) else r for r in result.body_rates_rad_s)
        self._offboard_sp = None
        self._mark_offboard_signal()

    def _attitude_command_step(self, dt: float) -> tuple[float, float, float, float]:
        """The attitude to fly this step; body rates (the mock has no rate loop) move it on by rate x dt."""
        roll, pitch, yaw, thrust = self._offboard_attitude
        if self._offboard_rates is not None:
            p, q, r = self._offboard_rates
            roll, pitch, yaw = roll + p * dt, pitch + q * dt, wrap_pi(yaw + r * dt)
            self._offboard_attitude = (roll, pitch, yaw, thrust)
        return roll, pitch, yaw, thrust

    # --- parameters --------------------------------------------------------------------------
    def _param_msg(self, mav: mavlink.MAVLink, name: str, value: float, ptype: int, index: int):
        return mav.param_value_encode(name.encode(), encode_param_value(value, ptype), ptype, len(self.params), index)

    def _handle_param(self, ep: _LinkEndpoint, msg: mavlink.MAVLink_message) -> None:
        kind = msg.get_type()
        mav = ep.link.mav
        if kind == "PARAM_REQUEST_LIST":
            for p in self.params.all():
                ep.link.send(self._param_msg(mav, p.name, p.value, p.param_type, p.index))
            digest = hash(tuple((p.name, p.value) for p in self.params.all())) & 0x7FFFFFFF
            ep.link.send(mav.param_value_encode(b"_HASH_CHECK", encode_param_value(digest, MAV_PARAM_TYPE_INT32), MAV_PARAM_TYPE_INT32, len(self.params), 65535))
            return
        name = _param_name(msg.param_id)
        if kind == "PARAM_REQUEST_READ":
            p = self.params.by_index(int(msg.param_index)) if msg.param_index >= 0 else self.params.lookup(name)
            if p is not None:
                ep.link.send(self._param_msg(mav, p.name, p.value, p.param_type, p.index))
            return
        # PARAM_SET
        p = self.params.lookup(name)
        if p is None:
            self.status.announce(SEVERITY_NOTICE, f"Parameter {name} not found")
            return
        value = decode_param_value(float(msg.param_value), p.param_type)
        if not math.isfinite(value):
            self.status.announce(SEVERITY_WARNING, f"Parameter {name}: refused non-finite value")
            ep.link.send(self._param_msg(mav, p.name, p.value, p.param_type, p.index))
            return
        p = self.params.set(name, value)
        if name.startswith(("MPC_", "MC_")):
            from sitl.position_control import PositionControlGains
            self.vehicle.controller.gains = PositionControlGains.from_params(self.params)
        log.info("parameter %s set to %g", name, p.value)
        # PX4 answers a PARAM_SET twice.
        for _ in range(2):
            ep.link.send(self._param_msg(mav, p.name, p.value, p.param_type, p.index))


def _param_name(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()
