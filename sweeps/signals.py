"""How a sweep's coordinator takes signals: SIGTERM stops it as a first Ctrl-C does, and the
worker processes it starts ignore SIGINT, so that a Ctrl-C reaches the coordinator alone.

STOPPING is set once a stop was requested; sweeps.run sets it on Ctrl-C too.
"""

from __future__ import annotations

import signal
import threading

#: set once a stop was requested (Ctrl-C or SIGTERM): a later SIGTERM does not cut the checkpointing short
STOPPING = threading.Event()


class sigterm_stops:
    """SIGTERM stops the CLI's sweep as a first Ctrl-C does (running runs checkpoint, exit
    130), main thread only. Why: a sweep started in the background by a script inherits
    SIGINT ignored, and batch schedulers send SIGTERM before they kill. A SIGTERM that
    arrives while a stop is under way is ignored (a second Ctrl-C still stops the wait)."""

    def __enter__(self):
        self.saved = None
        STOPPING.clear()
        if threading.current_thread() is threading.main_thread():
            self.saved = signal.signal(signal.SIGTERM, self._handle)
        return self

    @staticmethod
    def _handle(signum, frame):
        if not STOPPING.is_set():
            STOPPING.set()
            raise KeyboardInterrupt

    def __exit__(self, *exc):
        if self.saved is not None:
            signal.signal(signal.SIGTERM, self.saved)


class sigint_ignored:
    """SIGINT ignored inside (main thread only): processes started here inherit it, so a
    Ctrl-C to the whole process group reaches the coordinator alone, which stops them."""

    def __enter__(self):
        self.saved = None
        if threading.current_thread() is threading.main_thread():
            self.saved = signal.signal(signal.SIGINT, signal.SIG_IGN)
        return self

    def __exit__(self, *exc):
        if self.saved is not None:
            signal.signal(signal.SIGINT, self.saved)


__all__ = ["STOPPING", "sigint_ignored", "sigterm_stops"]
