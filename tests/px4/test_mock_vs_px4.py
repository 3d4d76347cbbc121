"""The mock held to real PX4, differentially: the same scripted flight on both, the outcomes compared.

Each test flies one scenario of ``sitl.differential`` against PX4 SITL (instance 9) and the mock (one of
instances 80-89, speedup 1.0) at the same time, each with a raw pymavlink client on the API link and a ground
station on the GCS link, and fails on any divergence beyond the tolerances below. Waits and timings are in
each autopilot's own clock (``time_boot_ms``), so PX4 running at ~0.7x real time does not bias them.

What must be equal: the HEARTBEAT mode sequence, every COMMAND_ACK result, the MISSION_ITEM_REACHED seqs, and
which STATUSTEXTs are said. What may differ, and by how much, is in TOLERANCES, each with its reason.

Three divergences known when this was written (0xFF8 mask, REACHED seqs, reposition in the takeoff) have been
fixed in ``sitl``; their xfail wrappers are gone, so a regression fails.
"""

from __future__ import annotations

import pytest

from sitl.differential import (
    Divergence,
    M,
    Outcome,
    arm_and_disarm,
    compare,
    disarmed_commands,
    mission_with_speed_changes,
    offboard_in_the_air,
    reposition_during_takeoff,
    run_both,
    takeoff_and_land,
)

pytestmark = [pytest.mark.timeout(150), pytest.mark.usefixtures("px4_build")]  # skipped where PX4 SITL is absent

# Autopilot seconds / metres / m/s. PX4's run-to-run scatter (SIH traces, SUMMARY.md, and repeated runs here)
# is ±0.2-0.5 s for anything that hangs on the estimator, which wanders ±0.2-0.4 m while hovering.
TOLERANCES: dict[str, float] = {
    # (a) a 0/1 flag: must agree
    "armed after takeoff disarmed": 0.0,
    # (b) land detector 1.8-1.9 s after arming on PX4 (ground contact logic); 50 ms text timing + scatter
    "arm -> Takeoff detected": 0.5,
    # AUTO.TAKEOFF hands over to Hold at ~2.2 m while still climbing, 6.1-6.7 s after NAV_TAKEOFF here and in
    # the traces (the 3 s MPC_TKO_RAMP_T ramp, then the climb): 1 s covers PX4's own scatter
    "NAV_TAKEOFF -> LOITER": 1.0,
    "height at hand-over to LOITER m": 0.5,  # EKF z wander ±0.3 m plus the climb rate (0.9 m/s) x 0.2 s
    "peak height m": 0.4,  # the takeoff overshoot is ~0.25 m on PX4; EKF wander
    # touchdown, then PX4's land detector (3.6 s after touchdown in the traces): from 2.5 m PX4 took 7.0, 7.3,
    # 11.8 and (in a CI run) 6.2 s here, 9.2 s in the traces, the widest scatter of all (5.6 s); the mock takes
    # 9.3 s, near the middle, so the tolerance is half PX4's own spread and a margin: 3.5 s
    "NAV_LAND -> Landing detected": 3.5,
    "Landing detected -> Disarmed by landing": 0.5,  # COM_DISARM_LAND 2 s after the land detector's verdict
    # (c) flags, a parameter echo, and 4 s of offboard flight towards a point 3 m north
    "COM_OBL_RC_ACT echoed": 0.0,
    "in OFFBOARD after no-stream request": 0.0,
    "in OFFBOARD with 0xFF8 stream": 0.0,
    "north flown in offboard m": 0.6,  # 3.1-3.4 m on PX4; the estimate wanders ±0.3 m
    # COM_OF_LOSS_T is 1 s; the mode arrives by CURRENT_MODE at 20 Hz and our clock has ~10 ms resolution
    "last setpoint -> Failsafe activated": 0.25,
    "last setpoint -> LOITER": 0.25,
    # (d) an upload verdict must agree; the legs are 6 m at the commanded speeds
    "MISSION_ACK type": 0.0,
    "MISSION -> Mission finished": 2.0,  # ~13.3 s on PX4: takeoff ramp plus two legs
    "MISSION -> first REACHED 1": 2.0,
    "MISSION -> first REACHED 3": 2.0,
    "MISSION -> first REACHED 4": 2.0,
    "peak speed on the 2 m/s leg m/s": 0.5,
    "peak speed on the 4 m/s leg m/s": 0.8,  # a 6 m leg never reaches 4 m/s; how close depends on the jerk limits
    # (e) 8 m north from the ground; PX4 gets within 1 m ~7 s after the reposition
    "reposition -> within 1 m of the goal": 1.5,
    "distance to the goal at the end m": 0.7,
    # PX4's estimate wanders ±0.2-0.4 m in z while hovering (px4-facts 12) and it may still close the last
    # 0.3 m of the climb: -0.62 m in one CI run against the mock's 0.1
    "altitude error at the end m": 0.8,
}

