"""Differential runs: one scripted scenario flown against real PX4 SITL and against the mock, compared on the wire.

Why: the mock is only worth its speed if it does what PX4 does. Tests written from PX4's documentation check
what somebody wrote down; flying the *same* script against both autopilots and comparing what came back over
MAVLink finds what nobody wrote down. Everything here is measured the way a client sees it, never from the
mock's internals, so the two outcomes are measured the same way.

The client is raw pymavlink (system 190 on the API link, ``udpin`` on 14540+N, the port both autopilots send to),
so no library smooths over a difference. A :class:`~sitl.ground_station.GroundStation` sits on the GCS link for
the whole flight, as QGroundControl does in the field.

Time: PX4 SITL runs in lockstep, at about 0.7x real time on a busy 2-core machine, so wall seconds are not
PX4 seconds. Every wait in a scenario and every timing in an :class:`Outcome` is in the *autopilot's own time*
(``time_boot_ms`` of its messages), so a scenario is the same script on both and the timings compare.

    px4, mock = run_both(takeoff_and_land, mock_instance=81)
    print(px4.modes, mock.modes, px4.timings, mock.timings)
"""

from __future__ import annotations

import contextlib
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import development

from flightstack.param_encoding import MAV_PARAM_TYPE_INT32, decode_param_value, encode_param_value
from flightstack.px4_modes import Px4Mode
from sitl.ground_station import GroundStation

M = development  # mavutil.mavlink's constants, with CURRENT_MODE (436), which the default dialect lacks

CLIENT_SYSTEM_ID = 190
CLIENT_COMPONENT_ID = M.MAV_COMP_ID_ONBOARD_COMPUTER
AUTOPILOT_COMPONENT_ID = M.MAV_COMP_ID_AUTOPILOT1
PX4_INSTANCE = 9  # the one PX4 instance this module's users may start (others run tests on 4-8)
MOCK_INSTANCES = range(80, 90)  # the mock instances reserved for differential runs

SETPOINT_RATE_HZ = 20.0  # what MAVSDK's offboard plugin re-sends at
CURRENT_MODE_INTERVAL_US = 50_000  # CURRENT_MODE at 20 Hz: mode changes timed to 50 ms, as the SIH traces were
PREARM_OK = M.MAV_SYS_STATUS_PREARM_CHECK  # SYS_STATUS health bit MAVSDK's is_armable reads
STATUSTEXT_CHUNK = 50  # STATUSTEXT.text length; longer texts come as chunks sharing one id

# SET_POSITION_TARGET_LOCAL_NED type masks the scenarios send (bits set = ignored).
_IGNORE_VEL = M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
_IGNORE_POS = M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE | M.POSITION_TARGET_TYPEMASK_Z_IGNORE
_IGNORE_ACC = M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
_IGNORE_YAW = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
MASK_POSITION_FF8 = _IGNORE_VEL | _IGNORE_ACC | M.POSITION_TARGET_TYPEMASK_FORCE_SET | _IGNORE_YAW  # 0xFF8, tutorials' mask
MASK_POSITION_YAW = _IGNORE_VEL | _IGNORE_ACC | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE  # 2552, MAVSDK's position
MASK_VELOCITY = _IGNORE_POS | _IGNORE_ACC | _IGNORE_YAW  # 3527, velocity only (the SIH traces' mask)

METRES_PER_DEG_LAT = 111_111.0


def mode_name(custom_mode: int) -> str:
    """PX4's name of a HEARTBEAT custom_mode (``AUTO.LOITER``), or the number if it is not a mode PX4 flies."""
    mode = Px4Mode.from_custom_mode(int(custom_mode))
    return mode.px4_name if mode is not None else str(int(custom_mode))


def dedupe(values: list) -> list:
    """Consecutive repeats removed: PX4 re-sends HEARTBEAT and MISSION_ITEM_REACHED (~1/s) with nothing new."""
    out: list = []
    for value in values:
        if not out or out[-1] != value:
            out.append(value)
    return out


# --- the autopilots ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Endpoint:
    """Where a running autopilot talks: its API link sends to ``api_remote_port``, its GCS link listens on ``gcs_local_port``."""

    kind: str  # "px4" or "mock"
    instance: int
    system_id: int
    api_remote_port: int
    gcs_local_port: int


@contextlib.contextmanager
def px4_autopilot(instance: int = PX4_INSTANCE, before_start: Callable[[Endpoint], None] | None = None) -> Iterator[Endpoint]:
    """Real PX4 SITL, fresh rootfs (PX4's defaults): started, ready ("Ready for takeoff!"), stopped afterwards."""
    from sitl.px4_sitl import Px4Sitl

    px4 = Px4Sitl(instance)
    ports = px4.ports
    endpoint = Endpoint("px4", instance, ports.system_id, ports.api_remote_port, ports.gcs_local_port)
    if before_start is not None:
        before_start(endpoint)
    with px4:
        yield endpoint


@contextlib.contextmanager
def mock_autopilot(instance: int, before_start: Callable[[Endpoint], None] | None = None) -> Iterator[Endpoint]:
    """The mock at speedup 1.0 (so its timings are PX4's), in this process; stopped afterwards.

    ``before_start`` runs once the ports are known but before the autopilot sends anything, so a client can bind
    first and hear the boot as it hears PX4's.
    """
    from sitl.autopilot import MockAutopilot, SitlConfig

    if instance not in MOCK_INSTANCES:
        raise ValueError(f"differential runs use mock instances {MOCK_INSTANCES.start}-{MOCK_INSTANCES.stop - 1}, got {instance}")
    config = SitlConfig(instance=instance, speedup=1.0)
    endpoint = Endpoint("mock", instance, config.system_id, config.api_remote_port, config.gcs_local_port)
    if before_start is not None:
        before_start(endpoint)
    autopilot = MockAutopilot(config).start()
    try:
        yield endpoint
    finally:
        autopilot.stop()
        if autopilot._error is not None:  # a crashed loop is a failure of the mock, not a divergence to compare
            raise RuntimeError(f"mock autopilot loop crashed: {autopilot._error!r}")


