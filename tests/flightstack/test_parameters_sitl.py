"""Vehicle.params against the mock autopilot over real UDP and unmodified MAVSDK."""

from __future__ import annotations

import math
import time

import pytest

from flightstack import ParameterError, Vehicle
from flightstack.parameters import MAX_NAME_LENGTH

pytestmark = pytest.mark.timeout(120)


def _url(instance: int) -> str:
    return f"udpin://0.0.0.0:{14540 + instance}"


async def test_reads_and_writes_real32_and_int32_parameters(sitl):
    ap, instance = sitl(speedup=5.0, params={"MPC_ACC_HOR": 2.5})
    vehicle = await Vehicle.connect(_url(instance), timeout_s=10.0, wait_healthy=False)
    try:
        # a value set at boot, not PX4's default of 3
        assert await vehicle.params.get_float("MPC_ACC_HOR") == pytest.approx(2.5)
        # INT32 travels bytewise-encoded in the float field (PX4's PARAM_ENCODE_BYTEWISE)
        assert await vehicle.params.get_int("COM_OBL_RC_ACT") == 0
        assert await vehicle.params.set_int("COM_OBL_RC_ACT", 5) == 5
        assert ap.params.get("COM_OBL_RC_ACT") == 5  # the autopilot's own store changed
        assert await vehicle.params.set_float("MPC_XY_CRUISE", 3.5) == pytest.approx(3.5)
        assert ap.params.get("MPC_XY_CRUISE") == pytest.approx(3.5)
        readout = await vehicle.params.get_floats(["MPC_JERK_AUTO", "MPC_XY_VEL_MAX", "NO_SUCH_PARAM"])
        assert readout.values == pytest.approx({"MPC_JERK_AUTO": 4.0, "MPC_XY_VEL_MAX": 12.0})
        assert set(readout.failures) == {"NO_SUCH_PARAM"}
    finally:
        await vehicle.close()


async def test_bad_names_values_and_types_are_clear_errors_and_nothing_is_written(sitl):
    ap, instance = sitl(speedup=5.0)
    vehicle = await Vehicle.connect(_url(instance), timeout_s=10.0, wait_healthy=False)
    try:
        before = ap.params.get("MPC_XY_CRUISE")
        for value in (math.nan, math.inf):
            with pytest.raises(ValueError, match="finite"):
                await vehicle.params.set_float("MPC_XY_CRUISE", value)
        assert ap.params.get("MPC_XY_CRUISE") == before
        with pytest.raises(ValueError, match="32-bit"):
            await vehicle.params.set_int("COM_OBL_RC_ACT", 2**40)
        with pytest.raises(ValueError, match="parameter name"):
            await vehicle.params.get_float("X" * (MAX_NAME_LENGTH + 1))
        with pytest.raises(ParameterError, match="NO_SUCH_PARAM") as missing:
            await vehicle.params.get_float("NO_SUCH_PARAM")
        assert missing.value.name == "NO_SUCH_PARAM"
        with pytest.raises(ParameterError, match="COM_OBL_RC_ACT"):  # an INT32 read as a float
            await vehicle.params.get_float("COM_OBL_RC_ACT")
    finally:
        await vehicle.close()


async def test_a_request_past_its_deadline_is_waited_for_before_mavsdk_is_destroyed(sitl):
    """PX4 does not answer for a name it lacks; MAVSDK gives up after 3 s.  A shorter deadline
    reports at once, and close() waits for MAVSDK's call (destroying MAVSDK under it hung)."""
    _ap, instance = sitl(speedup=5.0)
    vehicle = await Vehicle.connect(_url(instance), timeout_s=10.0, wait_healthy=False)
    vehicle.params.timeout_s = 0.5
    t0 = time.monotonic()
    try:
        with pytest.raises(ParameterError, match=r"no answer within 0\.5 s"):
            await vehicle.params.get_float("NO_SUCH_PARAM")
        assert time.monotonic() - t0 < 2.0
    finally:
        await vehicle.close()
    assert time.monotonic() - t0 < 8.0
