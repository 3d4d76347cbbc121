"""The package graph runs one way (the contracts in pyproject.toml's ``[tool.importlinter]``).

mission -> controllers -> perception | flightstack, and nothing that ships imports
``sitl`` except the command line's simulation front-ends.  A new import that
breaks the rule fails here, naming the chain (``lint-imports`` prints it).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_import_contracts_are_kept():
    proc = subprocess.run([sys.executable, "-c", "import sys; from importlinter.cli import lint_imports; "
                           "sys.exit(lint_imports(no_cache=True, no_logo=True))"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "2 kept, 0 broken" in proc.stdout, proc.stdout


def test_the_contracts_catch_a_layer_violation(tmp_path):
    # The check can fail: the same contracts reject perception importing controllers.
    config = tmp_path / "contracts.toml"
    config.write_text((ROOT / "pyproject.toml").read_text().replace(
        'layers = ["mission", "controllers", "perception | flightstack"]',
        'layers = ["mission", "perception", "controllers | flightstack"]'))
    proc = subprocess.run([sys.executable, "-c", "import sys; from importlinter.cli import lint_imports; "
                           f"sys.exit(lint_imports(config_filename={str(config)!r}, no_cache=True, no_logo=True))"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode != 0
    assert "BROKEN" in proc.stdout and "controllers" in proc.stdout
