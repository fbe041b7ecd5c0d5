"""One contender for a store lock, as its own process: `python lock_contender.py STORE GO RELEASE`.

Loads sweeps/lock.py by path (standard library and filelock only, so a hundred of these
start fast), waits until the file GO exists, tries the lock once and prints "won" or
"refused: <message>"; a winner holds the lock until the file RELEASE exists.
"""

import importlib.util
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("granjam_store_lock", ROOT / "sweeps" / "lock.py")
lock = importlib.util.module_from_spec(spec)
spec.loader.exec_module(lock)

store, go, release = (Path(a) for a in sys.argv[1:4])
print("ready", flush=True)
while not go.exists():
    time.sleep(0.001)
try:
    held = lock.StoreLock(store).acquire()
except lock.StoreLockedError as err:
    print(f"refused: {err}", flush=True)
    sys.exit(0)
print("won", flush=True)
while not release.exists():
    time.sleep(0.01)
held.release()
