"""Every flown default says why, and docs/settings.md is the code's own (tools/settings_reference.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_every_setting_is_explained_and_the_reference_is_current():
    proc = subprocess.run([sys.executable, "tools/settings_reference.py", "--check"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
