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
:class:`~sitl.status.VehicleStatus`.  The mavlink module is split as PX4
splits it: :class:`~sitl.mavlink_receiver.MavlinkReceiver` (incoming messages
and commands), :class:`~sitl.stream_scheduler.StreamScheduler` (streams and
texts out), :class:`~sitl.mavlink_parameters.ParameterService` and one
:class:`~sitl.link_endpoint.LinkEndpoint` per port.  :class:`MockAutopilot`
is the composition: configuration, threads, the step loop and the vehicle's
state machine around commander and navigator.
"""

from __future__ import annotations

import logging
import math
import select
import threading
import time
from typing import Self

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from flightstack.local_frame import LocalFrame
from flightstack.mission_items import MissionItem
from flightstack.px4_modes import Px4Mode
from sitl.autopilot_config import PX4_DEFAULT_HOME, AutopilotSnapshot, SitlConfig
from sitl.commander import Commander
from sitl.estimator import PositionEstimator
from sitl.faults import FaultInjection
from sitl.link_endpoint import LinkEndpoint
from sitl.lockstep import LockstepGate
from sitl.mavlink_link import MavlinkLink
from sitl.mavlink_receiver import MavlinkReceiver
from sitl.navigator import Navigator, Phase
from sitl.position_control import TrajectorySetpoint
from sitl.px4_params import ParameterStore
from sitl.setpoint_receiver import OffboardSetpoints
from sitl.simulated_vehicle import SimulatedVehicle
from sitl.status import LANDED_IN_AIR, LANDED_ON_GROUND, LANDED_TAKEOFF, SEVERITY_INFO, HomeRecord, VehicleStatus
from sitl.stream_scheduler import StreamScheduler
from sitl.telemetry import GCS_LINK_RATES_HZ, ONBOARD_LINK_RATES_HZ

__all__ = ["PX4_DEFAULT_HOME", "AutopilotSnapshot", "MockAutopilot", "SitlConfig"]

log = logging.getLogger("sitl.autopilot")

# How far simulated time may fall behind its wall-clock target before the mock lets it slip.
MAX_SIM_LAG_S = 0.1

# Physics steps run back to back before the links are read again.
_MAX_STEPS_PER_CYCLE = 50
_STEPS_BETWEEN_READS = 5


class MockAutopilot:
    """PX4-faithful MAVLink autopilot; ``start()`` runs it in a background thread."""

    def __init__(self, config: SitlConfig | None = None, faults: FaultInjection | None = None,
                 lockstep: LockstepGate | None = None) -> None:
        self.config = config or SitlConfig()
        self.lockstep = lockstep  # set: simulated time waits for the loop that flies us (sitl.lockstep)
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
        self.offboard = OffboardSetpoints()
        self.last_setpoint = TrajectorySetpoint()  # what the controller flew last (POSITION_TARGET_LOCAL_NED)
        self.est_pos = np.zeros(3)  # the estimate the controller and the telemetry use
        self.est_vel = np.zeros(3)
        self._geofence: list[MissionItem] = []
        self._rally: list[MissionItem] = []
        self._boot_param_pushed = False
        self._endpoints: list[LinkEndpoint] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._started = threading.Event()
        self._error: BaseException | None = None
        self.wall_start_s = 0.0
        self.sim_lag_s = 0.0
        self.streams = StreamScheduler(self)
        self.receiver = MavlinkReceiver(self, self._lock)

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
        self._endpoints = [self._endpoint(api, ONBOARD_LINK_RATES_HZ), self._endpoint(gcs, GCS_LINK_RATES_HZ)]
        log.info(
            "instance %d (system id %d): API link udp %d -> %s:%d, GCS link udp %d -> %s:%d, home %.6f, %.6f, %.1f m, speedup %g",
            cfg.instance, cfg.system_id, cfg.api_local_port, cfg.host, cfg.api_remote_port,
            cfg.gcs_local_port, cfg.host, cfg.gcs_remote_port, *cfg.home, cfg.speedup,
        )

    def _endpoint(self, link: MavlinkLink, rates: dict[str, float]) -> LinkEndpoint:
        return LinkEndpoint(link, rates, self._mission_items, self._store_mission, self._announce_now)

    @property
    def endpoints(self) -> list[LinkEndpoint]:
        """The open links (API first, then GCS); empty before :meth:`open_links` and after :meth:`stop`."""
        return self._endpoints

    def start(self) -> Self:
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
        self._close_links()

    def _close_links(self) -> None:
        for ep in self._endpoints:
            ep.link.close()
        self._endpoints = []

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def run_forever(self) -> None:
        """Run in the calling thread until :meth:`request_stop` (the CLI's way)."""
        self.open_links()
        try:
            self._run()
        finally:
            self._close_links()

    def request_stop(self) -> None:
        self._stop.set()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def snapshot(self) -> AutopilotSnapshot:
        with self._lock:
            s = self.vehicle.state
            st = self.status
            return AutopilotSnapshot(
                st.time_s, st.armed, st.nav_mode, st.user_mode, st.landed_state, st.failsafe,
                s.position_ned_m.copy(), s.velocity_ned_m_s.copy(), s.yaw_rad, self.battery_fraction(),
                self.offboard.ignored, sum(ep.link.stats.bad_data for ep in self._endpoints),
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
        speedup = self.config.speedup
        gate = self.lockstep
        self.wall_start_s = time.monotonic()
        sim_base_s = self.status.time_s
        wall_base_s = self.wall_start_s
        pace = speedup
        self._started.set()
        socks = [ep.link for ep in self._endpoints] + ([gate.wake_socket] if gate is not None else [])
        while not self._stop.is_set():
            now = time.monotonic()
            if gate is not None and min(speedup, gate.max_pace()) != pace:  # a real-time section began or ended
                pace, sim_base_s, wall_base_s = min(speedup, gate.max_pace()), self.status.time_s, now
            paced = sim_base_s + (now - wall_base_s) * pace
            limit = gate.limit_s(now) if gate is not None else math.inf
            if math.isfinite(limit):  # up to the first physics step at or past the grant: its waiter must wake
                limit = self.status.time_s + max(0, math.ceil((limit - self.status.time_s) / self.dt_s - 1e-6)) * self.dt_s
            self._catch_up(min(paced, limit))
            held = limit < paced
            if held:
                # Waiting for the loop: the wall pacing starts again from here when the next grant comes.
                sim_base_s, wall_base_s = self.status.time_s, time.monotonic()
            elif paced - self.status.time_s > MAX_SIM_LAG_S:
                # The CPU cannot keep up (or the process was starved): let simulated time slow
                # down instead of bursting ahead, as PX4's lockstep waits for its simulator.
                # A burst would age every client's last setpoint by the whole stall at once.
                self.sim_lag_s += paced - self.status.time_s
                sim_base_s = self.status.time_s
                wall_base_s = time.monotonic()
            self.receiver.receive_all()
            if held and self.status.time_s + self.dt_s > limit + 1e-9:
                wait_s = 0.05  # until a grant (the wake socket) or a message arrives
            else:
                wait_s = max(0.0, (self.status.time_s + self.dt_s - (sim_base_s + (time.monotonic() - wall_base_s) * pace)) / pace)
            if wait_s > 0:
                started = time.monotonic()
                try:
                    select.select(socks, [], [], min(wait_s, 0.05))
                except (OSError, ValueError):
                    time.sleep(min(wait_s, 0.05))
                if gate is not None:
                    gate.drain_wakeups()
                    if held:
                        gate.held_wall_s += time.monotonic() - started

    def _catch_up(self, target_sim_s: float) -> None:
        """Step the simulation up to ``target_sim_s`` (at most 50 steps), reading the links every 5 steps."""
        steps = 0
        gate = self.lockstep
        links = [ep.link for ep in self._endpoints] if gate is not None else []
        for link in links:  # in lockstep a cycle's messages go as one datagram per link (MavlinkLink.start_bundle)
            link.start_bundle()
        try:
            while self.status.time_s + self.dt_s <= target_sim_s + 1e-9 and steps < _MAX_STEPS_PER_CYCLE:
                if gate is not None and steps and self.status.time_s >= gate.limit_s(time.monotonic()) - 1e-9:
                    break  # a grant arrived mid-cycle, at or behind the time already reached: hold here
                with self._lock:
                    self._step()
                steps += 1
                if steps % _STEPS_BETWEEN_READS == 0:
                    self.receiver.receive_all()
        finally:
            for link in links:
                link.flush_bundle()
        if gate is not None and steps:
            gate.passed(self.status.time_s, time.monotonic())  # after the flush: a woken loop finds the telemetry sent

    # --- simulation step -------------------------------------------------------------------
    def _step(self) -> None:
        dt = self.dt_s
        st = self.status
        st.time_s += dt
        self._boot_sequence()
        truth = self.vehicle.state
        self.est_pos = self.estimator.update(dt, truth.position_ned_m)
        self.est_vel = truth.velocity_ned_m_s.copy()
        gps_available = not self.faults.gps_lost and st.time_s >= self.config.boot_time_s * 0.4
        on_ground = truth.on_ground
        self.commander.update(on_ground, self.battery_fraction(), gps_available)
        self.commander.apply_pending_failsafe()
        self._detect_liftoff(on_ground)
        self.apply_activation()
        self.vehicle.armed = st.armed
        setpoint = self._current_setpoint()
        self.last_setpoint = setpoint
        self._fly(dt, setpoint, truth.on_ground)
        self._after_navigation()
        self.streams.send_due()

    def _fly(self, dt: float, setpoint: TrajectorySetpoint, on_ground: bool) -> None:
        """One physics step: an offboard attitude, the position loop, or motors off (disarmed)."""
        st = self.status
        if not st.armed:
            self.vehicle.model.step(dt, np.zeros(3), 0.0, armed=False)
            self.vehicle.controller.reset()
            return
        if st.nav_mode == Px4Mode.OFFBOARD and self.offboard.attitude is not None:
            self.vehicle.attitude_step(dt, *self.offboard.attitude_step(dt))
            return
        landed = st.landed_state == LANDED_ON_GROUND and on_ground
        if self.navigator.phase == Phase.SPOOLUP or (landed and not self._climb_commanded(setpoint)):
            self.vehicle.controller.reset()  # PX4 holds the integrators at zero while landed
        self.vehicle.physics_step(dt, setpoint)

    def _boot_sequence(self) -> None:
        """GPS fix, EKF origin, home, "Ready for takeoff!" as PX4 SITL does in its first seconds."""
        st = self.status
        boot = self.config.boot_time_s
        if not self._boot_param_pushed and st.time_s >= 0.5:
            # PX4 pushes one PARAM_VALUE unrequested at boot (baro calibration offset).
            self._boot_param_pushed = True
            p = self.params.lookup("CAL_BARO0_OFF")
            if p is not None:
                self.streams.broadcast(lambda mav: self.receiver.parameters.value_msg(mav, p))
        if not st.gps_ok and not self.faults.gps_lost and st.time_s >= boot * 0.4 and not st.estimator_ok:
            st.gps_ok = True
        if st.gps_ok and not st.estimator_ok and st.time_s >= boot * 0.6:
            st.estimator_ok = True
            st.announce(SEVERITY_INFO, "EKF origin set")
            self.streams.send_origin()
        if st.estimator_ok and st.home is None and st.time_s >= boot * 0.85:
            self.set_home_here()
        if st.home is not None and not st.ready_announced and st.time_s >= boot:
            st.ready_announced = True
            st.announce(SEVERITY_INFO, "Ready for takeoff!")

    def set_home_here(self) -> None:
        """Home where the vehicle is (on the ground below it), announced on every link."""
        pos = self.vehicle.state.position_ned_m
        local = np.array([pos[0], pos[1], min(pos[2], 0.0) + self.config.home_local_z_m])
        lat, lon, alt = self.frame.to_global(local)
        self.status.home = HomeRecord(lat, lon, alt, local, self.vehicle.state.yaw_rad)
        self.streams.send_home()

    def _detect_liftoff(self, on_ground: bool) -> None:
        st = self.status
        if st.armed and st.landed_state == LANDED_ON_GROUND and not on_ground and -self.vehicle.state.position_ned_m[2] > 0.3:
            st.landed_state = LANDED_TAKEOFF if st.nav_mode == Px4Mode.TAKEOFF else LANDED_IN_AIR
            if not (math.isfinite(st.takeoff_started_s) and st.takeoff_started_s >= st.arm_time_s):
                st.takeoff_started_s = st.time_s

    def apply_activation(self) -> None:
        """Start the navigator on the mode commander has just switched to, if it is one the navigator flies."""
        mode = self.commander.pending_activation
        if mode is None:
            return
        self.commander.pending_activation = None
        st = self.status
        if mode.is_auto:
            if mode == Px4Mode.LOITER and self.navigator.phase == Phase.GOTO and st.in_air:
                return  # a reposition in progress keeps flying
            if st.armed or mode == Px4Mode.LOITER:
                self.navigator.activate(mode, st, self.est_pos, self.est_vel, self.vehicle.state.yaw_rad)
        elif mode == Px4Mode.OFFBOARD:
            self.navigator.phase = Phase.IDLE

    def _current_setpoint(self) -> TrajectorySetpoint:
        st = self.status
        if st.armed and st.nav_mode == Px4Mode.OFFBOARD and self.offboard.position is not None:
            return self.offboard.position
        if st.armed and st.nav_mode.is_auto:  # OFFBOARD is not an AUTO mode
            return self._auto_setpoint()
        return TrajectorySetpoint(position_ned_m=self.est_pos.copy(), yaw_rad=self.vehicle.state.yaw_rad)

    def _auto_setpoint(self) -> TrajectorySetpoint:
        """The navigator's setpoint; armed on the ground in TAKEOFF or MISSION, the mode starts flying."""
        st = self.status
        pos, vel, yaw = self.est_pos, self.est_vel, self.vehicle.state.yaw_rad
        nav = self.navigator
        if st.landed_state == LANDED_ON_GROUND and nav.phase not in (Phase.SPOOLUP,):
            # Armed on the ground in TAKEOFF or MISSION (mode chosen before arming): start flying it,
            # but never restart a mission that has finished (it ends landed, then disarms).
            restart_ok = st.nav_mode == Px4Mode.TAKEOFF or not nav.progress.finished
            if st.nav_mode in (Px4Mode.TAKEOFF, Px4Mode.MISSION) and nav.phase == Phase.IDLE and restart_ok:
                nav.activate(st.nav_mode, st, pos, vel, yaw)
            if nav.phase not in (Phase.SPOOLUP, Phase.CLIMB):
                # On the ground, idle: push down gently so the vehicle stays put.
                return TrajectorySetpoint(velocity_ned_m_s=np.array([0.0, 0.0, 0.5]), yaw_rad=yaw)
        return nav.update(st, pos, vel, yaw)

    @staticmethod
    def _climb_commanded(setpoint: TrajectorySetpoint) -> bool:
        """True if the setpoint asks to go up (otherwise a landed vehicle stays put)."""
        p, v, a = setpoint.arrays()
        return bool((np.isfinite(p[2]) and p[2] < -0.2) or (np.isfinite(v[2]) and v[2] < -0.05) or (np.isfinite(a[2]) and a[2] < -0.1))

    def _after_navigation(self) -> None:
        events, self.navigator.events = self.navigator.events, []
        for ev in events:
            self._on_navigator_event(ev, events)
        self.streams.resend_reached()
        if self.status.landed_state == LANDED_ON_GROUND and self.navigator.is_landing:
            self.navigator.on_landed()

    def _on_navigator_event(self, ev: str, events: list[str]) -> None:
        """Commander's side of what the navigator reports (PX4's ``navigator_mission_result``)."""
        st = self.status
        if ev == "takeoff_done" and st.nav_mode == Px4Mode.TAKEOFF:
            # PX4 hands over to Hold (AUTO.LOITER) while still climbing.
            st.set_nav_mode(Px4Mode.LOITER)
            if st.user_mode in (Px4Mode.TAKEOFF,):
                st.set_user_mode(Px4Mode.LOITER)
        elif ev.startswith("reached:"):
            self.streams.report_reached(int(ev.split(":")[1]))
        elif ev == "mission_finished":
            self.streams.send_mission_current()
            if st.in_air and st.nav_mode == Px4Mode.MISSION and "rtl_requested" not in events:
                # PX4 (v1.17 SITL, measured): "Mission finished, loitering", then the mode is AUTO.LOITER
                # (the navigator reports the mission mode completed; commander takes Hold).
                st.set_nav_mode(Px4Mode.LOITER)
                st.set_user_mode(Px4Mode.LOITER)
                self.navigator.activate(Px4Mode.LOITER, st, self.est_pos, self.est_vel, self.vehicle.state.yaw_rad)
        elif ev == "rtl_requested":
            st.set_user_mode(Px4Mode.LOITER)
            st.set_nav_mode(Px4Mode.RTL)
            st.announce(SEVERITY_INFO, "Returning to launch")
            self.navigator.activate(Px4Mode.RTL, st, self.est_pos, self.est_vel, self.vehicle.state.yaw_rad)

    def battery_fraction(self) -> float:
        """The remaining charge, 0-1 (the fault injection's override if set)."""
        override = self.faults.battery_remaining_override
        if override is not None:
            return max(0.0, min(1.0, float(override)))
        return self.vehicle.model.battery_remaining_fraction()

    def global_estimate(self) -> tuple[float, float, float]:
        """The estimated position as latitude, longitude (deg) and altitude AMSL (m)."""
        return self.frame.to_global(self.est_pos)

    def _announce_now(self, severity: int, text: str) -> None:
        self.status.announce(severity, text)

    # --- mission storage (callbacks of MissionProtocol) -------------------------------------
    def _mission_items(self, mission_type: int) -> list[MissionItem]:
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            return list(self.navigator.mission)
        if mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            return list(self._geofence)
        if mission_type == mavlink.MAV_MISSION_TYPE_RALLY:
            return list(self._rally)
        return []

    def _store_mission(self, mission_type: int, items: list[MissionItem]) -> None:
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            if self.status.nav_mode == Px4Mode.MISSION and self.status.armed and items != self.navigator.mission:
                log.info("mission replaced while flying it")
            self.navigator.set_mission(items)
            self.commander.mission_valid = bool(items)
            self.streams.send_mission_current()
        elif mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            self._geofence = items
        elif mission_type == mavlink.MAV_MISSION_TYPE_RALLY:
            self._rally = items
