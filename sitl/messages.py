"""Builders for the telemetry messages the mock autopilot sends.

Why separate: the loop decides *when* to send; these functions only turn the
vehicle's state into MAVLink fields with PX4's units and conventions
(degE7, mm, cm/s, centidegrees; heading 0..35999; UINT16_MAX for unknown).
"""

from __future__ import annotations

import math
import time

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from flightstack.px4_modes import Px4Mode, base_mode_for
from sitl.status import VehicleStatus
from sitl.vehicle_model import GRAVITY_M_S2


def _flags(prefix: str, *names: str) -> int:
    """The OR of pymavlink's ``prefix + name`` constants (a bitmask written with MAVLink's names)."""
    value = 0
    for name in names:
        value |= getattr(mavlink, prefix + name)
    return value


# SYS_STATUS sensor bits as PX4 SIH reports them (identity.json: 50348079, 50413615, 320915519).
_SIH_SENSORS = _flags("MAV_SYS_STATUS_", "SENSOR_3D_GYRO", "SENSOR_3D_ACCEL", "SENSOR_3D_MAG", "SENSOR_ABSOLUTE_PRESSURE",
                      "SENSOR_GPS", "SENSOR_XY_POSITION_CONTROL", "LOGGING", "SENSOR_BATTERY")
SENSORS_PRESENT = _SIH_SENSORS
SENSORS_ENABLED = _SIH_SENSORS | mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
SENSORS_HEALTH = _SIH_SENSORS | _flags("MAV_SYS_STATUS_", "SENSOR_DIFFERENTIAL_PRESSURE", "SENSOR_ATTITUDE_STABILIZATION",
                                       "SENSOR_MOTOR_OUTPUTS", "AHRS", "PREARM_CHECK")
SENSORS_HEALTH_EXTENDED = mavlink.MAV_SYS_STATUS_RECOVERY_SYSTEM
SYS_STATUS_LOAD = 117  # per mille, as recorded

# AUTOPILOT_VERSION as PX4 v1.17 SITL reports it (capabilities 59647).
CAPABILITIES = _flags("MAV_PROTOCOL_CAPABILITY_", "MISSION_FLOAT", "PARAM_FLOAT", "MISSION_INT", "COMMAND_INT",
                      "PARAM_ENCODE_BYTEWISE", "FTP", "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED",
                      "FLIGHT_TERMINATION", "MAVLINK2", "MISSION_FENCE", "MISSION_RALLY")
FLIGHT_SW_VERSION = 17891392
OS_SW_VERSION = 101854463
UID = 5283920058631409231

# What the simulated sensors fill in.
HIGHRES_IMU_FIELDS = _flags("HIGHRES_IMU_UPDATED_", "XACC", "YACC", "ZACC", "XGYRO", "YGYRO", "ZGYRO", "XMAG", "YMAG",
                            "ZMAG", "ABS_PRESSURE", "DIFF_PRESSURE", "PRESSURE_ALT", "TEMPERATURE")
ESTIMATOR_FLAGS_OK = _flags("ESTIMATOR_", "ATTITUDE", "VELOCITY_HORIZ", "VELOCITY_VERT", "POS_HORIZ_REL", "POS_HORIZ_ABS",
                            "POS_VERT_ABS", "POS_VERT_AGL", "CONST_POS_MODE", "PRED_POS_HORIZ_REL", "PRED_POS_HORIZ_ABS")

# CURRENT_MODE.standard_mode of each PX4 mode, as the mock sends it (others: NON_STANDARD).
STANDARD_MODES = {
    Px4Mode.POSCTL: mavlink.MAV_STANDARD_MODE_POSITION_HOLD,
    Px4Mode.ALTCTL: mavlink.MAV_STANDARD_MODE_CRUISE,
    Px4Mode.LOITER: mavlink.MAV_STANDARD_MODE_ALTITUDE_HOLD,
    Px4Mode.RTL: mavlink.MAV_STANDARD_MODE_SAFE_RECOVERY,
    Px4Mode.MISSION: mavlink.MAV_STANDARD_MODE_MISSION,
    Px4Mode.LAND: mavlink.MAV_STANDARD_MODE_LAND,
    Px4Mode.TAKEOFF: mavlink.MAV_STANDARD_MODE_TAKEOFF,
}

