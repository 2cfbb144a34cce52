"""What this process may use of the machine: the one count of usable CPU cores.

Worker pools (asset builds, scene generation, data loaders) size themselves by :func:`usable_cores`, the cores
the process's CPU affinity allows (a container's or ``taskset``'s limit), not ``os.cpu_count()``, the cores
the machine has. It lives in the dataset layer so that every package above may call it.
"""
from __future__ import annotations

import os

__all__ = ["usable_cores"]


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask where the OS has one, else the machine's)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1
