"""The parameter micro-service of the mock autopilot, as PX4's ``mavlink_parameters.cpp`` serves it.

Why apart from the receiver: PX4 hands every PARAM_* message to ``MavlinkParametersManager``, not to
``MavlinkReceiver``, and its answers are what clients are written against: the whole list followed by
``_HASH_CHECK`` (index 65535), INT32 values encoded bytewise, and two PARAM_VALUEs for one PARAM_SET.
"""

from __future__ import annotations

import logging
import math

from pymavlink.dialects.v20 import development as mavlink

from flightstack.param_encoding import decode_param_value, encode_param_value
from sitl.mavlink_link import MavlinkLink
from sitl.position_control import PositionControlGains
from sitl.px4_params import Parameter, ParameterStore
from sitl.simulated_vehicle import SimulatedVehicle
from sitl.status import SEVERITY_NOTICE, SEVERITY_WARNING, VehicleStatus

log = logging.getLogger("sitl.autopilot")

PARAM_KINDS = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})

HASH_CHECK_NAME = b"_HASH_CHECK"
HASH_CHECK_INDEX = 65535  # PX4's PARAM_HASH index (mavlink_parameters.cpp)


class ParameterService:
    """Answers PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET on a link (``MavlinkParametersManager``)."""

    def __init__(self, params: ParameterStore, status: VehicleStatus, vehicle: SimulatedVehicle) -> None:
        self._params = params
        self._status = status
        self._vehicle = vehicle

    def value_msg(self, mav: mavlink.MAVLink, p: Parameter) -> mavlink.MAVLink_message:
        """PARAM_VALUE for ``p``, its value encoded as PX4 encodes its type."""
        return mav.param_value_encode(p.name.encode(), encode_param_value(p.value, p.param_type), p.param_type,
                                      len(self._params), p.index)

    def handle(self, link: MavlinkLink, msg: mavlink.MAVLink_message) -> None:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            self._send_list(link)
        elif kind == "PARAM_REQUEST_READ":
            self._read(link, msg)
        else:
            self._set(link, msg)

    def _send_list(self, link: MavlinkLink) -> None:
        for p in self._params.all():
            link.send(self.value_msg(link.mav, p))
        digest = hash(tuple((p.name, p.value) for p in self._params.all())) & 0x7FFFFFFF
        int32 = mavlink.MAV_PARAM_TYPE_INT32
        link.send(link.mav.param_value_encode(HASH_CHECK_NAME, encode_param_value(digest, int32), int32,
                                              len(self._params), HASH_CHECK_INDEX))

    def _read(self, link: MavlinkLink, msg: mavlink.MAVLink_message) -> None:
        name = param_name(msg.param_id)
        p = self._params.by_index(int(msg.param_index)) if msg.param_index >= 0 else self._params.lookup(name)
        if p is not None:
            link.send(self.value_msg(link.mav, p))

    def _set(self, link: MavlinkLink, msg: mavlink.MAVLink_message) -> None:
        name = param_name(msg.param_id)
        p = self._params.lookup(name)
        if p is None:
            self._status.announce(SEVERITY_NOTICE, f"Parameter {name} not found")
            return
        value = decode_param_value(float(msg.param_value), p.param_type)
        if not math.isfinite(value):
            self._status.announce(SEVERITY_WARNING, f"Parameter {name}: refused non-finite value")
            link.send(self.value_msg(link.mav, p))
            return
        p = self._params.set(name, value)
        if name.startswith(("MPC_", "MC_")):
            self._vehicle.controller.gains = PositionControlGains.from_params(self._params)
        log.info("parameter %s set to %g", name, p.value)
        # PX4 answers a PARAM_SET twice.
        for _ in range(2):
            link.send(self.value_msg(link.mav, p))


def param_name(raw: object) -> str:
    """A PARAM_* message's param_id as text (NUL-padded, bytes or str depending on pymavlink)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()