UINT16_UNKNOWN = 65535  # "unknown" in GPS_RAW_INT and BATTERY_STATUS fields
INT16_UNKNOWN = 32767


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def heartbeat(mav: mavlink.MAVLink, status: VehicleStatus) -> mavlink.MAVLink_message:
    return mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
        base_mode_for(status.nav_mode, status.armed), status.nav_mode.custom_mode, status.system_status,
    )


def current_mode(mav: mavlink.MAVLink, status: VehicleStatus) -> mavlink.MAVLink_message:
    standard = STANDARD_MODES.get(status.nav_mode, mavlink.MAV_STANDARD_MODE_NON_STANDARD)
    return mav.current_mode_encode(standard, status.nav_mode.custom_mode, status.user_mode.custom_mode)


def sys_status(mav: mavlink.MAVLink, status: VehicleStatus, voltage_v: float, current_a: float, remaining: float, drop_rate: int) -> mavlink.MAVLink_message:
    health = SENSORS_HEALTH
    if not status.gps_ok:
        health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
    ready = status.gps_ok and status.estimator_ok and status.home is not None
    if not ready or (status.nav_mode == Px4Mode.OFFBOARD and not status.offboard_signal and not status.armed):
        health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
    return mav.sys_status_encode(
        SENSORS_PRESENT, SENSORS_ENABLED, health, SYS_STATUS_LOAD, int(voltage_v * 1000), int(current_a * 100),
        round(remaining * 100), drop_rate, 0, 0, 0, 0, 0, 0, 0, SENSORS_HEALTH_EXTENDED,
    )


def attitude(mav: mavlink.MAVLink, boot_ms: int, roll: float, pitch: float, yaw: float, yaw_rate: float) -> mavlink.MAVLink_message:
    return mav.attitude_encode(boot_ms, roll, pitch, yaw, 0.0, 0.0, yaw_rate)


def attitude_quaternion(mav: mavlink.MAVLink, boot_ms: int, roll: float, pitch: float, yaw: float, yaw_rate: float) -> mavlink.MAVLink_message:
    q = euler_to_quaternion(roll, pitch, yaw)
    return mav.attitude_quaternion_encode(boot_ms, q[0], q[1], q[2], q[3], 0.0, 0.0, yaw_rate, [0.0, 0.0, 0.0, 0.0])


def local_position_ned(mav: mavlink.MAVLink, boot_ms: int, pos: np.ndarray, vel: np.ndarray) -> mavlink.MAVLink_message:
    return mav.local_position_ned_encode(boot_ms, *[float(v) for v in pos], *[float(v) for v in vel])


def global_position_int(mav: mavlink.MAVLink, boot_ms: int, lat: float, lon: float, alt_amsl: float, rel_alt: float,
                        vel: np.ndarray, yaw: float) -> mavlink.MAVLink_message:
    hdg = round(math.degrees(yaw) * 100) % 36000
    return mav.global_position_int_encode(
        boot_ms, round(lat * 1e7), round(lon * 1e7), round(alt_amsl * 1000), round(rel_alt * 1000),
        round(vel[0] * 100), round(vel[1] * 100), round(vel[2] * 100), hdg,
    )


