"""Scene worker processes: start one per scene, hold its lock, wait for it, kill it and its whole group.

Every scene runs in a fresh ``python -m datagen.worker`` process (Blender grows in memory across scenes and a
crash must cost one scene only). Workers never outlive the run:

* each worker dies with the process that started it, however that process dies (``--parent-pid``, see
  :mod:`datagen.worker`); Linux's parent-death signal fires when the *thread* that started the worker ends,
  so the thread that starts a worker is the one that waits for it (:func:`run_worker`);
* :class:`WorkerSet` holds the workers one scheduler waits on, so that Ctrl-C or SIGTERM
  (``KeyboardInterrupt`` from ``pipelines/cli.py``) kills every one of them (:func:`kill_worker`: SIGKILL to the
  worker's process group, Blender included) before the exception goes on;
* a per-scene lock (``.work/locks/{scene:06d}.lock``, an ``flock`` inherited by the worker's process group)
  makes a re-run skip, and report as failed, a scene whose old worker is somehow still alive rather than run
  it twice (:func:`claim_scene`);
* each worker gets a scratch folder of its own as ``TMPDIR`` (its renders' EXR files, Blender's own
  ``blender_*`` folder), which this process removes when the worker ends, however it ends: a killed or
  timed-out worker leaves nothing in the machine's temporary folder.
"""
from __future__ import annotations

import fcntl
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Sequence

from dataset.io import read_json, write_bytes, write_json
from dataset.layout import DatasetLayout

ROOT = Path(__file__).resolve().parents[2]
WORKER = ("-m", "datagen.worker")
"""The scene worker program: the ``python`` arguments before the worker's own options. A run can be given
another (``generate_dataset(worker=...)``), e.g. a test's wrapper that makes chosen scenes' workers fail."""


def claim_scene(layout: DatasetLayout, sid: int) -> int | None:
    """An open descriptor holding the exclusive ``flock`` of scene ``sid``'s lock file, or None when a worker of
    scene ``sid`` still holds it (one whose scheduler was killed, or one of a concurrent run).

    The descriptor is passed to the worker, whose whole process group inherits it, so the lock is held exactly
    as long as any process of that worker lives, and a re-run never starts a second worker for the scene.
    (Workers also die with their scheduler, see :mod:`datagen.worker`; the lock covers what that cannot: a
    scheduler that is still alive, on this node or another one sharing the folder.)
    """
    path = layout.lock(sid)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def lock_holder(layout: DatasetLayout, sid: int) -> str:
    """``pid P on HOST`` of the worker recorded in scene ``sid``'s lock file."""
    try:
        text = layout.lock(sid).read_text().split()
    except OSError:
        text = []
    return f"pid {text[1]} on {text[0]}" if len(text) == 2 else "another process"


def kill_worker(proc: subprocess.Popen) -> None:
    """SIGKILL a worker's whole process group (Blender included) and reap it."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait()


class WorkerSet:
    """The scene worker processes one scheduler waits on, so that it can stop them all at once.

    Shared by the threads of the local pool (or the loop of a Ray chunk task). After :meth:`stop_all` no worker
    is started any more, and one that a thread starts in the meantime is killed as soon as it is added.
    """

    def __init__(self) -> None:
        self._procs: dict[int, subprocess.Popen] = {}
        self._lock = threading.Lock()
        self._stopping = False

    @property
    def stopping(self) -> bool:
        return self._stopping

    def add(self, sid: int, proc: subprocess.Popen) -> None:
        with self._lock:
            if not self._stopping:
                self._procs[sid] = proc
                return
        kill_worker(proc)

    def remove(self, sid: int) -> None:
        with self._lock:
            self._procs.pop(sid, None)

    def stop_all(self) -> None:
        """SIGKILL every worker's process group (Blender included) and reap them."""
        with self._lock:
            self._stopping = True
            procs = list(self._procs.values())
        for proc in procs:
            kill_worker(proc)


def run_worker(out: Path, lib_root: Path, spec_json: str, sid: int, timeout: float, threads: int,
               workers: WorkerSet, worker: Sequence[str] = WORKER) -> dict[str, Any]:
    """Run scene ``sid`` (its spec as JSON) in a worker process and return its result (``status`` ok|failed).

    ``threads``: render threads of the scene (the scheduler shares the cores among its workers); ``worker``:
    the worker program (:data:`WORKER`). The result is also saved to ``.work/results/{sid:06d}.json``.
    """
    layout = DatasetLayout(out)
    if workers.stopping:
        return {"scene_id": sid, "status": "failed", "reason": "not started: the run was stopped"}
    lock_fd = claim_scene(layout, sid)
    if lock_fd is None:  # its files belong to that worker: touch none of them
        return {"scene_id": sid, "status": "failed",
                "reason": f"not started: an earlier worker ({lock_holder(layout, sid)}) is still running this scene "
                          f"(lock {layout.lock(sid)})"}
    try:
        scratch = tempfile.mkdtemp(prefix=f"fpsynth_scene{sid:06d}_")
    except OSError:
        os.close(lock_fd)
        raise
    try:
        return _run_claimed(layout, lib_root, spec_json, sid, timeout, threads, workers, worker, lock_fd, scratch)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _run_claimed(layout: DatasetLayout, lib_root: Path, spec_json: str, sid: int, timeout: float, threads: int,
                 workers: WorkerSet, worker: Sequence[str], lock_fd: int, scratch: str) -> dict[str, Any]:
    """:func:`run_worker` once the scene's lock is held (``lock_fd``, closed here): start, wait, read the result."""
    spec_path, result_path, log_path = layout.spec(sid), layout.result(sid), layout.log(sid)
    try:
        write_bytes(spec_path, spec_json.encode())
        if result_path.exists():
            result_path.unlink()
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                   TMPDIR=scratch)
        # --parent-pid: the worker dies with this process (module docstring: this thread waits for it, below)
        cmd = [sys.executable, *worker, "--spec", str(spec_path), "--library", str(lib_root),
               "--out", str(layout.scene(sid)), "--result", str(result_path), "--threads", str(int(threads)),
               "--parent-pid", str(os.getpid())]
        t_start = time.perf_counter()
        with open(log_path, "w") as log:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=str(ROOT), env=env,
                                    start_new_session=True, pass_fds=(lock_fd,))
        os.ftruncate(lock_fd, 0)
        os.write(lock_fd, f"{platform.node() or 'localhost'} {proc.pid}\n".encode())
    finally:
        os.close(lock_fd)  # the worker's copy holds the lock from here on
    workers.add(sid, proc)
    try:
        rc = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill_worker(proc)
        return {"scene_id": sid, "status": "failed", "reason": f"timed out after {timeout:.0f} s (log: {log_path})"}
    finally:
        workers.remove(sid)
    result = {}
    if result_path.exists():
        try:
            result = read_json(result_path)
        except ValueError:
            result = {}
    if rc == 0 and result.get("status") == "ok":
        result["wall_s"] = time.perf_counter() - t_start  # includes process start and imports
        write_json(result_path, result)
        return result
    if not result.get("reason"):
        how = f"killed by signal {-rc}" if rc < 0 else f"exit code {rc}"
        result = {"scene_id": sid, "status": "failed", "reason": f"worker process {how} (log: {log_path})"}
    result["status"] = "failed"
    write_json(result_path, result)
    return result
