"""Worker processes that do not outlive the process that started them.

A process pool's workers finish their current task when the parent dies; a
synthesis or campaign killed with SIGKILL (which no handler sees) would
leave them solving LMIs or simulating for minutes.  Each worker therefore
watches its parent and exits as soon as it is gone.
"""

from __future__ import annotations

import os
import threading
import time

__all__ = ["exit_with_parent"]

# Exit status of a worker whose parent died (EX_SOFTWARE of sysexits.h is
# 70; this one is its own, so that it is recognisable in a process table).
ORPHAN_EXIT = 75


def exit_with_parent(poll_s: float = 0.2) -> None:
    """In a pool worker's initializer: exit when the parent process is gone.

    The parent's death re-parents the worker (``os.getppid`` changes), which a
    daemon thread notices within ``poll_s`` seconds.
    """
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(ORPHAN_EXIT)

    threading.Thread(target=watch, name="loadwatch-parent-watch", daemon=True).start()
