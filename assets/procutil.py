"""Small helpers for the worker processes of this package: children that never outlive their parent.

``die_with_parent()`` is meant to be the first thing a worker does, either as ``preexec_fn`` of
``subprocess.Popen`` (it runs in the child between fork and exec, and the setting survives the exec) or at the
start of a ``multiprocessing.Process`` target::

    subprocess.Popen(cmd, preexec_fn=die_with_parent)          # a scene worker
    multiprocessing.Process(target=work, args=(os.getpid(), ...))  # then work() calls die_with_parent(ppid)

On Linux the kernel delivers SIGKILL to the child when its parent dies, however the parent dies (SIGKILL
included), through ``prctl(PR_SET_PDEATHSIG)``. Caveat of that call: "parent" is the *thread* that forked
the child, so start workers from a thread that lives as long as they should (the main thread, normally).
Elsewhere a daemon thread in the child polls ``os.getppid()`` once a second and exits the child when it
changes (the child is re-parented when its parent dies).
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_POLL_S = 1.0
# loaded once at import: dlopen in a child forked from a threaded parent could wait on a lock held by a thread
# that does not exist in the child
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def die_with_parent(parent_pid: int | None = None) -> None:
    """Arrange for this process to be killed (SIGKILL) as soon as its parent process dies.

    ``parent_pid``: the pid of the parent that started us, to close the race where the parent died before this
    call (the child then already has a new parent, and exits at once). ``None`` reads ``os.getppid()`` now,
    which is right in a ``preexec_fn`` (it runs before the parent can have gone anywhere it could not see).
    Safe to call in a ``preexec_fn``: no imports, no locks taken on Linux.
    """
    expected = os.getppid() if parent_pid is None else parent_pid
    if _LIBC is None or _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        _start_watchdog(expected)
    if os.getppid() != expected:  # the parent died before the call above took effect
        os._exit(1)


def _start_watchdog(expected_parent: int) -> None:
    def watch() -> None:
        while os.getppid() == expected_parent:
            time.sleep(_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def reset_signals_in_worker() -> None:
    """In a forked worker: ignore Ctrl-C (the parent, which gets it too, stops its workers itself) and let
    SIGTERM kill at once (a forked child inherits the parent's Python handlers, such as one that turns SIGTERM
    into ``KeyboardInterrupt``, which would run the parent's clean-up code in the child)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
