"""``python -m mission ...`` runs the ``buddydrone`` command line (same as the console script)."""

import sys

from mission.cli import main

sys.exit(main())