# STATUSTEXTs PX4 says in some runs and not in others, so neither presence nor absence is a divergence:
# - "Preflight Fail: heading estimate not stable": at boot, now and then later (px4-facts.md, item 11).
# - "Switching to Offboard is currently not available": in the SIH traces (offboard_refused.csv) PX4 said it
#   on the in-air refusal; with this build here it said nothing in 4 of 4 runs (with and without a ground
#   station, base_mode 1 and 129). The ACKs (ACCEPTED, TEMPORARILY_REJECTED) are compared all the same.
OPTIONAL_TEXTS = frozenset({"Preflight Fail: heading estimate not stable",
                            "Switching to Offboard is currently not available"})

# The three divergences known when this was written (fixed in sitl by 05d3451, e3915bc, 17a4e0b), and every
# comparison each one makes fail; nothing else is excused.
MASK_0XFF8 = "mock refused SET_POSITION_TARGET_LOCAL_NED type mask 0xFF8 (FORCE set with acceleration ignored)"
REPOSITION_IN_TAKEOFF = "mock denied DO_REPOSITION during the takeoff"
REACHED_NON_POSITION = "mock sent MISSION_ITEM_REACHED for every item, where PX4 reports its seq_reached"
KNOWN: dict[str, str] = {
    "acks[OFFBOARD, 0xFF8 stream]": MASK_0XFF8,
    "figures[in OFFBOARD with 0xFF8 stream]": MASK_0XFF8,
    "text[Offboard setpoint ignored: force setpoints are not supported]": MASK_0XFF8,
    "acks[reposition 1 s into the takeoff]": REPOSITION_IN_TAKEOFF,
    "text[Reposition denied: not flying]": REPOSITION_IN_TAKEOFF,
    "timings[reposition -> within 1 m of the goal]": REPOSITION_IN_TAKEOFF,
    "figures[distance to the goal at the end m]": REPOSITION_IN_TAKEOFF,
    "figures[altitude error at the end m]": REPOSITION_IN_TAKEOFF,
    "reached": REACHED_NON_POSITION,
}


def judge(px4: Outcome, mock: Outcome, signatures: dict[str, str] | None = None) -> None:
    """Fail on any divergence; xfail if every divergence is one that a known (being fixed) divergence explains.

    ``signatures`` maps a divergence to the known divergence it shows (only where this scenario exercises it).
    """
    signatures = signatures or {}
    found: list[Divergence] = compare(px4, mock, TOLERANCES, OPTIONAL_TEXTS)
    if not found:
        return
    report = "\n".join(str(d) for d in found) + f"\n\n{px4.summary()}\n{mock.summary()}"
    unexplained = [d for d in found if d.what not in signatures]
    if not unexplained:
        names = sorted({signatures[d.what] for d in found})
        pytest.xfail("known divergence(s): " + "; ".join(names) + "\n" + report)
    pytest.fail(f"the mock diverges from PX4 ({len(unexplained)} unexplained):\n{report}", pytrace=False)


def _known(*names: str) -> dict[str, str]:
    return {what: name for what, name in KNOWN.items() if name in names}


def test_commands_in_the_disarmed_state_get_px4s_answers():
    """NAV_TAKEOFF disarmed; OFFBOARD with no stream (two ACCEPTED); arming refused without a stream, then accepted."""
    judge(*run_both(disarmed_commands, mock_instance=80))


def test_a_partner_that_is_not_a_ground_station_hears_the_same_texts_as_on_px4():
    """Arm and disarm with the client beating as MAV_TYPE_ONBOARD_CONTROLLER (a companion computer, not MAVSDK's GCS)."""
    judge(*run_both(arm_and_disarm, mock_instance=85, heartbeat_type=M.MAV_TYPE_ONBOARD_CONTROLLER))


def test_takeoff_and_land_follow_px4s_modes_texts_and_timings():
    """TAKEOFF -> LOITER (while climbing) -> LAND -> disarm after landing, with PX4's texts and timings."""
    judge(*run_both(takeoff_and_land, mock_instance=81))


def test_offboard_in_the_air_refusal_0xff8_stream_and_offboard_loss_to_hold():
    """OFFBOARD refused with no stream, accepted with a 0xFF8 stream; loss with COM_OBL_RC_ACT 5 -> Hold after ~1 s."""
    judge(*run_both(offboard_in_the_air, mock_instance=82))


def test_mission_with_speed_changes_reports_items_reached_as_px4():
    """DO_CHANGE_SPEED between waypoints: the MISSION_ITEM_REACHED seqs, the legs' speeds, the mission's end."""
    judge(*run_both(mission_with_speed_changes, mock_instance=83))


def test_reposition_one_second_into_the_takeoff_goes_there():
    """DO_REPOSITION (as MAVSDK's goto_location) 1 s after NAV_TAKEOFF: accepted, and the vehicle flies there."""
    judge(*run_both(reposition_during_takeoff, mock_instance=84))
