"""``buddydrone sitl`` as a user runs it: a process that speaks MAVLink and stops cleanly."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from pymavlink import mavutil


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "mission.cli", "sitl", *args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )


def test_sitl_command_serves_mavlink_and_stops_on_sigterm():
    proc = _start("--instance", "2", "--speedup", "2", "--home", "51.5,-0.12,20")
    try:
        conn = mavutil.mavlink_connection("udpin:127.0.0.1:14542", source_system=255, dialect="development")
        hb = conn.wait_heartbeat(timeout=15)
        assert hb is not None and conn.target_system == 3  # instance 2 -> system id 3
        home = conn.recv_match(type="HOME_POSITION", blocking=True, timeout=10)
        assert home is not None and abs(home.latitude / 1e7 - 51.5) < 1e-4
        conn.close()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    assert "stopped" in out
    assert "Traceback" not in out


def test_sitl_command_refuses_bad_home_with_a_message():
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "sitl", "--home", "95,8,400"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert "latitude" in proc.stderr and "Traceback" not in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "sitl", "--home", "abc"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "LAT,LON,ALT" in proc.stderr


def test_sitl_command_refuses_unknown_parameter():
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "sitl", "--param", "NOPE=1"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "unknown PX4 parameter" in proc.stderr


def test_sitl_ctrl_c_stops_cleanly():
    proc = _start("--instance", "3", "--speedup", "1")
    try:
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0 and "Traceback" not in out


def test_a_second_mock_on_the_same_instance_is_refused_clearly():
    from sitl import MockAutopilot, SitlConfig

    first = MockAutopilot(SitlConfig(instance=7)).start()
    try:
        proc = subprocess.run([sys.executable, "-m", "mission.cli", "sitl", "--instance", "7"], capture_output=True, text=True, timeout=30, check=False)
    finally:
        first.stop()
    assert proc.returncode == 2
    assert "cannot bind UDP port" in proc.stderr and "Traceback" not in proc.stderr
