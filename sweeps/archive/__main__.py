"""`python -m sweeps.archive`: see sweeps.archive.main."""

import sys

from sweeps.archive import main

sys.exit(main())