# --- what the client heard ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class LoggedMessage:
    """One message from the autopilot: wall arrival, the autopilot's clock at that moment, its fields."""

    wall_s: float
    boot_s: float
    msg_type: str
    fields: dict


_KEPT = frozenset({"HEARTBEAT", "COMMAND_ACK", "CURRENT_MODE", "MISSION_ITEM_REACHED", "MISSION_CURRENT",
                   "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "PARAM_VALUE", "HOME_POSITION",
                   "EXTENDED_SYS_STATE"})


class TextAssembler:
    """Joins STATUSTEXT chunks (same non-zero id, texts over 50 characters) back into PX4's one message.

    Why: PX4 sends "Arming denied: Resolve system health failures first" as "...firs" + "t"; a comparison
    of chunks would compare where each autopilot cut, not what it said.
    """

    def __init__(self) -> None:
        self._id = 0
        self._parts: list[str] = []
        self._boot_s = 0.0

    def add(self, boot_s: float, text: str, text_id: int) -> list[tuple[float, str]]:
        """Feed one STATUSTEXT; returns the texts it completed, ``(boot_s of the first chunk, text)``."""
        done = self.flush() if (self._parts and text_id != self._id) else []
        if text_id == 0:
            return done + [(boot_s, text.rstrip("\t"))]
        if not self._parts:
            self._id, self._boot_s = text_id, boot_s
        self._parts.append(text)
        if len(text) < STATUSTEXT_CHUNK:
            done += self.flush()
        return done

    def flush(self) -> list[tuple[float, str]]:
        if not self._parts:
            return []
        text, self._parts = "".join(self._parts).rstrip("\t"), []
        return [(self._boot_s, text)]


