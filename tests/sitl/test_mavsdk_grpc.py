"""The gRPC MAVSDK-Python (3.x, with its bundled mavsdk_server) flies the mock autopilot.

The two MAVSDK generations cannot live in one environment, so the client runs
in its own virtualenv: ``$BUDDYDRONE_MAVSDK3_PYTHON`` if set (``.ci/run``
builds one), else ``.venv-mavsdk3`` next to the repository, created on first
use from PyPI.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CLIENT = Path(__file__).parent / "clients" / "grpc_square_flight.py"


def _mavsdk3_python() -> str:
    env_python = os.environ.get("BUDDYDRONE_MAVSDK3_PYTHON")
    if env_python:
        return env_python
    venv = REPO / ".venv-mavsdk3"
    python = venv / "bin" / "python"
    if not python.exists():
        try:
            subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
            subprocess.run([str(python), "-m", "pip", "install", "-q", "mavsdk>=3.17,<4"], check=True, timeout=600)
        except (subprocess.SubprocessError, OSError) as exc:
            pytest.skip(f"cannot build the MAVSDK 3.x virtualenv ({exc}); set BUDDYDRONE_MAVSDK3_PYTHON")
    return str(python)


@pytest.mark.timeout(300)
def test_grpc_mavsdk_flies_takeoff_offboard_square_hold_land_disarm(autopilot_factory):
    python = _mavsdk3_python()
    ap = autopilot_factory(speedup=4.0)
    proc = subprocess.run([python, str(CLIENT), "14540"], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["health_ok"] and result["disarmed"]
    assert len(result["corners"]) == 4
    assert result["mode_after_stop"].endswith("HOLD")
    assert result["takeoff_altitude_m"] == pytest.approx(2.5)
    assert not ap.snapshot().armed
