"""What the mock autopilot does with what it hears: messages, commands and offboard setpoints.

Why its own class: PX4 reads every link in ``MavlinkReceiver`` (``src/modules/mavlink/mavlink_receiver.cpp``):
``handle_message`` dispatches on the message id, COMMAND_LONG/INT become ``vehicle_command`` for commander
and navigator (whose verdict comes back as the COMMAND_ACK), the SET_POSITION_TARGET_* and
SET_ATTITUDE_TARGET handlers publish the offboard setpoints, and a GCS HEARTBEAT marks the link as
heard by a ground station.  :class:`MavlinkReceiver` is that reader; it changes the vehicle only
through commander, navigator, the shared :class:`~sitl.status.VehicleStatus` and
:class:`~sitl.setpoint_receiver.OffboardSetpoints`, and answers on the link the request came from.  How a type mask is read is
:mod:`sitl.setpoint_receiver`'s business; parameters are :mod:`sitl.mavlink_parameters`'.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from flightstack.px4_modes import Px4Mode
from sitl import messages, setpoint_receiver
from sitl.commander import ACCEPTED, DENIED, TEMPORARILY_REJECTED, UNSUPPORTED
from sitl.link_endpoint import LinkEndpoint
from sitl.mavlink_parameters import PARAM_KINDS, ParameterService
from sitl.position_control import TrajectorySetpoint
from sitl.setpoint_receiver import Dropped
from sitl.status import SEVERITY_CRITICAL, SEVERITY_INFO, HomeRecord
from sitl.telemetry import MESSAGE_IDS, NAME_BY_ID

if TYPE_CHECKING:
    from sitl.autopilot import MockAutopilot

log = logging.getLogger("sitl.autopilot")

Message = mavlink.MAVLink_message

ARM_FORCE_MAGIC = 21196.0  # COMPONENT_ARM_DISARM param2 that skips the checks
MAX_REPOSITION_M = 50_000.0
SETPOINT_WARNING_PERIOD_S = 5.0

# The message each request command asks for; REQUEST_MESSAGE names it in param1.
_REQUESTED_IDS = {
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: MESSAGE_IDS["PROTOCOL_VERSION"],
    mavlink.MAV_CMD_GET_HOME_POSITION: mavlink.MAVLINK_MSG_ID_HOME_POSITION,
}


@dataclass(frozen=True)
class _Command:
    """A COMMAND_LONG or COMMAND_INT with its seven parameters (COMMAND_INT's x and y in degrees)."""

    msg: Message
    params: list[float]
    frame: int  # COMMAND_INT's frame; COMMAND_LONG's positions are global (altitude AMSL)

    @classmethod
    def of(cls, msg: Message) -> _Command:
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            return cls(msg, [*p, msg.x / 1e7, msg.y / 1e7, msg.z], msg.frame)
        return cls(msg, [*p, msg.param5, msg.param6, msg.param7], mavlink.MAV_FRAME_GLOBAL)

    def int_param(self, index: int, default: int) -> int:
        value = self.params[index]
        return int(value) if math.isfinite(value) else default


CommandHandler = Callable[[LinkEndpoint, _Command], None]


class MavlinkReceiver:
    """PX4's ``MavlinkReceiver`` for the mock: reads both links and acts on what arrives."""

    def __init__(self, ap: MockAutopilot, lock: threading.Lock) -> None:
        self._ap = ap
        self._lock = lock
        self._config = ap.config
        self._status = ap.status
        self._commander = ap.commander
        self._navigator = ap.navigator
        self._vehicle = ap.vehicle
        self._frame = ap.frame
        self._offboard = ap.offboard
        self._streams = ap.streams
        self.parameters = ParameterService(ap.params, ap.status, ap.vehicle)
        self._commands = self._command_table()

    # --- reading the links -----------------------------------------------------------------------
    def receive_all(self) -> None:
        """Handle what has arrived on every link, each message under the autopilot's lock."""
        for ep in self._ap.endpoints:
            ep.link.flush_delayed()
            for msg in ep.link.receive():
                try:
                    with self._lock:
                        self.handle(ep, msg)
                except Exception:  # a malformed but CRC-valid message must never stop the autopilot
                    log.exception("error handling %s", msg.get_type())
            ep.mission.poll()

    def _targets_us(self, msg: Message) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self._config.system_id) and tc in (0, 1)

    def handle(self, ep: LinkEndpoint, msg: Message) -> None:
        """``MavlinkReceiver::handle_message``: one message from ``ep``'s link."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self._heartbeat(ep, msg)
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
        elif kind in PARAM_KINDS:
            self.parameters.handle(ep.link, msg)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                ep.link.send(ep.link.mav.timesync_encode(self._status.time_us * 1000, msg.ts1))
        elif kind == "SET_MODE":
            mode = Px4Mode.from_custom_mode(int(msg.custom_mode))
            if mode is not None:
                self._commander.set_mode(mode)
        elif kind == "MISSION_SET_CURRENT":
            if self._navigator.set_current(int(msg.seq)):
                self._streams.send_mission_current()
        elif kind == "FILE_TRANSFER_PROTOCOL":
            self._nak_ftp(ep, msg)
        else:
            ep.mission.handle(msg)

    def _heartbeat(self, ep: LinkEndpoint, msg: Message) -> None:
        ep.link.last_partner_heartbeat_wall_s = time.monotonic()
        if msg.type == mavlink.MAV_TYPE_GCS:
            ep.heard_gcs(ep.link.last_partner_heartbeat_wall_s, self._status.time_s)

    def _nak_ftp(self, ep: LinkEndpoint, msg: Message) -> None:
        """We have no file system: answer every FTP request with NAK (FileNotFound)."""
        payload = bytes(msg.payload)
        if len(payload) < 12:
            return
        seq = int.from_bytes(payload[0:2], "little")
        opcode = payload[3]
        reply = bytearray(251)
        reply[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        reply[2] = payload[2]
        reply[3] = mavlink.MAV_FTP_OPCODE_NAK
        reply[4] = 1  # size
        reply[5] = opcode  # req_opcode
        reply[12] = mavlink.MAV_FTP_ERR_FILENOTFOUND
        ep.link.send(ep.link.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)))

    # --- commands --------------------------------------------------------------------------------
    def _ack(self, ep: LinkEndpoint, cmd: _Command, result: int, progress: int = 0) -> None:
        msg = cmd.msg
        ep.link.send(ep.link.mav.command_ack_encode(msg.command, result, progress, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _handle_command(self, ep: LinkEndpoint, msg: Message) -> None:
        cmd = _Command.of(msg)
        handler = self._commands.get(int(msg.command))
        if handler is None:
            self._ack(ep, cmd, UNSUPPORTED)
        else:
            handler(ep, cmd)

    def _command_table(self) -> dict[int, CommandHandler]:
        """The commands the mock answers (``MavlinkReceiver::handle_message_command_both``, commander's switch)."""
        def answer(verdict: Callable[[_Command], int]) -> CommandHandler:
            return lambda ep, cmd: self._ack(ep, cmd, verdict(cmd))

        commander = self._commander
        return {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: answer(self._arm_disarm),
            mavlink.MAV_CMD_DO_SET_MODE: self._do_set_mode,
            mavlink.MAV_CMD_NAV_TAKEOFF: answer(lambda cmd: self._takeoff(cmd.params)),
            mavlink.MAV_CMD_NAV_LAND: answer(self._nav_land),
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: answer(lambda cmd: commander.set_mode(Px4Mode.RTL, intended=False)),
            mavlink.MAV_CMD_MISSION_START: answer(self._mission_start),
            mavlink.MAV_CMD_DO_REPOSITION: answer(lambda cmd: self._reposition(cmd.params, cmd.frame)),
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._set_mission_current,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_message_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._request_message,
            mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: self._request_message,
            mavlink.MAV_CMD_GET_HOME_POSITION: self._request_message,
            mavlink.MAV_CMD_DO_CHANGE_SPEED: answer(self._change_speed),
            mavlink.MAV_CMD_DO_SET_HOME: answer(lambda cmd: self._set_home(cmd.params)),
            mavlink.MAV_CMD_DO_FLIGHTTERMINATION: answer(self._flight_termination),
        }

    def _arm_disarm(self, cmd: _Command) -> int:
        arm, param2 = cmd.params[0], cmd.params[1]
        force = abs(param2 - ARM_FORCE_MAGIC) < 0.5
        if not math.isfinite(arm):
            return DENIED
        return self._commander.arm(force) if arm > 0.5 else self._commander.disarm(force)

    def _do_set_mode(self, ep: LinkEndpoint, cmd: _Command) -> None:
        # PX4: mavlink receiver ACKs first, commander sends its real verdict second.
        self._ack(ep, cmd, ACCEPTED)
        mode = Px4Mode.from_main_sub(cmd.int_param(1, -1), cmd.int_param(2, 0))
        self._ack(ep, cmd, DENIED if mode is None else self._commander.set_mode(mode))

    def _nav_land(self, cmd: _Command) -> int:
        # Commander::handle_command, VEHICLE_CMD_NAV_LAND: "Landing at current position" once the
        # transition to AUTO_LAND is taken, "Landing denied! Please land manually" if not.
        result = self._commander.set_mode(Px4Mode.LAND, intended=False)
        if result == ACCEPTED:
            self._status.announce(SEVERITY_INFO, "Landing at current position")
        return result

    def _mission_start(self, cmd: _Command) -> int:
        first = cmd.int_param(0, 0)
        if self._navigator.mission and first > 0:
            self._navigator.set_current(first)
        return self._commander.set_mode(Px4Mode.MISSION)

    def _set_mission_current(self, ep: LinkEndpoint, cmd: _Command) -> None:
        seq = cmd.params[0]
        ok = math.isfinite(seq) and self._navigator.set_current(int(seq))
        self._ack(ep, cmd, ACCEPTED if ok else DENIED)
        if ok:
            self._streams.send_mission_current()

    def _set_message_interval(self, ep: LinkEndpoint, cmd: _Command) -> None:
        """SET_MESSAGE_INTERVAL changes the rate on the asking link only."""
        msg_id, interval_us = cmd.params[0], cmd.params[1]
        name = NAME_BY_ID.get(int(msg_id)) if math.isfinite(msg_id) else None
        ok = name is not None and math.isfinite(interval_us) and ep.streams.set_interval(name, interval_us, self._status.time_s)
        self._ack(ep, cmd, ACCEPTED if ok else DENIED)

    def _get_message_interval(self, ep: LinkEndpoint, cmd: _Command) -> None:
        msg_id = cmd.params[0]
        name = NAME_BY_ID.get(int(msg_id)) if math.isfinite(msg_id) else None
        if name is None:
            self._ack(ep, cmd, DENIED)
            return
        self._ack(ep, cmd, ACCEPTED)
        ep.link.send(ep.link.mav.message_interval_encode(int(msg_id), ep.streams.interval_us(name)))

    def _request_message(self, ep: LinkEndpoint, cmd: _Command) -> None:
        """REQUEST_MESSAGE and the older request commands: ACK, then the message on the asking link."""
        msg_id = _REQUESTED_IDS.get(int(cmd.msg.command), cmd.int_param(0, -1))
        reply = self._requested_message(ep.link.mav, msg_id)
        if reply is None:
            self._ack(ep, cmd, UNSUPPORTED if msg_id not in NAME_BY_ID else DENIED)
        else:
            self._ack(ep, cmd, ACCEPTED)
            ep.link.send(reply)

    def _requested_message(self, mav: mavlink.MAVLink, msg_id: int) -> Message | None:
        st = self._status
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return messages.autopilot_version(mav, self._config.system_id)
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            return messages.home_position(mav, st, st.time_us)
        if msg_id == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            if not st.estimator_ok:
                return None
            lat, lon, alt = self._config.home
            return messages.gps_global_origin(mav, lat, lon, alt, st.time_us)
        if msg_id == MESSAGE_IDS["PROTOCOL_VERSION"]:
            return mav.protocol_version_encode(200, 100, 200, [0] * 8, [0] * 8)
        name = NAME_BY_ID.get(msg_id)
        if name is None:
            return None
        return self._streams.build_stream(mav, name)

    def _change_speed(self, cmd: _Command) -> int:
        speed = cmd.params[1]
        if not (math.isfinite(speed) and speed > 0):
            return DENIED
        self._navigator.cruise_override_m_s = float(speed)
        return ACCEPTED

    def _flight_termination(self, cmd: _Command) -> int:
        if math.isfinite(cmd.params[0]) and cmd.params[0] > 0.5:
            self._commander.flight_terminated = True
            self._commander.disarm(True, "Flight termination active")
        return ACCEPTED

    def _takeoff(self, p: list[float]) -> int:
        st = self._status
        if st.in_air and st.nav_mode != Px4Mode.TAKEOFF:
            st.announce(SEVERITY_CRITICAL, "Takeoff denied! Already in air")
            return TEMPORARILY_REJECTED
        if math.isfinite(p[6]):
            altitude = p[6] - self._home_altitude()
            if not 0.5 <= altitude <= 500.0:
                st.announce(SEVERITY_CRITICAL, f"Takeoff denied: altitude {altitude:.1f} m above home out of range")
                return DENIED
            self._navigator.requested_takeoff_alt_m = altitude
        else:
            self._navigator.requested_takeoff_alt_m = math.nan  # "Using default takeoff altitude" when it flies
        return self._commander.set_mode(Px4Mode.TAKEOFF, intended=False)

    def _home_altitude(self) -> float:
        """Home's altitude AMSL, the configured one before home is set."""
        home = self._status.home
        return home.altitude_amsl_m if home else self._config.home[2]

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
        st = self._status
        target = self._reposition_target(p, frame)
        if target is None:
            return DENIED
        flags = int(p[1]) if math.isfinite(p[1]) else 0
        if flags == mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
            verdict = self._commander.set_mode(Px4Mode.LOITER)
            self._ap.apply_activation()
        else:
            verdict = UNSUPPORTED
        if st.armed and st.nav_mode == Px4Mode.LOITER:
            yaw = p[3] if math.isfinite(p[3]) else math.nan  # PX4 takes param4 in radians (MAVSDK sends radians)
            speed = p[0] if math.isfinite(p[0]) and p[0] > 0 else None
            self._navigator.activate(Px4Mode.LOITER, st, self._ap.est_pos, self._ap.est_vel, self._vehicle.state.yaw_rad)
            self._navigator.go_to(st, target, yaw, speed)
        return verdict

    def _reposition_target(self, p: list[float], frame: int) -> np.ndarray | None:
        """The local NED point of a DO_REPOSITION; NaN fields keep the current position (navigator_main.cpp).

        None for a target the mock refuses (coordinates out of range, over 50 km away).
        """
        lat, lon, alt = p[4], p[5], p[6]
        cur_lat, cur_lon, cur_alt = self._ap.global_estimate()
        if not math.isfinite(lat) or not math.isfinite(lon) or (lat == 0 and lon == 0):
            lat, lon = cur_lat, cur_lon
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return None
        if not math.isfinite(alt):
            alt = cur_alt
        elif frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            alt = self._home_altitude() + alt
        target = self._frame.to_ned(lat, lon, alt)
        if float(np.linalg.norm(target - self._ap.est_pos)) > MAX_REPOSITION_M:
            self._status.announce(SEVERITY_CRITICAL, "Reposition denied: target too far")
            return None
        return target

    def _set_home(self, p: list[float]) -> int:
        st = self._status
        if p[0] > 0.5:
            if st.estimator_ok:
                self._ap.set_home_here()
                return ACCEPTED
            return TEMPORARILY_REJECTED
        lat, lon, alt = p[4], p[5], p[6]
        if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt) and -90 <= lat <= 90 and -180 <= lon <= 180):
            return DENIED
        st.home = HomeRecord(lat, lon, alt, self._frame.to_ned(lat, lon, alt), 0.0)
        self._streams.send_home()
        return ACCEPTED

    # --- offboard setpoints ----------------------------------------------------------------------
    def _drop_setpoint(self, dropped: Dropped) -> None:
        """Count a setpoint message that is not used and say why (at most every 5 s, not at the stream's rate)."""
        off = self._offboard
        off.ignored += 1
        if self._status.time_s - off.warned_s > SETPOINT_WARNING_PERIOD_S:
            off.warned_s = self._status.time_s
            self._status.announce(dropped.severity, dropped.text)
        log.debug("offboard setpoint dropped: %s", dropped.text)

    def _take_position_target(self, result: TrajectorySetpoint | Dropped | None) -> None:
        """Use what the receiver made of a SET_POSITION_TARGET_*: a setpoint is a sign of life."""
        if isinstance(result, Dropped):
            self._drop_setpoint(result)
        elif result is not None:
            off = self._offboard
            off.position, off.attitude, off.rates = result, None, None
            self._mark_offboard_signal()

    def _mark_offboard_signal(self) -> None:
        """A setpoint that counts as a sign of life arrived now (resets the offboard-loss timer)."""
        self._commander.last_offboard_setpoint_s = self._status.time_s
        self._status.offboard_signal = True

    def _vehicle_attitude(self) -> tuple[float, float, float]:
        roll, pitch = self._vehicle.state.roll_pitch_rad
        return roll, pitch, self._vehicle.state.yaw_rad

    def _handle_setpoint_local(self, msg: Message) -> None:
        self._take_position_target(setpoint_receiver.local_ned(msg, self._vehicle_attitude()))

    def _handle_setpoint_global(self, msg: Message) -> None:
        st = self._status
        frame = self._frame if st.estimator_ok else None
        home_alt = st.home.altitude_amsl_m if st.home else None
        terrain_alt = home_alt if home_alt is not None else self._config.home[2]
        self._take_position_target(setpoint_receiver.global_int(msg, frame, home_alt, terrain_alt))

    def _handle_attitude_target(self, msg: Message) -> None:
        """SET_ATTITUDE_TARGET: an attitude or body rates, with normalised thrust, as PX4 offboard takes it."""
        result = setpoint_receiver.attitude_target(msg)
        if isinstance(result, Dropped):
            self._drop_setpoint(result)
            return
        if result is None:
            return  # PX4 drops a message that ignores both the attitude and the roll/pitch rates, silently
        off = self._offboard
        if result.attitude_rad is not None:
            off.attitude = (*result.attitude_rad, result.thrust)
            off.rates = None
        else:
            if off.rates is None or off.attitude is None:
                off.attitude = (*self._vehicle_attitude(), result.thrust)  # rates start from here
            roll, pitch, yaw, _ = off.attitude
            off.attitude = (roll, pitch, yaw, result.thrust)
            off.rates = tuple(0.0 if math.isnan(r) else r for r in result.body_rates_rad_s)
        off.position = None
        self._mark_offboard_signal()
