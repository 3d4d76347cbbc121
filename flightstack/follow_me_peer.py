"""The target endpoint's vehicle face: what a Follow-Me sender must see before it sends.

Why: MAVSDK's follow_me plugin sends FOLLOW_TARGET only while the HEARTBEAT of the
system it talks to says AUTO.FOLLOW_TARGET (``follow_me_impl.cpp``:
``process_heartbeat`` / ``send_target_location``), its ``start()`` and ``stop()``
are DO_SET_MODE commands that fail without a COMMAND_ACK, and on connecting it
reads PX4's FLW_TGT_* parameters; QGroundControl's follow-me also sends only to
a vehicle in that mode.  A silent endpoint is therefore never sent a fix by
either.  :class:`FollowMePeer` answers on the target link as PX4 would there:

* a HEARTBEAT each second (a PX4 quadrotor in AUTO.FOLLOW_TARGET while
  following, AUTO.LOITER after a Hold request; armed as the real vehicle is);
* DO_SET_MODE to AUTO.FOLLOW_TARGET is accepted (follow), to AUTO.LOITER or
  POSCTL accepted as a Hold request (MAVSDK's ``stop()``); any other mode and
  any other command are refused (DENIED / UNSUPPORTED), since this endpoint
  is not the vehicle: it cannot land it, arm it or fly it home;
* FLW_TGT_DST / HT / FA / RS / ALT_M / MAX_VEL are readable and report what
  the follower flies.  A PARAM_SET is answered with the value in use (the
  sender sees the set did not take) and a STATUSTEXT naming the option of
  ``buddydrone follow`` that sets it: the command line is what is flown, not
  a sender's default (MAVSDK's set_config() refuses heights under 8 m, so a
  sender's set would rarely be what the user chose).

The peer never blocks: :meth:`handle` and :meth:`tick` run on the receiver's
thread and only send datagrams; requests are queued for the follow loop.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from flightstack.param_encoding import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    decode_param_value,
    encode_param_value,
)
from flightstack.px4_modes import Px4Mode

__all__ = ["FOLLOW", "HOLD", "FollowMePeer", "FollowMePeerConfig"]

FOLLOW, HOLD = "follow", "hold"

# What PX4 sends in base_mode in its AUTO modes (custom, auto, guided, stabilize).
_PX4_AUTO_BASE_MODE = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
                       | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
_HOLD_MODES = (Px4Mode.LOITER, Px4Mode.POSCTL)


@dataclass(frozen=True)
class FollowMePeerConfig:
    """Who the endpoint says it is and what it reports as the FLW_TGT_* parameters."""

    system_id: int = 1  # PX4's, what follow-me senders expect of a vehicle; another where the sender also talks to the vehicle itself
    component_id: int = 1  # PX4's autopilot component (MAV_COMP_ID_AUTOPILOT1)
    heartbeat_period_s: float = 1.0  # PX4's HEARTBEAT rate; senders judge the vehicle's mode (AUTO.FOLLOW_TARGET) from it
    distance_m: float = 8.0  # FLW_TGT_DST
    height_m: float = 8.0  # FLW_TGT_HT
    angle_deg: float = 180.0  # FLW_TGT_FA
    responsiveness: float = 0.1  # FLW_TGT_RS: PX4's default; this follower has no such knob
    max_tangential_speed_m_s: float = 5.0  # FLW_TGT_MAX_VEL

    def parameters(self) -> list[tuple[str, float, int, str]]:
        """(name, value, MAVLink type, the ``follow`` option that sets it), in index order."""
        return [
            ("FLW_TGT_DST", self.distance_m, MAV_PARAM_TYPE_REAL32, "--distance-m"),
            ("FLW_TGT_HT", self.height_m, MAV_PARAM_TYPE_REAL32, "--height-m"),
            ("FLW_TGT_FA", self.angle_deg, MAV_PARAM_TYPE_REAL32, "--angle-deg"),
            ("FLW_TGT_RS", self.responsiveness, MAV_PARAM_TYPE_REAL32, ""),
            # 0: height above home, which is how the follower measures it
            ("FLW_TGT_ALT_M", 0.0, MAV_PARAM_TYPE_INT32, ""),
            ("FLW_TGT_MAX_VEL", self.max_tangential_speed_m_s, MAV_PARAM_TYPE_REAL32, ""),
        ]


def _whole(value) -> int | None:
    """A command parameter as the integer it encodes; None for NaN, infinities or junk."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return int(value) if math.isfinite(value) and abs(value) < 2**31 else None


class FollowMePeer:
    """Speaks the vehicle's side of the Follow-Me protocol on a pymavlink connection."""

    def __init__(self, conn, config: FollowMePeerConfig | None = None) -> None:
        self.config = config or FollowMePeerConfig()
        self._conn = conn
        self.mode = Px4Mode.FOLLOW_TARGET  # the command follows from the start
        self.armed = False  # set by the follow loop from the vehicle's telemetry
        self._last_heartbeat_s = -1e9
        self._requests: deque[str] = deque()
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()  # the receiver thread answers, the walk's loop sends cues: one writer at a time
        self.heartbeats_sent = 0
        self.commands_refused = 0
        self.bad_messages = 0

    # --- the receiver's thread ---------------------------------------------------------------
    def tick(self, now_s: float) -> None:
        """Send the HEARTBEAT when due (to the last sender heard; nothing before one is)."""
        if now_s - self._last_heartbeat_s < self.config.heartbeat_period_s:
            return
        self._last_heartbeat_s = now_s
        base = _PX4_AUTO_BASE_MODE | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        if self._send("heartbeat_send", mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, self.mode.custom_mode, status):
            self.heartbeats_sent += 1

    def handle(self, msg) -> None:
        """Answer one message from the sender (FOLLOW_TARGET itself is the receiver's)."""
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(msg)
        elif kind == "PARAM_REQUEST_READ":
            self._param_read(msg)
        elif kind == "PARAM_REQUEST_LIST":
            for index in range(len(self.config.parameters())):
                self._param_value(index)
        elif kind == "PARAM_SET":
            self._param_set(msg)

    # --- the follow loop -----------------------------------------------------------------------
    def take_requests(self) -> list[str]:
        """FOLLOW / HOLD requests since the last call, oldest first."""
        with self._lock:
            out = list(self._requests)
            self._requests.clear()
        return out

    def show_hold(self) -> None:
        """The session ended in Hold: say so in the next HEARTBEAT (senders stop sending)."""
        self.mode = Px4Mode.LOITER
        self._last_heartbeat_s = -1e9

    # --- protocol ------------------------------------------------------------------------------
    def _send(self, method: str, *args) -> bool:
        try:
            with self._send_lock:
                getattr(self._conn.mav, method)(*args)
        except (OSError, ValueError):  # no sender heard yet (udpin), or the socket went away
            return False
        return True

    def _command(self, msg) -> None:
        if int(msg.target_system) not in (0, self.config.system_id):
            return  # for another system on the same link
        command = int(msg.command)
        result, note = mavlink.MAV_RESULT_UNSUPPORTED, None
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            base, main, sub = (_whole(getattr(msg, f"param{i}", None)) for i in (1, 2, 3))
            mode = None
            if (base is not None and main is not None and sub is not None
                    and base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                mode = Px4Mode.from_main_sub(main, sub)
            if mode == Px4Mode.FOLLOW_TARGET or mode in _HOLD_MODES:
                result = mavlink.MAV_RESULT_ACCEPTED
                self.mode = Px4Mode.FOLLOW_TARGET if mode == Px4Mode.FOLLOW_TARGET else Px4Mode.LOITER
                with self._lock:
                    self._requests.append(FOLLOW if mode == Px4Mode.FOLLOW_TARGET else HOLD)
                self._last_heartbeat_s = -1e9  # show the new mode at once
            else:
                result = mavlink.MAV_RESULT_DENIED
                name = mode.px4_name if mode is not None else f"mode {main}/{sub}"
                note = f"{name} refused: Follow-Me and Hold only"
        if result != mavlink.MAV_RESULT_ACCEPTED:
            self.commands_refused += 1
        self._send("command_ack_send", command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        if note:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, note)

    def _param_index(self, msg) -> int | None:
        names = [p[0] for p in self.config.parameters()]
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if name in names:
            return names.index(name)
        index = int(getattr(msg, "param_index", -1))
        return index if not name and 0 <= index < len(names) else None

    def _param_read(self, msg) -> None:
        if int(msg.target_system) not in (0, self.config.system_id):
            return
        index = self._param_index(msg)
        if index is not None:  # an unknown name gets no answer, as from PX4
            self._param_value(index)

    def _param_set(self, msg) -> None:
        if int(msg.target_system) not in (0, self.config.system_id):
            return
        index = self._param_index(msg)
        if index is None:
            return
        name, value, ptype, option = self.config.parameters()[index]
        wanted = decode_param_value(float(msg.param_value), int(msg.param_type) or ptype)
        self._param_value(index)  # the value in use: the sender sees whether its set took
        if wanted != value:
            self.statustext(mavlink.MAV_SEVERITY_INFO, f"{name} stays {value:g}: " + (f"use {option}" if option else "fixed here"))

    def _param_value(self, index: int) -> None:
        params = self.config.parameters()
        name, value, ptype, _option = params[index]
        self._send("param_value_send", name.encode(), encode_param_value(value, ptype), ptype, len(params), index)

    def statustext(self, severity: int, text: str) -> None:
        """A STATUSTEXT to the sender (its app shows or reads it); MAV_SEVERITY ``severity``, 50 characters."""
        self._send("statustext_send", severity, text[:50].encode())  # one chunk: the texts are short
