"""Lockstep between the mock and the loop that flies it (sitl.lockstep, sitl.sim_clock.LockstepClock).

The mock runs over real UDP with a pymavlink ground station; the loop is a real asyncio loop.
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from pymavlink import mavutil

from sitl import MockAutopilot, SitlConfig
from sitl.lockstep import LockstepGate
from sitl.sim_clock import LockstepClock

INSTANCE = 75  # clear of the other suites' mock instances


def test_the_gate_holds_at_the_grant_and_lets_go_when_it_goes_stale():
    gate = LockstepGate(stall_s=0.2)
    try:
        assert math.isinf(gate.limit_s(time.monotonic()))  # before the first grant time runs free
        gate.grant(3.0)
        assert gate.limit_s(time.monotonic()) == 3.0
        gate.grant(2.0)  # never backwards
        assert gate.limit_s(time.monotonic()) == 3.0
        assert math.isinf(gate.limit_s(time.monotonic() + 0.5)) and gate.stalls == 1  # stale: free, counted once
        assert math.isinf(gate.limit_s(time.monotonic() + 0.6)) and gate.stalls == 1
        gate.grant(2.5)  # after a stall the next grant holds again, wherever the time went
        assert gate.limit_s(time.monotonic()) == 2.5
        woken: list[float] = []
        gate.call_when_passed(1.0, lambda: woken.append(1.0))
        gate.call_when_passed(0.5, lambda: woken.append(0.5))
        gate.passed(0.7, 100.0)
        assert woken == [0.5]
        gate.passed(1.0, 100.1)
        assert woken == [0.5, 1.0]
        assert gate.simulated_at(100.05, now_s=1.0) == 0.7  # a stamp maps to the time recorded then
        assert gate.max_pace() == math.inf
        with gate.real_time():
            assert gate.max_pace() == 1.0
        assert gate.max_pace() == math.inf
    finally:
        gate.close()


def test_the_mock_waits_for_a_slow_loop_and_its_telemetry_still_parses():
    gate = LockstepGate(stall_s=1.0)
    ap = MockAutopilot(SitlConfig(instance=INSTANCE, speedup=50.0), lockstep=gate).start()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ap.config.gcs_remote_port}", source_system=245, dialect="development")
    try:
        clock = LockstepClock(ap, gate)
        overshoot: list[float] = []

        async def slow_loop() -> None:
            await clock.sleep_until(clock.now())  # hold where it is, then lead
            t = clock.now()
            for _ in range(20):
                t += 0.02
                await clock.sleep_until(t)
                time.sleep(0.03)  # a tick's work takes longer than the tick: free-running at 50x, 1.5 s would pass
                overshoot.append(clock.now() - t)

        asyncio.run(slow_loop())
        assert max(overshoot) <= ap.dt_s + 1e-6, overshoot  # the mock never ran ahead of the loop by more than a step
        held = clock.now()
        time.sleep(0.3)
        assert clock.now() - held <= ap.dt_s + 1e-6  # no grant, not stale yet: held
        time.sleep(1.5)  # stale after 1.0 s; then 0.8 s free: 40 s at 50x, > 5 s even with the mock at a fifth of its pace
        assert clock.now() - held > 5.0  # the grant went stale: time runs free at the ceiling again
        assert gate.stalls == 1
        # bundled datagrams (several messages in one) parse as PX4's do in any MAVLink client
        heartbeat = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0)
        attitude = gcs.recv_match(type="ATTITUDE", blocking=True, timeout=5.0)
        assert heartbeat is not None and attitude is not None
        assert ap.endpoints[1].link.stats.sent_messages > 50
    finally:
        gcs.close()
        ap.stop()
        gate.close()


def test_a_real_time_section_runs_no_faster_than_the_wall_clock():
    gate = LockstepGate(stall_s=5.0)
    ap = MockAutopilot(SitlConfig(instance=INSTANCE, speedup=20.0), lockstep=gate).start()
    try:
        clock = LockstepClock(ap, gate)

        async def loop() -> tuple[float, float]:
            await clock.sleep_until(clock.now())
            t = clock.now()
            started_sim, started_wall = t, time.monotonic()
            async with clock.real_time():
                while time.monotonic() - started_wall < 0.5:
                    t += 0.02
                    await clock.sleep_until(t)
            return clock.now() - started_sim, time.monotonic() - started_wall

        sim, wall = asyncio.run(loop())
        assert sim == pytest.approx(wall, abs=0.1), (sim, wall)  # 20x outside; 1x inside
    finally:
        ap.stop()
        gate.close()
