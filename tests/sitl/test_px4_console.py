"""Reading real PX4's console (no PX4 needed): when it is ready, and when its own simulator stopped a sensor."""

from __future__ import annotations

from pathlib import Path

from sitl.px4_sitl import Px4Sitl


def _console(*lines: str) -> Px4Sitl:
    px4 = Px4Sitl(4, build_dir=Path("/nonexistent"))  # never started: the lines are fed as its reader would
    for line in lines:
        px4._note(line)
    return px4


def test_a_sensor_lost_after_arming_is_the_simulators_fault():
    px4 = _console("INFO  [commander] Ready for takeoff!", "INFO  [commander] Armed by external command",
                   "INFO  [commander] Takeoff detected",
                   "WARN  [health_and_arming_checks] Preflight Fail: No valid data from Baro 0",
                   "WARN  [health_and_arming_checks] Preflight Fail: No valid data from Compass 0")
    assert px4.sensor_lost_in_flight == "WARN  [health_and_arming_checks] Preflight Fail: No valid data from Baro 0"


def test_a_sensor_still_starting_before_arming_is_not_a_loss():
    px4 = _console("WARN  [health_and_arming_checks] Preflight Fail: No valid data from Baro 0",
                   "WARN  [health_and_arming_checks] Preflight Fail: heading estimate not stable",
                   "INFO  [commander] Ready for takeoff!", "INFO  [commander] Armed by external command",
                   "WARN  [failsafe] Failsafe activated")
    assert px4.sensor_lost_in_flight is None