def gps_raw_int(mav: mavlink.MAVLink, time_us: int, fix: bool, lat: float, lon: float, alt_amsl: float, vel: np.ndarray) -> mavlink.MAVLink_message:
    speed = float(math.hypot(vel[0], vel[1]))
    cog = round(math.degrees(math.atan2(vel[1], vel[0])) * 100) % 36000 if speed > 0.2 else UINT16_UNKNOWN
    if not fix:
        return mav.gps_raw_int_encode(time_us, mavlink.GPS_FIX_TYPE_NO_GPS, 0, 0, 0, UINT16_UNKNOWN, UINT16_UNKNOWN, 0,
                                      UINT16_UNKNOWN, 0, 0, 0, 0, 0, 0, 0)
    return mav.gps_raw_int_encode(
        time_us, mavlink.GPS_FIX_TYPE_3D_FIX, round(lat * 1e7), round(lon * 1e7), round(alt_amsl * 1000), 70, 110,
        round(speed * 100), cog, 10, round(alt_amsl * 1000), 900, 1780, 400, 0, 0,
    )


def vfr_hud(mav: mavlink.MAVLink, vel: np.ndarray, yaw: float, throttle: float, alt_amsl: float) -> mavlink.MAVLink_message:
    speed = float(math.hypot(vel[0], vel[1]))
    heading = round(math.degrees(yaw)) % 360
    return mav.vfr_hud_encode(speed, speed, heading, int(max(0, min(100, throttle * 100))), alt_amsl, -float(vel[2]))


def altitude(mav: mavlink.MAVLink, time_us: int, alt_amsl: float, local_z: float, rel_alt: float, height_m: float) -> mavlink.MAVLink_message:
    return mav.altitude_encode(time_us, alt_amsl, alt_amsl, -local_z, rel_alt, float("nan"), height_m)


def home_position(mav: mavlink.MAVLink, status: VehicleStatus, time_us: int) -> mavlink.MAVLink_message | None:
    h = status.home
    if h is None:
        return None
    x, y, z = (float(v) for v in h.local_ned_m)
    return mav.home_position_encode(
        round(h.latitude_deg * 1e7), round(h.longitude_deg * 1e7), round(h.altitude_amsl_m * 1000),
        x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, time_us,
    )


def gps_global_origin(mav: mavlink.MAVLink, lat: float, lon: float, alt_amsl: float, time_us: int) -> mavlink.MAVLink_message:
    return mav.gps_global_origin_encode(round(lat * 1e7), round(lon * 1e7), round(alt_amsl * 1000), time_us)


def extended_sys_state(mav: mavlink.MAVLink, status: VehicleStatus) -> mavlink.MAVLink_message:
    return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, status.landed_state)


def battery_status(mav: mavlink.MAVLink, voltage_v: float, current_a: float, used_mah: float, remaining: float) -> mavlink.MAVLink_message:
    cells = [int(voltage_v * 1000)] + [UINT16_UNKNOWN] * 9
    return mav.battery_status_encode(
        0, mavlink.MAV_BATTERY_FUNCTION_UNKNOWN, mavlink.MAV_BATTERY_TYPE_LIPO, INT16_UNKNOWN, cells,
        int(current_a * 100), int(used_mah), -1, round(remaining * 100), 0, mavlink.MAV_BATTERY_CHARGE_STATE_UNDEFINED,
        [0, 0, 0, 0], mavlink.MAV_BATTERY_MODE_UNKNOWN, 0,
    )


def system_time(mav: mavlink.MAVLink, boot_ms: int) -> mavlink.MAVLink_message:
    return mav.system_time_encode(int(time.time() * 1e6), boot_ms)


def autopilot_version(mav: mavlink.MAVLink, system_id: int) -> mavlink.MAVLink_message:
    custom = [0, 0, 0, 111, 59, 62, 231, 2]
    return mav.autopilot_version_encode(
        CAPABILITIES, FLIGHT_SW_VERSION, FLIGHT_SW_VERSION, OS_SW_VERSION, 1, custom, custom, [0] * 8, 0, 0,
        UID + system_id - 1, [0] * 18,
    )


