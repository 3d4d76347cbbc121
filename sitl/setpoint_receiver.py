"""How PX4 reads offboard setpoint messages: the type masks of ``mavlink_receiver.cpp``.

Why its own module: clients are written against what PX4 does with a type
mask, not against what the MAVLink spec suggests, so the mock must read a
mask the way ``MavlinkReceiver::handle_message_set_position_target_local_ned``,
``..._global_int`` and ``handle_message_set_attitude_target`` do; keeping that
reading apart from the autopilot loop (as PX4 keeps its receiver apart from
its streams) lets it be checked mask by mask.  What PX4 does:

* Every ignore bit makes its component NaN (= not controlled).  A message
  counts (a sign of life for the offboard-loss check, a setpoint once in
  OFFBOARD) only if its position, velocity or acceleration has a finite
  component; otherwise SET_POSITION_TARGET_LOCAL_NED is dropped with
  "SET_POSITION_TARGET_LOCAL_NED invalid" and _GLOBAL_INT without a word.
  Yaw and yaw rate alone never count.
* The FORCE bit is looked at only when the acceleration is used: a mask such
  as 0xFF8 (position only, FORCE and the acceleration bits set) is flown.
* BODY_NED: position is never used; velocity and acceleration are used only
  if none of their three ignore bits is set, and are rotated by the full
  attitude; yaw is taken as it is (not rotated).  Other frames are dropped.
* _GLOBAL_INT: position is used only if none of X/Y/Z is ignored; the frame
  is checked only then; without a position estimate (or, in
  GLOBAL_RELATIVE_ALT_INT, without home) the message is dropped silently.
* SET_ATTITUDE_TARGET: the attitude is used unless ATTITUDE_IGNORE is set;
  else body rates if neither the roll- nor the pitch-rate bit is set; else
  the message is dropped silently.  THROTTLE_IGNORE leaves PX4's
  zero-initialised thrust at 0.

The mock adds guards of its own, which PX4 has not: infinite or absurd values
and out-of-range coordinates are dropped with "Offboard setpoint ignored: ...".

:class:`OffboardSetpoints` holds what :class:`~sitl.mavlink_receiver.MavlinkReceiver`
last took from a client, for the autopilot's step to fly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from controllers.angles import wrap_pi
from flightstack.local_frame import LocalFrame
from sitl.messages import quaternion_to_euler
from sitl.position_control import TrajectorySetpoint
from sitl.status import SEVERITY_CRITICAL, SEVERITY_WARNING

_POSITION_BITS = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE, mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE,
                  mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_VELOCITY_BITS = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE, mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE,
                  mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_ACCEL_BITS = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE, mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE,
               mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_GLOBAL_FRAMES = (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                  mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)

_MAX_ABS_POSITION_M = 1e6
_MAX_ABS_VELOCITY_M_S = 100.0
_MAX_ABS_ACCEL_M_S2 = 100.0


@dataclass(frozen=True)
class Dropped:
    """A setpoint message that is not used, and the STATUSTEXT that says so."""

    text: str
    severity: int = SEVERITY_CRITICAL


@dataclass(frozen=True)
class AttitudeCommand:
    """SET_ATTITUDE_TARGET as PX4 uses it: an attitude, or body rates, and a normalised thrust."""

    thrust: float
    attitude_rad: tuple[float, float, float] | None = None  # roll, pitch, yaw
    body_rates_rad_s: tuple[float, float, float] | None = None  # roll, pitch, yaw rate; NaN = not given


@dataclass
class OffboardSetpoints:
    """What offboard clients last sent, as PX4's receiver publishes it for the controllers.

    A position target (``trajectory_setpoint``) or an attitude with thrust (``vehicle_attitude_setpoint``),
    body rates being flown from that attitude, and the count of messages not used.
    """

    position: TrajectorySetpoint | None = None
    attitude: tuple[float, float, float, float] | None = None  # roll, pitch, yaw, thrust
    rates: tuple[float, float, float] | None = None  # body rates being flown, if any
    ignored: int = 0
    warned_s: float = -math.inf

    def attitude_step(self, dt: float) -> tuple[float, float, float, float]:
        """The attitude to fly this step; body rates (the mock has no rate loop) move it on by rate x dt."""
        roll, pitch, yaw, thrust = self.attitude
        if self.rates is not None:
            p, q, r = self.rates
            roll, pitch, yaw = roll + p * dt, pitch + q * dt, wrap_pi(yaw + r * dt)
            self.attitude = (roll, pitch, yaw, thrust)
        return roll, pitch, yaw, thrust


def _masked(values: tuple[float, float, float], mask: int, bits: tuple[int, int, int]) -> np.ndarray:
    """Each component NaN where its ignore bit is set (PX4's LOCAL_NED and _GLOBAL_INT reading)."""
    return np.array([math.nan if mask & bit else float(v) for v, bit in zip(values, bits)])


def _all_or_none(values: tuple[float, float, float], mask: int, bits: tuple[int, int, int]) -> np.ndarray:
    """The whole vector, or all NaN if any of its ignore bits is set (PX4's BODY_NED reading)."""
    if mask & (bits[0] | bits[1] | bits[2]):
        return np.full(3, math.nan)
    return np.array([float(v) for v in values])


def _yaw_parts(msg: mavlink.MAVLink_message, mask: int) -> tuple[float, float]:
    yaw = math.nan if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE else float(msg.yaw)
    yaw_rate = math.nan if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else float(msg.yaw_rate)
    return yaw, yaw_rate


def body_to_ned(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Rotation matrix from the body (FRD) frame to NED for ZYX Euler angles (PX4's ``Dcmf{q}``)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ])


def _out_of_range(sp: TrajectorySetpoint) -> Dropped | None:
    """The mock's own guard: NaN means "not controlled", but infinities and absurd magnitudes are refused."""
    pos, vel, acc = sp.arrays()
    for name, arr, limit in (("position", pos, _MAX_ABS_POSITION_M), ("velocity", vel, _MAX_ABS_VELOCITY_M_S),
                             ("acceleration", acc, _MAX_ABS_ACCEL_M_S2)):
        used = arr[~np.isnan(arr)]
        if not np.all(np.isfinite(used)):
            return Dropped(f"Offboard setpoint ignored: non-finite {name}", SEVERITY_WARNING)
        if np.any(np.abs(used) > limit):
            return Dropped(f"Offboard setpoint ignored: {name} out of range", SEVERITY_WARNING)
    for name, value in (("yaw", sp.yaw_rad), ("yaw rate", sp.yaw_rate_rad_s)):
        if math.isinf(value):
            return Dropped(f"Offboard setpoint ignored: non-finite {name}", SEVERITY_WARNING)
    return None


def _admit(sp: TrajectorySetpoint, mask: int, invalid_text: str | None) -> TrajectorySetpoint | Dropped | None:
    """PX4's last checks, common to both position-target messages (``ocm`` in mavlink_receiver.cpp).

    FORCE matters only if an acceleration component is used; a message without
    any position, velocity or acceleration is dropped (with ``invalid_text``, or
    silently where PX4 says nothing).
    """
    guard = _out_of_range(sp)
    if guard is not None:
        return guard
    acceleration_used = bool(np.isfinite(sp.arrays()[2]).any())
    if acceleration_used and mask & mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET:
        # PX4 prints the LOCAL_NED text for both messages.
        return Dropped("SET_POSITION_TARGET_LOCAL_NED force not supported")
    if not sp.has_motion_part():
        return Dropped(invalid_text) if invalid_text else None
    return sp


def local_ned(msg: mavlink.MAVLink_message, attitude_rad: tuple[float, float, float]) -> TrajectorySetpoint | Dropped | None:
    """SET_POSITION_TARGET_LOCAL_NED as PX4 reads it; ``attitude_rad`` (roll, pitch, yaw) rotates BODY_NED."""
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    velocity = (msg.vx, msg.vy, msg.vz)
    acceleration = (msg.afx, msg.afy, msg.afz)
    if frame == mavlink.MAV_FRAME_LOCAL_NED:
        pos = _masked((msg.x, msg.y, msg.z), mask, _POSITION_BITS)
        vel = _masked(velocity, mask, _VELOCITY_BITS)
        acc = _masked(acceleration, mask, _ACCEL_BITS)
    elif frame == mavlink.MAV_FRAME_BODY_NED:
        rot = body_to_ned(*attitude_rad)
        pos = np.full(3, math.nan)
        vel = rot @ _all_or_none(velocity, mask, _VELOCITY_BITS)
        acc = rot @ _all_or_none(acceleration, mask, _ACCEL_BITS)
    else:
        return Dropped(f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported")
    yaw, yaw_rate = _yaw_parts(msg, mask)
    return _admit(TrajectorySetpoint(pos, vel, acc, yaw, yaw_rate), mask, "SET_POSITION_TARGET_LOCAL_NED invalid")


def _global_position(msg: mavlink.MAVLink_message, frame: LocalFrame, home_alt_m: float | None,
                     terrain_alt_m: float) -> np.ndarray | Dropped | None:
    """The local NED point of a _GLOBAL_INT position, as PX4 projects it (None: PX4 drops it silently)."""
    coordinate_frame = int(msg.coordinate_frame)
    if coordinate_frame not in _GLOBAL_FRAMES:
        return Dropped(f"SET_POSITION_TARGET_GLOBAL_INT invalid coordinate frame {coordinate_frame}")
    lat, lon, alt = msg.lat_int / 1e7, msg.lon_int / 1e7, float(msg.alt)
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        return Dropped("Offboard setpoint ignored: latitude/longitude out of range", SEVERITY_WARNING)
    if not math.isfinite(alt):
        return Dropped("Offboard setpoint ignored: non-finite altitude", SEVERITY_WARNING)
    if coordinate_frame == mavlink.MAV_FRAME_GLOBAL_INT:
        return frame.to_ned(lat, lon, alt)
    if coordinate_frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT:
        return None if home_alt_m is None else frame.to_ned(lat, lon, home_alt_m + alt)
    return frame.to_ned(lat, lon, terrain_alt_m + alt)


def global_int(msg: mavlink.MAVLink_message, frame: LocalFrame | None, home_alt_m: float | None,
               terrain_alt_m: float) -> TrajectorySetpoint | Dropped | None:
    """SET_POSITION_TARGET_GLOBAL_INT as PX4 reads it.

    ``frame`` is None while there is no global position estimate (PX4 then drops
    any message with a position); ``home_alt_m`` is None without home.
    """
    mask = int(msg.type_mask)
    pos = np.full(3, math.nan)
    if not mask & (_POSITION_BITS[0] | _POSITION_BITS[1] | _POSITION_BITS[2]):
        if frame is None:
            return None
        point = _global_position(msg, frame, home_alt_m, terrain_alt_m)
        if point is None or isinstance(point, Dropped):
            return point
        pos = point
    vel = _masked((msg.vx, msg.vy, msg.vz), mask, _VELOCITY_BITS)
    acc = _masked((msg.afx, msg.afy, msg.afz), mask, _ACCEL_BITS)
    yaw, yaw_rate = _yaw_parts(msg, mask)
    return _admit(TrajectorySetpoint(pos, vel, acc, yaw, yaw_rate), mask, None)


def _thrust(msg: mavlink.MAVLink_message, mask: int) -> float | Dropped:
    """The normalised thrust, 0 where THROTTLE_IGNORE leaves PX4's zero-initialised setpoint."""
    if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
        return 0.0
    thrust = float(msg.thrust)
    if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
        return Dropped("Offboard setpoint ignored: thrust out of range", SEVERITY_WARNING)
    return thrust


def _attitude(msg: mavlink.MAVLink_message) -> tuple[float, float, float] | Dropped:
    q = [float(v) for v in msg.q]
    norm = math.sqrt(sum(v * v for v in q)) if all(math.isfinite(v) for v in q) else math.nan
    if not 0.5 < norm < 1.5:
        return Dropped("Offboard setpoint ignored: attitude quaternion out of range", SEVERITY_WARNING)
    return quaternion_to_euler([v / norm for v in q])


def _body_rates(msg: mavlink.MAVLink_message, mask: int) -> tuple[float, float, float] | Dropped:
    bits = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE, mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
            mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
    rates = _masked((msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate), mask, bits)
    if np.any(np.isinf(rates)):
        return Dropped("Offboard setpoint ignored: non-finite body rate", SEVERITY_WARNING)
    return float(rates[0]), float(rates[1]), float(rates[2])


def attitude_target(msg: mavlink.MAVLink_message) -> AttitudeCommand | Dropped | None:
    """SET_ATTITUDE_TARGET as PX4 reads it: attitude first, else roll and pitch rates, else nothing."""
    mask = int(msg.type_mask)
    use_attitude = not mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    use_rates = not mask & (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                            | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
    if not (use_attitude or use_rates):
        return None
    thrust = _thrust(msg, mask)
    if isinstance(thrust, Dropped):
        return thrust
    if use_attitude:
        attitude = _attitude(msg)
        return attitude if isinstance(attitude, Dropped) else AttitudeCommand(thrust, attitude_rad=attitude)
    rates = _body_rates(msg, mask)
    return rates if isinstance(rates, Dropped) else AttitudeCommand(thrust, body_rates_rad_s=rates)
