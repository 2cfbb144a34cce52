"""The asset build's worker processes: our own small pool (:class:`WorkerPool`; not ``concurrent.futures``, whose
``max_tasks_per_child`` deadlocks on CPython 3.11 after a few recycles).

Each worker takes one asset at a time through its own pipe and answers with :func:`safe_process`'s result, so
the parent (:func:`assets.build.build_library`) always knows which asset a worker holds; what it does with a
crash, a time limit and recycling is said in :mod:`assets.build`'s docstring.
"""
from __future__ import annotations

import multiprocessing
import os
import shutil
import signal
import sys
import tempfile
import time
from dataclasses import dataclass
from multiprocessing.connection import wait as wait_ready
from pathlib import Path
from typing import Any

from assets.asset_folder import process_asset
from assets.normalize import MeshRejected, NormalizeOptions
from assets.procutil import die_with_parent, reset_signals_in_worker
from assets.sources import SourceAsset
from dataset.io import make_temp_dir

__all__ = ["Worker", "WorkerPool", "exit_description", "safe_process"]


def safe_process(asset, lib_root, opts, key, val_fraction, split_seed, hull_cache=None):
    """Worker entry point: never raises, returns (key, entry | None, reason | None)."""
    try:
        return key, process_asset(asset, lib_root, opts, key, val_fraction, split_seed, hull_cache), None
    except MeshRejected as exc:
        return key, None, exc.reason
    except Exception as exc:  # a bad file must never stop the run
        return key, None, f"{type(exc).__name__}: {exc}"


def _worker_main(conn, parent_pid: int, scratch: str, lib_root: str, opts: NormalizeOptions, val_fraction: float,
                 split_seed: int, hull_cache: str | None = None) -> None:
    """A worker process: asset after asset from ``conn`` until it reads ``None`` or the pipe closes."""
    die_with_parent(parent_pid)
    reset_signals_in_worker()
    tempfile.tempdir = scratch  # V-HACD's scratch files: removed by the parent even when this worker is killed
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        key, asset = task
        conn.send(safe_process(asset, lib_root, opts, key, val_fraction, split_seed, hull_cache))


@dataclass(eq=False)
class Worker:
    process: Any                   # multiprocessing.Process
    conn: Any                      # our end of its pipe
    scratch: Path                  # its tempfile.tempdir
    finished: int = 0              # assets it has returned
    key: str | None = None         # the asset it holds now
    started: float = 0.0           # time.monotonic() when it got that asset


class WorkerPool:
    """Up to ``size`` worker processes, each replaced after ``recycle_after`` assets or when it dies."""

    def __init__(self, size: int, recycle_after: int, scratch_root: Path, worker_args: tuple):
        # fork where it is the platform's way: workers start in milliseconds with the libraries already imported
        method = "fork" if sys.platform.startswith("linux") else "spawn"
        self._ctx = multiprocessing.get_context(method)
        if method == "fork":
            _preload_worker_modules()
        self._recycle_after = recycle_after
        self._scratch_root = scratch_root
        self._args = worker_args
        self.slots: list[Worker | None] = [None] * size

    def busy(self) -> list[Worker]:
        return [w for w in self.slots if w is not None and w.key is not None]

    def submit(self, key: str, asset: SourceAsset) -> bool:
        """Give ``key`` to an idle slot (starting or replacing its worker as needed); False when none is idle."""
        for i, w in enumerate(self.slots):
            if w is not None and w.key is not None:
                continue
            for _ in range(2):  # a worker that died while idle breaks the pipe: replace it and try again
                if w is None or w.finished >= self._recycle_after or not w.process.is_alive():
                    if w is not None:
                        self.stop(w)
                    w = self.slots[i] = self._start()
                try:
                    w.conn.send((key, asset))
                except (BrokenPipeError, OSError):
                    w.finished = self._recycle_after
                    continue
                w.key, w.started = key, time.monotonic()
                return True
            raise RuntimeError(f"could not start an asset worker process (exit status {w.process.exitcode})")
        return False

    def _start(self) -> Worker:
        # hidden, in the library: what a killed build leaves there, the next build removes
        scratch = make_temp_dir(self._scratch_root, prefix=".worker.")
        ours, theirs = self._ctx.Pipe()
        process = self._ctx.Process(target=_worker_main, args=(theirs, os.getpid(), str(scratch), *self._args),
                                    name="fpsynth-asset-worker", daemon=True)
        process.start()
        theirs.close()
        return Worker(process, ours, scratch)

    def stop(self, w: Worker, kill: bool = False) -> None:
        """End ``w`` (politely after its current asset, or with SIGKILL) and remove its scratch folder."""
        if w.process.is_alive():
            if not kill:
                try:
                    w.conn.send(None)
                except (BrokenPipeError, OSError):
                    pass
                w.process.join(5)
            if w.process.is_alive():
                w.process.kill()
        w.process.join()
        w.conn.close()
        shutil.rmtree(w.scratch, ignore_errors=True)
        self.slots = [None if s is w else s for s in self.slots]

    def wait(self, timeout: float | None) -> list[Worker]:
        """Busy workers that returned a result or died, waiting at most ``timeout`` seconds."""
        busy = self.busy()
        handles = {}
        for w in busy:
            handles[id(w.conn)] = w
            handles[w.process.sentinel] = w
        ready = wait_ready([w.conn for w in busy] + [w.process.sentinel for w in busy], timeout)
        out = []
        for r in ready:
            w = handles[r if isinstance(r, int) else id(r)]
            if w not in out:
                out.append(w)
        return out

    def close(self) -> None:
        """Kill every worker (the build is over or interrupted); their assets' temp folders are the caller's."""
        for w in [w for w in self.slots if w is not None]:
            self.stop(w, kill=w.key is not None)


def _preload_worker_modules() -> None:
    """Import once, here, what every worker imports, so that forked workers start with it, and pybullet's
    banner (written to stderr from C on import) appears never instead of once per worker."""
    import assets.procedural  # noqa: F401

    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet  # noqa: F401
    finally:
        os.dup2(saved, 2)
        os.close(devnull)
        os.close(saved)


def exit_description(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit status {exitcode}"
