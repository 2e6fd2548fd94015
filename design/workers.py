"""Where a synthesis's or a campaign's tasks run: local pool workers, or a Dask cluster.

A process pool's workers finish their current task when the parent dies; a
synthesis or campaign killed with SIGKILL (which no handler sees) would
leave them solving LMIs or simulating for minutes.  Each worker therefore
watches its parent and exits as soon as it is gone.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any

from design.errors import UsageError

__all__ = ["dask_client", "exit_with_parent"]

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


def dask_client(address: str) -> Any:
    """A ``distributed.Client`` connected to the scheduler at ``address``, with at least one worker.

    Raises
    ------
    UsageError
        Without the optional ``distributed`` package, when the scheduler cannot
        be reached, or when it has no workers.
    """
    try:
        from distributed import Client
    except ImportError as exc:  # optional dependency
        raise UsageError("--dask-scheduler (dask_scheduler) needs the 'distributed' package "
                         "(pip install 'loadwatch[dask]')") from exc
    try:
        client = Client(address)
    except (OSError, ValueError) as exc:  # refused, timed out, or not an address
        raise UsageError(f"--dask-scheduler (dask_scheduler): cannot reach a scheduler at "
                         f"{address!r}: {exc}") from exc
    if not client.nthreads():
        client.close()
        raise UsageError(f"--dask-scheduler (dask_scheduler): the cluster at {address!r} has no workers")
    return client
