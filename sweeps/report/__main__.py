"""`python -m sweeps.report`: see sweeps.report.cli."""

import sys

from sweeps.report.cli import main

sys.exit(main())
