"""Scene worker processes: each renders scene after scene; hold each scene's lock; kill a worker's whole group.

A pool thread (or a Ray chunk task) keeps one serving ``python -m datagen.worker --serve`` process and sends it
its scenes one at a time (:func:`run_worker`): the interpreter, Blender and the label renderer start once per
worker, not per scene. A worker is replaced by a fresh one after :data:`SCENES_PER_WORKER` scenes (Blender grows
in memory across scenes), when it timed out, and when it crashed, so a crash costs one scene only. Workers
never outlive the run:

* each worker dies with the process that started it, however that process dies (``--parent-pid``, see
  :mod:`datagen.worker`); Linux's parent-death signal fires when the *thread* that started the worker ends,
  so a worker is only ever used by the thread that started it (:class:`WorkerSet` keeps one per thread), and
  it goes when that thread does;
* :class:`WorkerSet` holds the workers one scheduler waits on, so that Ctrl-C or SIGTERM
  (``KeyboardInterrupt`` from ``pipelines/cli.py``) kills every one of them (:func:`kill_worker`: SIGKILL to the
  worker's process group, Blender included) before the exception goes on;
* a per-scene lock (``.work/locks/{scene:06d}.lock``, an ``flock``) makes a re-run skip, and report as failed, a
  scene whose old worker is somehow still alive rather than run it twice (:func:`claim_scene`); the descriptor
  travels with the scene's job to the worker (SCM_RIGHTS), which holds it while it renders the scene;
* each worker gets a scratch folder of its own as ``TMPDIR`` (its renders' EXR files, Blender's own
  ``blender_*`` folder), which this process removes when the worker ends, however it ends (and the worker's
  reaper when this process dies first): a killed or timed-out worker leaves nothing in the machine's temporary
  folder.
"""
from __future__ import annotations

import fcntl
import json
import os
import platform
import shutil
import signal
import socket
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
SCENES_PER_WORKER = 10
"""Scenes one worker renders before a fresh one takes over: Blender's memory grows from scene to scene (and so
do the label meshes it keeps; docs/performance.md, "Worker memory")."""
_CLOSE_WAIT_S = 10.0


def claim_scene(layout: DatasetLayout, sid: int) -> int | None:
    """An open descriptor holding the exclusive ``flock`` of scene ``sid``'s lock file, or None when a worker of
    scene ``sid`` still holds it (one whose scheduler was killed, or one of a concurrent run).

    The descriptor is passed to the worker with the scene's job and held there until the scene's result is
    written (or the worker is gone), so a re-run never starts a second worker for the scene.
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


class SceneWorker:
    """One serving worker process (``datagen.worker --serve``): its process, our end of its job socket, its
    scratch folder and how many scenes it has been given."""

    def __init__(self, layout: DatasetLayout, lib_root: Path, worker: Sequence[str], log_path: Path) -> None:
        self.lib_root, self.worker = lib_root, tuple(worker)
        self.scratch = tempfile.mkdtemp(prefix="fpsynth_worker_")
        self.scenes, self._buffer = 0, b""
        ours, theirs = socket.socketpair()
        try:
            env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                       TMPDIR=self.scratch)
            # --parent-pid: the worker dies with this process (module docstring)
            cmd = [sys.executable, *worker, "--serve", str(theirs.fileno()), "--library", str(lib_root),
                   "--dataset", str(layout.root), "--parent-pid", str(os.getpid()), "--scratch", self.scratch]
            with open(log_path, "a") as log:  # what it says before its first job: that job's log
                self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=str(ROOT), env=env,
                                             start_new_session=True, pass_fds=(theirs.fileno(),))
        except BaseException:
            ours.close()
            shutil.rmtree(self.scratch, ignore_errors=True)
            raise
        finally:
            theirs.close()
        self.sock = ours

    def send(self, job: dict[str, Any], lock_fd: int) -> bool:
        """Hand the worker ``job`` and the scene's lock descriptor; False when the worker is gone."""
        self.scenes += 1
        try:
            socket.send_fds(self.sock, [json.dumps(job).encode() + b"\n"], [lock_fd])
            return True
        except OSError:
            return False

    def answer(self, timeout: float) -> int | None:
        """The job's exit code once the worker answers; None when it ends first. Raises
        ``subprocess.TimeoutExpired`` after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while b"\n" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise subprocess.TimeoutExpired(self.proc.args, timeout)
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                continue
            except OSError:
                data = b""
            if not data:
                return None
            self._buffer += data
        line, self._buffer = self._buffer.split(b"\n", 1)
        return int(json.loads(line)["rc"])

    def close(self, kill: bool = False) -> None:
        """End the worker (its input closed: it exits when idle; SIGKILL to its group with ``kill`` or when it
        does not) and remove its scratch folder."""
        self.sock.close()
        if kill:
            kill_worker(self.proc)
        else:
            try:
                self.proc.wait(timeout=_CLOSE_WAIT_S)
            except subprocess.TimeoutExpired:
                kill_worker(self.proc)
            try:  # its group: anything it started
                os.killpg(self.proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        shutil.rmtree(self.scratch, ignore_errors=True)


class WorkerSet:
    """The scene workers one scheduler uses, so that it can stop them all at once: the serving worker of each
    thread (:class:`SceneWorker`).

    Shared by the threads of the local pool (or the loop of a Ray chunk task). After :meth:`stop_all` no worker
    is started any more, and one that a thread starts in the meantime is killed at once. :meth:`close` ends the
    workers; as a context manager the set stops them all on an exception and closes them on the way out.
    """

    def __init__(self) -> None:
        self._serving: dict[int, SceneWorker] = {}
        self._lock = threading.Lock()
        self._stopping = False

    @property
    def stopping(self) -> bool:
        return self._stopping

    def __enter__(self) -> "WorkerSet":
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is not None:
            self.stop_all()
        self.close()

    def worker(self, layout: DatasetLayout, lib_root: Path, worker: Sequence[str],
               log_path: Path) -> SceneWorker | None:
        """This thread's serving worker for ``lib_root`` and the program ``worker``, started (its start-up output
        into ``log_path``) when it has none, a dead one, another program or one that has served its share of
        scenes; None once the set is stopping."""
        me = threading.get_ident()
        with self._lock:
            old = self._serving.get(me)
        if old is not None and (old.proc.poll() is not None or old.scenes >= SCENES_PER_WORKER
                                or old.lib_root != lib_root or old.worker != tuple(worker)):
            self.retire(old)
            old = None
        if old is not None:
            return old
        new = SceneWorker(layout, lib_root, worker, log_path)
        with self._lock:
            if not self._stopping:
                self._serving[me] = new
                return new
        new.close(kill=True)
        return None

    def retire(self, w: SceneWorker, kill: bool = False) -> None:
        """End worker ``w`` (see :meth:`SceneWorker.close`) and forget it."""
        with self._lock:
            for k in [k for k, v in self._serving.items() if v is w]:
                del self._serving[k]
        w.close(kill=kill)

    def stop_all(self) -> None:
        """SIGKILL every worker's process group (Blender included) and reap them."""
        with self._lock:
            self._stopping = True
            procs = [w.proc for w in self._serving.values()]
        for proc in procs:
            kill_worker(proc)

    def close(self) -> None:
        """End every serving worker (killed if :meth:`stop_all` was called) and remove their scratch folders."""
        with self._lock:
            serving, self._serving = list(self._serving.values()), {}
        for w in serving:
            w.close(kill=self._stopping)


