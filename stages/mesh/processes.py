"""Whether work can be handed to forked child processes (the postprocess candidates, the grid route
run alongside)."""
from __future__ import annotations

import multiprocessing
import os


def cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def can_fork_two() -> bool:
    """Two cores, the ``fork`` start method, and no daemonic process (a dask worker of ``hexcube bench``,
    or a child itself), which may not have children."""
    return (cores() >= 2 and "fork" in multiprocessing.get_all_start_methods()
            and not multiprocessing.current_process().daemon)
