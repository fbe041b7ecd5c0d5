"""Make the repository root (granjam) and tests/ (naive.py references) importable."""

import sys
from pathlib import Path

_TESTS = Path(__file__).resolve().parents[1]
for path in (_TESTS.parent, _TESTS):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))