def run_worker(out: Path, lib_root: Path, spec_json: str, sid: int, timeout: float, threads: int,
               workers: WorkerSet, worker: Sequence[str] = WORKER) -> dict[str, Any]:
    """Render scene ``sid`` (its spec as JSON) with this thread's serving worker and return its result
    (``status`` ok|failed).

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
        return _run_claimed(layout, lib_root, spec_json, sid, timeout, threads, workers, worker, lock_fd)
    finally:
        os.close(lock_fd)  # the worker's copy holds the lock until the scene is done


def _run_claimed(layout: DatasetLayout, lib_root: Path, spec_json: str, sid: int, timeout: float, threads: int,
                 workers: WorkerSet, worker: Sequence[str], lock_fd: int) -> dict[str, Any]:
    """:func:`run_worker` once the scene's lock is held (``lock_fd``): send the job, wait, read the result."""
    spec_path, result_path, log_path = layout.spec(sid), layout.result(sid), layout.log(sid)
    write_bytes(spec_path, spec_json.encode())
    if result_path.exists():
        result_path.unlink()
    open(log_path, "w").close()  # the worker appends to it
    job = {"spec": str(spec_path), "out": str(layout.scene(sid)), "result": str(result_path), "log": str(log_path),
           "threads": int(threads)}
    t_start = time.perf_counter()
    for _ in range(2):  # a worker that died while idle is replaced once
        w = workers.worker(layout, lib_root, worker, log_path)
        if w is None:
            return {"scene_id": sid, "status": "failed", "reason": "not started: the run was stopped"}
        os.ftruncate(lock_fd, 0)
        os.write(lock_fd, f"{platform.node() or 'localhost'} {w.proc.pid}\n".encode())
        if w.send(job, lock_fd):
            break
        workers.retire(w, kill=True)
    else:
        return {"scene_id": sid, "status": "failed", "reason": f"the worker could not be started (log: {log_path})"}
    try:
        rc = w.answer(timeout)
    except subprocess.TimeoutExpired:
        workers.retire(w, kill=True)
        return {"scene_id": sid, "status": "failed", "reason": f"timed out after {timeout:.0f} s (log: {log_path})"}
    if rc is None:  # the worker ended during the scene: its exit code is the scene's
        w.proc.wait()
        rc = w.proc.returncode
        workers.retire(w, kill=True)
    result = {}
    if result_path.exists():
        try:
            result = read_json(result_path)
        except ValueError:
            result = {}
    if rc == 0 and result.get("status") == "ok":
        result["wall_s"] = time.perf_counter() - t_start  # a worker's first scene: its start and imports too
        write_json(result_path, result)
        return result
    if not result.get("reason"):
        how = f"killed by signal {-rc}" if rc < 0 else f"exit code {rc}"
        result = {"scene_id": sid, "status": "failed", "reason": f"worker process {how} (log: {log_path})"}
    result["status"] = "failed"
    write_json(result_path, result)
    return result