def highres_imu(mav: mavlink.MAVLink, time_us: int, accel_ned: np.ndarray, yaw: float, yaw_rate: float, alt_amsl: float) -> mavlink.MAVLink_message:
    # Specific force in the body frame (approximately: yaw rotation only).
    c, s = math.cos(yaw), math.sin(yaw)
    f = np.asarray(accel_ned) - np.array([0.0, 0.0, GRAVITY_M_S2])
    fx, fy, fz = c * f[0] + s * f[1], -s * f[0] + c * f[1], f[2]
    pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt_amsl) ** 5.25588
    return mav.highres_imu_encode(time_us, fx, fy, fz, 0.0, 0.0, yaw_rate, 0.2, 0.0, 0.4, pressure_hpa, 0.0, alt_amsl, 25.0, HIGHRES_IMU_FIELDS, 0)


def odometry(mav: mavlink.MAVLink, time_us: int, pos: np.ndarray, vel: np.ndarray, roll: float, pitch: float, yaw: float,
             yaw_rate: float) -> mavlink.MAVLink_message:
    q = euler_to_quaternion(roll, pitch, yaw)
    nan21 = [float("nan")] * 21
    return mav.odometry_encode(
        time_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED, float(pos[0]), float(pos[1]), float(pos[2]), q,
        float(vel[0]), float(vel[1]), float(vel[2]), 0.0, 0.0, yaw_rate, nan21, nan21, 0, mavlink.MAV_ESTIMATOR_TYPE_VISION, 100,
    )


def mission_current(mav: mavlink.MAVLink, seq: int, total: int, state: int, in_mission_mode: bool) -> mavlink.MAVLink_message:
    return mav.mission_current_encode(seq, total, state, 1 if in_mission_mode else 0)


def position_target_local_ned(mav: mavlink.MAVLink, boot_ms: int, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, yaw: float) -> mavlink.MAVLink_message:
    def f(v: float) -> float:
        return float(v) if math.isfinite(v) else float("nan")
    return mav.position_target_local_ned_encode(
        boot_ms, mavlink.MAV_FRAME_LOCAL_NED, 0, *[f(v) for v in pos], *[f(v) for v in vel], *[f(v) for v in acc], f(yaw), 0.0,
    )


def attitude_target(mav: mavlink.MAVLink, boot_ms: int, roll: float, pitch: float, yaw: float, thrust: float) -> mavlink.MAVLink_message:
    q = euler_to_quaternion(roll, pitch, yaw)
    return mav.attitude_target_encode(boot_ms, 0, q, 0.0, 0.0, 0.0, float(max(0.0, min(1.0, thrust))))


def estimator_status(mav: mavlink.MAVLink, time_us: int, ok: bool) -> mavlink.MAVLink_message:
    flags = ESTIMATOR_FLAGS_OK if ok else 0
    return mav.estimator_status_encode(time_us, flags, 0.1, 0.1, 0.1, 0.1, 0.1, 0.0, 0.2, 0.2)


def statustext_chunks(mav: mavlink.MAVLink, severity: int, text: str, text_id: int) -> list[mavlink.MAVLink_message]:
    """STATUSTEXT as PX4 sends it: texts over 50 bytes are split into chunks sharing one id."""
    data = text.encode("utf-8", errors="replace")
    if len(data) <= 50:
        return [mav.statustext_encode(severity, data, 0, 0)]
    chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
    return [mav.statustext_encode(severity, c, text_id, k) for k, c in enumerate(chunks)]


def distance_sensor(mav: mavlink.MAVLink, boot_ms: int, height_m: float) -> mavlink.MAVLink_message:
    """SIH's downward rangefinder (10 Hz on the API link), 0.1-40 m."""
    cm = round(max(0.1, min(40.0, height_m)) * 100)
    return mav.distance_sensor_encode(boot_ms, 10, 4000, cm, mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
                                      mavlink.MAV_SENSOR_ROTATION_PITCH_270, 0, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0], 0)


def scaled_pressure(mav: mavlink.MAVLink, boot_ms: int, alt_amsl: float) -> mavlink.MAVLink_message:
    pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt_amsl) ** 5.25588
    return mav.scaled_pressure_encode(boot_ms, pressure_hpa, 0.0, 2500, 0)


def quaternion_to_euler(q: list[float]) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw
