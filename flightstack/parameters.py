"""PX4 parameters over MAVSDK's param plugin (PARAM_REQUEST_READ / PARAM_SET).

Why: a client that shapes its own setpoints must stay inside the limits the
autopilot flies by (MPC_XY_VEL_MAX, MPC_ACC_HOR, MPC_JERK_AUTO ...), and those
are whatever the airframe and the user set, not PX4's defaults.  MAVSDK does
the protocol (PX4 sends INT32 values bytewise-encoded in the float field and
answers a PARAM_SET twice); this module adds what callers need on top:

* a name and a value are checked before anything is sent (MAVLink ids are at
  most 16 characters; a NaN or an infinity is never written to an autopilot);
* every request has a deadline, a little longer than MAVSDK's own (it asks
  six times, 0.5 s apart, before it reports ``TIMEOUT``: PX4 does not answer
  for a name it does not have), and a failure is a :class:`ParameterError`
  naming the parameter and MAVSDK's reason (``TIMEOUT``, ``WRONG_TYPE`` ...);
* a request that outlives its deadline still runs in MAVSDK's thread:
  :meth:`Parameters.drain` waits for it, and ``Vehicle.close`` calls it before
  MAVSDK is destroyed (destroying it under a call in flight hung the process);
* a write is read back, because an autopilot may clamp or refuse a value and
  still answer;
* :meth:`Parameters.get_floats` reads a set of parameters and reports which
  could not be read instead of failing on the first.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Iterable
from dataclasses import dataclass, field

from mavsdk.exceptions import MavsdkError

from flightstack.errors import ParameterError

__all__ = ["MAX_NAME_LENGTH", "ParameterReadout", "Parameters"]

#: MAVLink's param_id is a 16-byte field (no terminator when full).
MAX_NAME_LENGTH = 16


@dataclass(frozen=True)
class ParameterReadout:
    """What :meth:`Parameters.get_floats` read: values by name, and the failures by name."""

    values: dict[str, float] = field(default_factory=dict)
    failures: dict[str, str] = field(default_factory=dict)


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not name or len(name) > MAX_NAME_LENGTH or not name.isascii() or not name.isprintable():
        raise ValueError(f"not a PX4 parameter name (1-{MAX_NAME_LENGTH} printable ASCII characters): {name!r}")
    return name


def _reason(exc: BaseException) -> str:
    """MAVSDK's result name (ParamError.result is a ParamResult whose .result is the enum)."""
    result = getattr(exc, "result", None)
    inner = getattr(result, "result", result)
    return getattr(inner, "name", None) or type(exc).__name__


class Parameters:
    """The autopilot's parameters; ``vehicle.params`` on a connected :class:`~flightstack.Vehicle`."""

    def __init__(self, param_plugin, timeout_s: float = 5.0) -> None:
        self._param = param_plugin
        self.timeout_s = timeout_s
        self._in_flight: set[asyncio.Future] = set()

    async def drain(self, timeout_s: float = 10.0) -> None:
        """Wait for requests still running in MAVSDK (past their deadline) to end."""
        pending = [f for f in self._in_flight if not f.done()]
        if pending:
            await asyncio.wait(pending, timeout=timeout_s)

    def _finished(self, request: asyncio.Future) -> None:
        self._in_flight.discard(request)
        if not request.cancelled():
            request.exception()  # retrieved: a late failure after the deadline was already reported

    async def _call(self, name: str, what: str, call: Awaitable):
        request = asyncio.ensure_future(call)
        self._in_flight.add(request)
        request.add_done_callback(self._finished)
        try:
            return await asyncio.wait_for(asyncio.shield(request), self.timeout_s)
        except TimeoutError as exc:
            raise ParameterError(f"{what} {name}: no answer within {self.timeout_s:g} s", name=name) from exc
        except MavsdkError as exc:
            reason = _reason(exc)
            raise ParameterError(f"{what} {name} failed", name=name, result=reason) from exc

    async def get_float(self, name: str) -> float:
        """A REAL32 parameter (``ParameterError`` with result ``WRONG_TYPE`` for an INT32 one)."""
        _check_name(name)
        value = float(await self._call(name, "reading", self._param.get_param_float(name)))
        if not math.isfinite(value):
            raise ParameterError(f"reading {name}: the autopilot reported {value}", name=name)
        return value

    async def get_int(self, name: str) -> int:
        """An INT32 parameter (MAVSDK decodes PX4's bytewise encoding)."""
        _check_name(name)
        return int(await self._call(name, "reading", self._param.get_param_int(name)))

    async def set_float(self, name: str, value: float) -> float:
        """Write a REAL32 parameter and return the value read back (the autopilot's, not ours)."""
        _check_name(name)
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"refusing to write {value} to {name}: parameters must be finite")
        await self._call(name, "writing", self._param.set_param_float(name, value))
        return await self.get_float(name)

    async def set_int(self, name: str, value: int) -> int:
        """Write an INT32 parameter and return the value read back."""
        _check_name(name)
        if isinstance(value, bool) or not isinstance(value, int) or not -2**31 <= value < 2**31:
            raise ValueError(f"refusing to write {value!r} to {name}: not a 32-bit integer")
        await self._call(name, "writing", self._param.set_param_int(name, value))
        return await self.get_int(name)

    async def get_floats(self, names: Iterable[str]) -> ParameterReadout:
        """Read several REAL32 parameters one after the other; the ones that fail are listed, not raised."""
        values: dict[str, float] = {}
        failures: dict[str, str] = {}
        for name in names:
            try:
                values[name] = await self.get_float(name)
            except ParameterError as exc:
                failures[name] = exc.result or "no answer"
        return ParameterReadout(values, failures)
