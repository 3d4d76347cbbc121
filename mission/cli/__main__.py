"""``python -m mission.cli ...`` runs the ``buddydrone`` command line (same as the console script).

Why this file: running the package's ``__init__`` as ``__main__`` would make a second
copy of the module whose ``UserError`` is not the one subcommands raise; going
through ``mission.cli.main`` keeps one copy.
"""

import sys

from mission.cli import main

sys.exit(main())
