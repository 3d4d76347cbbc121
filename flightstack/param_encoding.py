"""How PX4 puts a parameter's value on the wire (PARAM_VALUE / PARAM_SET).

Why its own module: PX4 sends INT32 parameters bytewise-encoded in the float
``param_value`` field (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).  The
follow endpoint answers a phone's parameter requests with it and the mock
autopilot serves its parameter table with it; one definition keeps both what
PX4 sends.
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20.common import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32

__all__ = ["MAV_PARAM_TYPE_INT32", "MAV_PARAM_TYPE_REAL32", "decode_param_value", "encode_param_value"]


def encode_param_value(value: float, param_type: int) -> float:
    """The float PX4 puts in PARAM_VALUE.param_value for a parameter of ``param_type``."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param_value(raw: float, param_type: int) -> float:
    """Inverse of :func:`encode_param_value` (PARAM_SET carries the same encoding)."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)