class RawClient:
    """A raw pymavlink client on an autopilot's API link (system 190), with a receive thread and a setpoint stream.

    It binds ``udpin`` on the port the autopilot sends to (what MAVSDK does), answers whoever sends from there,
    sends a HEARTBEAT at 1 Hz and keeps: the messages in ``_KEPT``, every LOCAL_POSITION_NED, the STATUSTEXTs
    reassembled, and the autopilot's clock (the latest ``time_boot_ms``).
    """

    def __init__(self, port: int, target_system: int, heartbeat_type: int = M.MAV_TYPE_GCS) -> None:
        self.target_system = target_system
        # MAV_TYPE_GCS, as MAVSDK beats by default: PX4 sends STATUSTEXT on the API link only to a GCS-type partner
        self.heartbeat_type = heartbeat_type
        self.conn = mavutil.mavlink_connection(f"udpin:0.0.0.0:{port}", source_system=CLIENT_SYSTEM_ID,
                                               source_component=CLIENT_COMPONENT_ID, dialect="development")
        with contextlib.suppress(OSError):  # ~560 messages/s: a large buffer keeps an ACK from being dropped
            self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        self.heard: list[LoggedMessage] = []
        self.positions: list[tuple[float, float, float, float, float, float, float]] = []  # boot_s, x, y, z, vx, vy, vz
        self.texts: list[tuple[float, str]] = []
        self._assembler = TextAssembler()
        self._boot_s = math.nan
        self._boot_wall_s = math.nan
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._setpoint: tuple[int, tuple[float, ...], tuple[float, ...], float] | None = None
        self.last_setpoint_boot_s = math.nan
        self._threads = [threading.Thread(target=self._receive, name=f"diff-rx-{port}", daemon=True),
                         threading.Thread(target=self._beat, name=f"diff-hb-{port}", daemon=True),
                         threading.Thread(target=self._stream, name=f"diff-sp-{port}", daemon=True)]

    def start(self) -> RawClient:
        for thread in self._threads:
            thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        self.conn.close()

    # --- the autopilot's clock ---------------------------------------------------------------------------
    @property
    def boot_s(self) -> float:
        """The autopilot's time now: its latest ``time_boot_ms`` (sent at 100 Hz, so within ~10 ms of its time)."""
        with self._lock:
            return self._boot_s

    def wait_boot(self, seconds: float) -> None:
        """Let ``seconds`` of the autopilot's time pass (PX4 at 0.7x real time takes longer in wall seconds)."""
        target = self.boot_s + seconds
        self.wait_for(lambda: self.boot_s >= target, seconds + 0.5)

    def wait_for(self, predicate: Callable[[], bool], timeout_boot_s: float, poll_s: float = 0.02) -> bool:
        """Until ``predicate()``, at most ``timeout_boot_s`` of autopilot time (and 4x that in wall time)."""
        start_boot, wall_deadline = self.boot_s, time.monotonic() + 4.0 * timeout_boot_s + 5.0
        while time.monotonic() < wall_deadline:
            if predicate():
                return True
            now = self.boot_s
            if math.isfinite(start_boot) and now - start_boot > timeout_boot_s:
                break
            if not math.isfinite(start_boot):
                start_boot = now
            time.sleep(poll_s)
        return bool(predicate())

    # --- queries -------------------------------------------------------------------------------------------
    def messages(self, msg_type: str, since_wall_s: float = 0.0) -> list[LoggedMessage]:
        with self._lock:
            return [h for h in self.heard if h.msg_type == msg_type and h.wall_s >= since_wall_s]

    def texts_since(self, since_boot_s: float) -> list[tuple[float, str]]:
        with self._lock:
            return [t for t in self.texts if t[0] >= since_boot_s]

    def latest(self, msg_type: str) -> LoggedMessage | None:
        found = self.messages(msg_type)
        return found[-1] if found else None

    def position(self) -> np.ndarray:
        """The latest LOCAL_POSITION_NED: boot_s, x, y, z, vx, vy, vz (NaNs before the first)."""
        with self._lock:
            return np.array(self.positions[-1] if self.positions else [math.nan] * 7)

    def track(self, since_boot_s: float = -math.inf) -> np.ndarray:
        """LOCAL_POSITION_NED since then, one row each: boot_s, x, y, z, vx, vy, vz."""
        with self._lock:
            rows = [p for p in self.positions if p[0] >= since_boot_s]
        return np.array(rows).reshape(-1, 7)

    def armed(self) -> bool | None:
        beat = self.latest("HEARTBEAT")
        return None if beat is None else bool(beat.fields["base_mode"] & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def custom_mode(self) -> int | None:
        """The mode as soon as it is known: CURRENT_MODE (sent on change) or HEARTBEAT, whichever came last."""
        with self._lock:
            found = [h for h in self.heard[-400:] if h.msg_type in ("CURRENT_MODE", "HEARTBEAT")]
        return int(found[-1].fields["custom_mode"]) if found else None

    # --- sending -------------------------------------------------------------------------------------------
    def command(self, command: int, params: tuple[float, ...] = (), *, frame: int | None = None,
                wait_s: float = 1.0, settle_s: float = 0.3) -> list[int]:
        """Send one COMMAND_LONG (or COMMAND_INT where ``frame`` is given) and return every COMMAND_ACK result for it.

        After the first ACK it listens ``settle_s`` longer: PX4 answers DO_SET_MODE twice, the receiver's
        ACCEPTED and then commander's verdict. One retry (confirmation 1) if nothing came in ``wait_s``.
        """
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        for confirmation in range(2):
            since = time.monotonic()
            if frame is None:
                self.conn.mav.command_long_send(self.target_system, AUTOPILOT_COMPONENT_ID, command, confirmation, *p)
            else:
                x, y = (int(round(v * 1e7)) if math.isfinite(v) else 0x7FFFFFFF for v in p[4:6])
                self.conn.mav.command_int_send(self.target_system, AUTOPILOT_COMPONENT_ID, frame, command, 0, 0,
                                               *p[:4], x, y, p[6])
            results = self._collect_acks(command, since, wait_s, settle_s)
            if results:
                return results
        return []

    def _collect_acks(self, command: int, since: float, wait_s: float, settle_s: float) -> list[int]:
        deadline = since + wait_s
        results: list[int] = []
        while time.monotonic() < deadline:
            acks = [h for h in self.messages("COMMAND_ACK", since) if h.fields["command"] == command]
            if acks and not results and acks[0].fields["result"] != M.MAV_RESULT_IN_PROGRESS:
                deadline = min(deadline, acks[0].wall_s + settle_s)
            results = [int(h.fields["result"]) for h in acks]
            time.sleep(0.01)
        return results

    def set_param(self, name: str, value: float, param_type: int = M.MAV_PARAM_TYPE_REAL32, wait_s: float = 1.0) -> list[float]:
        """PARAM_SET (INT32 bytewise-encoded, as PX4 wants); returns the values echoed back (PX4 echoes twice)."""
        since = time.monotonic()
        self.conn.mav.param_set_send(self.target_system, AUTOPILOT_COMPONENT_ID, name.encode(),
                                     encode_param_value(value, param_type), param_type)
        time.sleep(wait_s)
        return [decode_param_value(float(h.fields["param_value"]), param_type) for h in self.messages("PARAM_VALUE", since)
                if h.fields["param_id"] == name]

    def set_param_int(self, name: str, value: int, wait_s: float = 1.0) -> list[int]:
        return [round(v) for v in self.set_param(name, value, MAV_PARAM_TYPE_INT32, wait_s)]

    def request_interval(self, msg_id: int, interval_us: int) -> list[int]:
        return self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us))

    def stream(self, type_mask: int, position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
               velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> None:
        """Send this SET_POSITION_TARGET_LOCAL_NED at 20 Hz from now on (replacing the last one)."""
        with self._lock:
            self._setpoint = (type_mask, tuple(position_ned_m), tuple(velocity_ned_m_s), yaw_rad)

    def stop_stream(self) -> float:
        """Stop the setpoint stream; returns the autopilot's time when the last setpoint went out."""
        with self._lock:
            self._setpoint = None
        time.sleep(1.5 / SETPOINT_RATE_HZ)  # a send in progress finishes
        return self.last_setpoint_boot_s

    def upload_mission(self, items: list[dict], timeout_s: float = 5.0) -> int | None:
        """The MAVLink mission upload (COUNT, then each MISSION_REQUEST_INT answered); the MISSION_ACK type, None if none."""
        since = time.monotonic()
        self.conn.mav.mission_count_send(self.target_system, AUTOPILOT_COMPONENT_ID, len(items), M.MAV_MISSION_TYPE_MISSION)
        answered = 0
        deadline = since + timeout_s
        while time.monotonic() < deadline:
            acks = self.messages("MISSION_ACK", since)
            if acks:
                return int(acks[-1].fields["type"])
            requests = self.messages("MISSION_REQUEST_INT", since) + self.messages("MISSION_REQUEST", since)
            for req in sorted(requests, key=lambda h: h.wall_s)[answered:]:
                seq = int(req.fields["seq"])
                if 0 <= seq < len(items):
                    self.conn.mav.mission_item_int_send(self.target_system, AUTOPILOT_COMPONENT_ID, seq, **items[seq])
                answered += 1
            time.sleep(0.005)
        return None

    # --- threads -------------------------------------------------------------------------------------------
    def _beat(self) -> None:
        while not self._stop.is_set():
            self.conn.mav.heartbeat_send(self.heartbeat_type, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
            self._stop.wait(1.0)

    def _stream(self) -> None:
        period = 1.0 / SETPOINT_RATE_HZ
        next_s = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                setpoint = self._setpoint
            if setpoint is not None:
                mask, pos, vel, yaw = setpoint
                self.conn.mav.set_position_target_local_ned_send(0, self.target_system, AUTOPILOT_COMPONENT_ID,
                                                                 M.MAV_FRAME_LOCAL_NED, mask, *pos, *vel,
                                                                 0.0, 0.0, 0.0, yaw, 0.0)
                self.last_setpoint_boot_s = self.boot_s
            next_s += period
            self._stop.wait(max(0.0, next_s - time.monotonic()))

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except (OSError, ValueError):
                continue
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if msg.get_srcSystem() != self.target_system or msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
                continue  # PX4 forwards the GCS's and other components' traffic to this link
            self._keep(msg)

    def _keep(self, msg) -> None:
        kind, now = msg.get_type(), time.monotonic()
        boot_ms = getattr(msg, "time_boot_ms", None)
        with self._lock:
            if boot_ms is not None and kind == "ATTITUDE" and not boot_ms / 1000.0 < self._boot_s:
                self._boot_s, self._boot_wall_s = boot_ms / 1000.0, now  # 100 Hz; the estimate's stamps lag a little
            boot_s = self._boot_s
            if kind == "LOCAL_POSITION_NED":
                self.positions.append((boot_ms / 1000.0, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
            elif kind == "STATUSTEXT":
                self.texts += self._assembler.add(boot_s, msg.text, int(getattr(msg, "id", 0)))
            elif kind in _KEPT:
                self.heard.append(LoggedMessage(now, boot_s, kind, msg.to_dict()))


# --- the outcome -------------------------------------------------------------------------------------------
@dataclass
class Outcome:
    """What one autopilot did in one scenario, as the client saw it; comparable between PX4 and the mock.

    ``modes``: HEARTBEAT custom_mode names, consecutive repeats removed, from the scenario's start.
    ``acks``: the COMMAND_ACK results (MAV_RESULT) of each labelled command, in order (DO_SET_MODE: two on PX4).
    ``texts``: STATUSTEXTs, chunks joined, trailing tabs stripped. ``reached``: MISSION_ITEM_REACHED seqs, deduped.
    ``timings``: seconds of the autopilot's own time between named events. ``figures``: other numbers (m, m/s).
    ``gcs_modes``: the mode sequence as the ground station on the GCS link saw it.
    """

    autopilot: str
    modes: list[str] = field(default_factory=list)
    acks: dict[str, list[int]] = field(default_factory=dict)
    texts: list[str] = field(default_factory=list)
    reached: list[int] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    figures: dict[str, float] = field(default_factory=dict)
    gcs_modes: list[str] = field(default_factory=list)
    gcs_texts: list[str] = field(default_factory=list)
    wall_s: float = math.nan

    def summary(self) -> str:
        """A few lines for a failure message or a log."""
        acks = {k: [_result_name(r) for r in v] for k, v in self.acks.items()}
        return (f"[{self.autopilot}] modes {self.modes}\n  acks {acks}\n  texts {self.texts}\n  reached {self.reached}\n"
                f"  timings { {k: round(v, 2) for k, v in self.timings.items()} }\n"
                f"  figures { {k: round(v, 2) for k, v in self.figures.items()} }\n"
                f"  gcs modes {self.gcs_modes}\n  gcs texts {self.gcs_texts}")


def _result_name(result: int) -> str:
    entry = M.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry is not None else str(result)


class Flight:
    """A scenario's handle on one autopilot: labelled commands, waits in autopilot time, event times.

    Scenarios call these and nothing else, so the same script runs unchanged against PX4 and the mock.
    """

    def __init__(self, client: RawClient, gcs: GroundStation, outcome: Outcome) -> None:
        self.client = client
        self.gcs = gcs
        self.outcome = outcome
        self.start_wall_s = time.monotonic()
        self.start_boot_s = client.boot_s
        self.marks: dict[str, float] = {}

    # --- actions ------------------------------------------------------------------------------------------
    def command(self, label: str, command: int, *params: float, frame: int | None = None) -> list[int]:
        """Send a command, record its ACK results under ``label`` and the autopilot's time it went out as a mark."""
        self.marks[label] = self.client.boot_s
        results = self.client.command(command, params, frame=frame)
        self.outcome.acks[label] = results
        return results

    def set_mode(self, label: str, mode: Px4Mode) -> list[int]:
        """DO_SET_MODE as MAVSDK sends it (base_mode with SAFETY_ARMED when armed)."""
        main, sub = mode.value
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.client.armed() else 0)
        return self.command(label, M.MAV_CMD_DO_SET_MODE, base, int(main), int(sub))

    def arm(self, label: str = "arm") -> list[int]:
        return self.command(label, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def disarm(self, label: str = "disarm") -> list[int]:
        return self.command(label, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)

    def takeoff(self, label: str = "takeoff") -> list[int]:
        """NAV_TAKEOFF as MAVSDK sends it to PX4: no altitude (MIS_TAKEOFF_ALT, 2.5 m)."""
        nan = math.nan
        return self.command(label, M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, nan, nan, nan, nan)

    def land(self, label: str = "land") -> list[int]:
        nan = math.nan
        return self.command(label, M.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan)

    def mark(self, name: str) -> float:
        self.marks[name] = self.client.boot_s
        return self.marks[name]

    # --- waits (autopilot time) ------------------------------------------------------------------------------
    def wait(self, seconds: float) -> None:
        self.client.wait_boot(seconds)

    def wait_mode(self, mode: Px4Mode, timeout_s: float) -> bool:
        return self.client.wait_for(lambda: self.client.custom_mode() == mode.custom_mode, timeout_s)

    def wait_armed(self, armed: bool, timeout_s: float) -> bool:
        return self.client.wait_for(lambda: self.client.armed() is armed, timeout_s)

    def wait_height(self, height_m: float, timeout_s: float) -> bool:
        """Until the estimate is ``height_m`` above the ground it stood on at the start."""
        return self.client.wait_for(lambda: self.height_m() >= height_m, timeout_s)

    def wait_text(self, contains: str, timeout_s: float) -> bool:
        return self.client.wait_for(lambda: self.text_time(contains) is not None, timeout_s)

    # --- what happened ---------------------------------------------------------------------------------------
    def ground_down_m(self) -> float:
        """The estimate's z at the scenario's start (the ground; PX4's home is 0.2-0.5 m off it)."""
        track = self.client.track()
        before = track[track[:, 0] <= self.start_boot_s + 0.1]
        return float(before[-1, 3]) if len(before) else 0.0

    def height_m(self) -> float:
        return self.ground_down_m() - float(self.client.position()[3])

    def altitude_amsl_m(self) -> float:
        """GLOBAL_POSITION_INT's altitude (m AMSL) now: what a DO_REPOSITION altitude is flown to."""
        with self.client._lock:
            msg = self.client.conn.messages.get("GLOBAL_POSITION_INT")
        return math.nan if msg is None else msg.alt / 1000.0

    def text_time(self, contains: str, since_boot_s: float | None = None) -> float | None:
        """The autopilot's time of the first STATUSTEXT containing ``contains`` (since the start), None if none."""
        since = self.start_boot_s if since_boot_s is None else since_boot_s
        for boot_s, text in self.client.texts_since(since):
            if contains in text:
                return boot_s
        return None

    def mode_time(self, mode: Px4Mode, since_boot_s: float) -> float | None:
        """The autopilot's time the mode *became* ``mode`` after ``since_boot_s`` (CURRENT_MODE, else HEARTBEAT).

        A change, not a report: CURRENT_MODE at 20 Hz still says the old mode just after a command.
        """
        for kind in ("CURRENT_MODE", "HEARTBEAT"):
            left = False
            for h in self.client.messages(kind, self.start_wall_s):
                if h.boot_s < since_boot_s:
                    continue
                if int(h.fields["custom_mode"]) != mode.custom_mode:
                    left = True
                elif left:
                    return h.boot_s
        return None

    def disarm_time(self, since_boot_s: float) -> float | None:
        for h in self.client.messages("HEARTBEAT", self.start_wall_s):
            if h.boot_s >= since_boot_s and not h.fields["base_mode"] & M.MAV_MODE_FLAG_SAFETY_ARMED:
                return h.boot_s
        return None

    def timing(self, name: str, start: float | None, end: float | None) -> None:
        """Record ``end - start`` (autopilot seconds) as ``name``; NaN where either event did not happen."""
        ok = start is not None and end is not None and math.isfinite(start) and math.isfinite(end)
        self.outcome.timings[name] = (end - start) if ok else math.nan

    def home(self) -> tuple[float, float, float]:
        """HOME_POSITION's latitude, longitude (deg), altitude (m AMSL), waiting for one if none came yet."""
        self.client.wait_for(lambda: self.client.latest("HOME_POSITION") is not None, 5.0)
        h = self.client.latest("HOME_POSITION")
        if h is None:
            raise TimeoutError("no HOME_POSITION")
        return h.fields["latitude"] / 1e7, h.fields["longitude"] / 1e7, h.fields["altitude"] / 1000.0

    def finish(self) -> None:
        """Fill the outcome's modes, texts and reached sequence from what was heard since the start."""
        out, client = self.outcome, self.client
        beats = client.messages("HEARTBEAT")
        before = [h for h in beats if h.wall_s < self.start_wall_s][-1:]  # the mode the scenario started in
        during = [h for h in beats if h.wall_s >= self.start_wall_s]
        out.modes = dedupe([mode_name(h.fields["custom_mode"]) for h in before + during])
        out.texts = [text for _, text in client.texts_since(self.start_boot_s)]
        out.reached = dedupe([int(h.fields["seq"]) for h in client.messages("MISSION_ITEM_REACHED", self.start_wall_s)])
        out.gcs_modes = dedupe([mode_name(h.fields["custom_mode"]) for h in self.gcs.messages("HEARTBEAT", self.start_wall_s)])
        out.gcs_texts = [str(h.fields.get("text", "")).rstrip("\t") for h in self.gcs.messages("STATUSTEXT", self.start_wall_s)]
        out.wall_s = time.monotonic() - self.start_wall_s


# --- running a scenario ------------------------------------------------------------------------------------
Scenario = Callable[[Flight], None]


def wait_ready(client: RawClient, timeout_s: float = 30.0) -> None:
    """Until the autopilot is armable as MAVSDK judges it: pre-arm bit healthy, home known, clock running."""
    def ready() -> bool:
        with client._lock:
            status = client.conn.messages.get("SYS_STATUS")
        healthy = status is not None and bool(status.onboard_control_sensors_health & PREARM_OK)
        return healthy and client.latest("HOME_POSITION") is not None and math.isfinite(client.boot_s)
    deadline = time.monotonic() + timeout_s
    while not ready():
        if time.monotonic() > deadline:
            raise TimeoutError("the autopilot did not become ready to arm")
        time.sleep(0.05)


def fly(endpoint: Endpoint, client: RawClient, scenario: Scenario) -> Outcome:
    """Run ``scenario`` on an autopilot that is up, with a ground station on its GCS link for the whole flight."""
    wait_ready(client)
    with GroundStation(endpoint.gcs_local_port, endpoint.system_id) as gcs:
        if not gcs.wait_heard("HEARTBEAT", 5.0):
            raise TimeoutError(f"{endpoint.kind} did not answer the ground station")
        client.request_interval(M.MAVLINK_MSG_ID_CURRENT_MODE, CURRENT_MODE_INTERVAL_US)
        flight = Flight(client, gcs, Outcome(endpoint.kind))
        try:
            scenario(flight)
        finally:
            flight.finish()
        return flight.outcome


def run_scenario(scenario: Scenario, kind: str, instance: int, heartbeat_type: int = M.MAV_TYPE_GCS) -> Outcome:
    """Start the autopilot (``"px4"`` or ``"mock"``), fly ``scenario`` against it with a fresh client, stop it.

    ``heartbeat_type``: what the client says it is in its HEARTBEAT (MAVSDK's default is a GCS).
    """
    clients: list[RawClient] = []

    def bind(endpoint: Endpoint) -> None:  # before the autopilot starts: the client hears its whole boot
        clients.append(RawClient(endpoint.api_remote_port, endpoint.system_id, heartbeat_type).start())

    autopilot = px4_autopilot(instance, bind) if kind == "px4" else mock_autopilot(instance, bind)
    try:
        with autopilot as endpoint:
            return fly(endpoint, clients[0], scenario)
    finally:
        for client in clients:
            client.close()


def run_both(scenario: Scenario, mock_instance: int, px4_instance: int = PX4_INSTANCE,
             heartbeat_type: int = M.MAV_TYPE_GCS) -> tuple[Outcome, Outcome]:
    """The same scenario on PX4 and on the mock at the same time (two threads); ``(px4, mock)``.

    Concurrent because PX4 is the slow one (about 0.7x real time): the mock's run costs no extra wall time.
    Timings are in each autopilot's own clock, so sharing the CPU does not bias them.
    """
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="differential") as pool:
        px4 = pool.submit(run_scenario, scenario, "px4", px4_instance, heartbeat_type)
        mock = pool.submit(run_scenario, scenario, "mock", mock_instance, heartbeat_type)
        return px4.result(), mock.result()


# --- scenarios ---------------------------------------------------------------------------------------------
def take_off_to_hold(f: Flight, timeout_s: float = 20.0) -> bool:
    """Arm, NAV_TAKEOFF (MIS_TAKEOFF_ALT 2.5 m), until Hold (AUTO.LOITER) above 2 m."""
    f.arm()
    f.takeoff()
    return f.wait_mode(Px4Mode.LOITER, timeout_s) and f.wait_height(2.0, timeout_s)


def disarmed_commands(f: Flight) -> None:
    """(a) On the ground, disarmed: NAV_TAKEOFF; OFFBOARD with no stream; arming without a stream, then with one."""
    f.takeoff("takeoff disarmed")
    f.wait(1.0)
    f.outcome.figures["armed after takeoff disarmed"] = float(bool(f.client.armed()))
    f.set_mode("LOITER", Px4Mode.LOITER)
    f.wait(1.0)
    f.set_mode("OFFBOARD no stream", Px4Mode.OFFBOARD)
    f.wait(1.5)  # a HEARTBEAT shows the mode
    f.arm("arm in OFFBOARD, no stream")
    f.wait(1.0)
    ground = f.client.position()
    # 1 m below the ground, not at it: a setpoint at the estimated ground height lifted real PX4 off in one CI
    # run ("Takeoff detected", the estimate had sunk a few cm), and the disarm that follows was then refused
    f.client.stream(MASK_POSITION_YAW, (float(ground[1]), float(ground[2]), float(ground[3]) + 1.0))
    f.wait(1.5)
    f.arm("arm in OFFBOARD, streaming")
    f.wait(1.5)
    f.disarm("disarm on the ground")
    f.client.stop_stream()
    f.wait(1.5)
    f.set_mode("LOITER again", Px4Mode.LOITER)
    f.wait(1.5)


def arm_and_disarm(f: Flight) -> None:
    """Arm and disarm on the ground: two commands that PX4 answers with a STATUSTEXT each (to whoever hears texts)."""
    f.arm()
    f.wait(1.0)
    f.disarm()
    f.wait(1.0)


def takeoff_and_land(f: Flight) -> None:
    """(b) Arm, take off (AUTO.TAKEOFF hands over to Hold while climbing), land, auto-disarm."""
    take_off_to_hold(f)
    loiter_s = f.mode_time(Px4Mode.LOITER, f.marks["takeoff"])
    f.outcome.figures["height at hand-over to LOITER m"] = _height_at(f, loiter_s)
    f.wait(3.0)
    f.land()
    f.wait_armed(False, 20.0)
    f.wait(1.5)  # the mode reverts after the disarm
    track = f.client.track(f.marks["takeoff"])
    f.outcome.figures["peak height m"] = f.ground_down_m() - float(track[:, 3].min()) if len(track) else math.nan
    f.timing("arm -> Takeoff detected", f.marks["arm"], f.text_time("Takeoff detected"))
    f.timing("NAV_TAKEOFF -> LOITER", f.marks["takeoff"], loiter_s)
    f.timing("NAV_LAND -> Landing detected", f.marks["land"], f.text_time("Landing detected"))
    f.timing("Landing detected -> Disarmed by landing", f.text_time("Landing detected"), f.text_time("Disarmed by landing"))


def offboard_in_the_air(f: Flight) -> None:
    """(c) In Hold: OFFBOARD refused with no stream; 0xFF8 position stream accepted; then the stream stops:
    offboard loss with COM_OBL_RC_ACT = 5 goes to Hold after COM_OF_LOSS_T (1 s).

    The mask-2552 re-request keeps the failsafe part comparable where 0xFF8 alone was refused.
    """
    f.outcome.figures["COM_OBL_RC_ACT echoed"] = float(max(f.client.set_param_int("COM_OBL_RC_ACT", 5), default=math.nan))
    take_off_to_hold(f)
    f.wait(1.0)
    f.set_mode("OFFBOARD no stream, in the air", Px4Mode.OFFBOARD)
    f.wait(1.5)
    f.outcome.figures["in OFFBOARD after no-stream request"] = float(f.client.custom_mode() == Px4Mode.OFFBOARD.custom_mode)
    here = f.client.position()
    target = (float(here[1]) + 3.0, float(here[2]), float(here[3]))
    f.client.stream(MASK_POSITION_FF8, target)
    f.wait(0.5)
    f.set_mode("OFFBOARD, 0xFF8 stream", Px4Mode.OFFBOARD)
    f.wait(1.0)
    f.outcome.figures["in OFFBOARD with 0xFF8 stream"] = float(f.client.custom_mode() == Px4Mode.OFFBOARD.custom_mode)
    f.client.stream(MASK_POSITION_YAW, target)
    f.wait(0.5)
    f.set_mode("OFFBOARD, 2552 stream", Px4Mode.OFFBOARD)
    f.wait(4.0)
    f.outcome.figures["north flown in offboard m"] = float(f.client.position()[1] - here[1])
    last_s = f.client.stop_stream()
    f.wait_mode(Px4Mode.LOITER, 5.0)
    f.wait(1.5)
    f.timing("last setpoint -> Failsafe activated", last_s, f.text_time("Failsafe activated"))
    f.timing("last setpoint -> LOITER", last_s, f.mode_time(Px4Mode.LOITER, last_s))


def mission_items(home: tuple[float, float, float], leg_m: float = 6.0) -> list[dict]:
    """Takeoff to 3 m, DO_CHANGE_SPEED 2 m/s, a waypoint 6 m N, DO_CHANGE_SPEED 4 m/s, a waypoint 6 m E of it.

    Speed items use MAV_FRAME_MISSION as MAVSDK sends them (PX4 refuses a non-position item in a global frame).
    """
    lat, lon, _ = home
    d_lat = leg_m / METRES_PER_DEG_LAT
    d_lon = leg_m / (METRES_PER_DEG_LAT * math.cos(math.radians(lat)))
    rel, mission = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_MISSION

    def item(command: int, frame: int, params: tuple[float, float, float, float], x: float, y: float, z: float) -> dict:
        return dict(frame=frame, command=command, current=0, autocontinue=1, param1=params[0], param2=params[1],
                    param3=params[2], param4=params[3], x=int(round(x * 1e7)), y=int(round(y * 1e7)), z=z,
                    mission_type=M.MAV_MISSION_TYPE_MISSION)

    nan = math.nan
    items = [item(M.MAV_CMD_NAV_TAKEOFF, rel, (0, 0, 0, nan), lat, lon, 3.0),
             item(M.MAV_CMD_DO_CHANGE_SPEED, mission, (1, 2.0, -1, 0), 0, 0, 0),
             item(M.MAV_CMD_NAV_WAYPOINT, rel, (0, 0, 0, nan), lat + d_lat, lon, 3.0),
             item(M.MAV_CMD_DO_CHANGE_SPEED, mission, (1, 4.0, -1, 0), 0, 0, 0),
             item(M.MAV_CMD_NAV_WAYPOINT, rel, (0, 0, 0, nan), lat + d_lat, lon + d_lon, 3.0)]
    items[0]["current"] = 1
    return items


def mission_with_speed_changes(f: Flight) -> None:
    """(d) Upload and fly a mission with DO_CHANGE_SPEED between waypoints; MISSION_ITEM_REACHED as it comes."""
    f.outcome.figures["MISSION_ACK type"] = float(_or_nan(f.client.upload_mission(mission_items(f.home()))))
    f.arm()
    f.set_mode("MISSION", Px4Mode.MISSION)
    done = f.client.wait_for(lambda: f.text_time("Mission finished") is not None, 45.0)
    if done:
        f.wait(2.0)  # a re-sent MISSION_ITEM_REACHED or two
    mission_s = f.marks["MISSION"]
    f.timing("MISSION -> Mission finished", mission_s, f.text_time("Mission finished"))
    reached = {seq: _reached_time(f, seq) for seq in range(5)}
    for seq in (1, 3, 4):  # what PX4 reports: the speed item after each waypoint (seq_reached), then the last
        f.timing(f"MISSION -> first REACHED {seq}", mission_s, reached[seq])
    track = f.client.track(mission_s)
    f.outcome.figures["peak speed on the 2 m/s leg m/s"] = _peak_speed(track, reached[1], reached[3])
    f.outcome.figures["peak speed on the 4 m/s leg m/s"] = _peak_speed(track, reached[3], reached[4])


def reposition_during_takeoff(f: Flight) -> None:
    """(e) DO_REPOSITION (COMMAND_INT, as MAVSDK's goto_location) 1 s after NAV_TAKEOFF: the vehicle goes there."""
    lat, lon, alt = f.home()
    north_m = 8.0
    f.arm()
    f.takeoff()
    f.wait(1.0)
    nan = math.nan
    f.command("reposition 1 s into the takeoff", M.MAV_CMD_DO_REPOSITION, -1, M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, nan,
              lat + north_m / METRES_PER_DEG_LAT, lon, alt + 3.0, frame=M.MAV_FRAME_GLOBAL_INT)
    home = f.client.latest("HOME_POSITION").fields
    goal = np.array([home["x"] + north_m, home["y"]])
    arrived = f.client.wait_for(lambda: _distance_xy(f, goal) < 1.0, 30.0)
    reached_s = f.client.boot_s if arrived else None
    f.wait(2.0)
    f.timing("reposition -> within 1 m of the goal", f.marks["reposition 1 s into the takeoff"], reached_s)
    f.outcome.figures["distance to the goal at the end m"] = _distance_xy(f, goal)
    f.outcome.figures["altitude error at the end m"] = f.altitude_amsl_m() - (alt + 3.0)


def _height_at(f: Flight, boot_s: float | None) -> float:
    track = f.client.track()
    if boot_s is None or not len(track):
        return math.nan
    i = int(np.searchsorted(track[:, 0], boot_s))
    return f.ground_down_m() - float(track[min(i, len(track) - 1), 3])


def _reached_time(f: Flight, seq: int) -> float | None:
    for h in f.client.messages("MISSION_ITEM_REACHED", f.start_wall_s):
        if int(h.fields["seq"]) == seq:
            return h.boot_s
    return None


def _peak_speed(track: np.ndarray, start_s: float | None, end_s: float | None) -> float:
    """The highest horizontal speed of the estimate between two autopilot times (NaN if either is unknown)."""
    if start_s is None or end_s is None:
        return math.nan
    rows = track[(track[:, 0] >= start_s) & (track[:, 0] <= end_s)]
    return float(np.hypot(rows[:, 4], rows[:, 5]).max()) if len(rows) else math.nan


def _distance_xy(f: Flight, goal: np.ndarray) -> float:
    pos = f.client.position()
    return float(np.hypot(pos[1] - goal[0], pos[2] - goal[1]))


def _or_nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


SCENARIOS: dict[str, Scenario] = {
    "arm_and_disarm": arm_and_disarm,
    "disarmed_commands": disarmed_commands,
    "takeoff_and_land": takeoff_and_land,
    "offboard_in_the_air": offboard_in_the_air,
    "mission_with_speed_changes": mission_with_speed_changes,
    "reposition_during_takeoff": reposition_during_takeoff,
}


# --- comparing two outcomes ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Divergence:
    """One thing the mock did differently from PX4, beyond what ``allowed`` says may differ."""

    what: str
    px4: object
    mock: object
    allowed: str

    def __str__(self) -> str:
        return f"{self.what}: PX4 {self.px4!r}, mock {self.mock!r} (allowed: {self.allowed})"


def _same(what: str, px4: object, mock: object) -> list[Divergence]:
    return [] if px4 == mock else [Divergence(what, px4, mock, "equal")]


def _within(what: str, px4: float | None, mock: float | None, tolerance: float) -> list[Divergence]:
    """``|px4 - mock| <= tolerance``; both missing (NaN) agrees, one missing does not."""
    p = math.nan if px4 is None else float(px4)
    m = math.nan if mock is None else float(mock)
    if math.isnan(p) and math.isnan(m):
        return []
    if math.isnan(p) or math.isnan(m) or abs(p - m) > tolerance:
        return [Divergence(what, round(p, 2), round(m, 2), f"within {tolerance:g}")]
    return []


def compare(px4: Outcome, mock: Outcome, tolerances: dict[str, float],
            optional_texts: frozenset[str] = frozenset()) -> list[Divergence]:
    """Everything the mock did differently from PX4 in one scenario.

    Modes, reached seqs and ACK results must be equal; a STATUSTEXT must be said by both or neither (except
    ``optional_texts``, which PX4 says in some runs and not in others); every timing and figure must be within
    its entry in ``tolerances`` (a KeyError for one without: no number is compared without a stated tolerance).
    """
    found = _same("modes", px4.modes, mock.modes) + _same("reached", px4.reached, mock.reached)
    for label in dict.fromkeys([*px4.acks, *mock.acks]):
        names = [[_result_name(r) for r in o.acks[label]] if label in o.acks else None for o in (px4, mock)]
        found += _same(f"acks[{label}]", *names)
    px4_said, mock_said = set(px4.texts) - optional_texts, set(mock.texts) - optional_texts
    for text in sorted(px4_said ^ mock_said):
        found.append(Divergence(f"text[{text}]", text in px4_said, text in mock_said, "said by both or by neither"))
    for kind in ("timings", "figures"):
        p, m = getattr(px4, kind), getattr(mock, kind)
        for name in dict.fromkeys([*p, *m]):
            found += _within(f"{kind}[{name}]", p.get(name), m.get(name), tolerances[name])
    return found
