"""``python -m tedhr_fmu.orchestrator ...``: the ``tedhr`` command line, for where the console script
is not on PATH (the same as ``tedhr ...``)."""

import sys

from .cli import main

sys.exit(main())
