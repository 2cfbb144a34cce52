"""Scenes, start to finish, in a worker process: Blender, labels, BOP folder.

    python -m datagen.worker --spec SPEC.json --library LIB --out DATASET/scenes/000017 --result RESULT.json
                             [--threads N] [--parent-pid PID [--scratch DIR]]
    python -m datagen.worker --serve FD --library LIB [--parent-pid PID [--scratch DIR]]

The first form renders one scene: exit code 0 = written, 3 = the scene failed for a recorded reason (e.g.
objects fell through the platform), anything else = a crash (the scheduler records stderr). The result JSON
holds timings and counts.

``--serve FD`` renders scene after scene in the same process (what :mod:`datagen.runs.processes` starts: the
interpreter, Blender's and the renderer's imports, the library and the label meshes are paid for once, not per
scene (docs/performance.md, "Serving workers"); each asset's Blender mesh is imported once and appended by
later scenes from the worker's temporary folder, :mod:`datagen.blender.mesh_store`). ``FD`` is a Unix stream
socket: each job arrives as one JSON line (``spec, out, result, log, threads``) with the scene's lock descriptor
attached (SCM_RIGHTS), and is answered with one line ``{"rc": exit code of the first form}`` once its result
JSON is written; the lock is closed just before the answer. During a job the process's stdout and stderr
(Blender's C output included) go to the job's ``log``. End of input ends the worker. Every scene starts from
Blender's factory settings (:func:`datagen.blender.build.reset_scene`), so a scene is the same whichever worker
renders it, and after how many others.

``--threads``: render threads (the scheduler shares the cores among its workers; scheduling, not content, so
it overrides the spec's ``render.threads`` without changing the scene).

A worker never outlives its scheduler. With ``--parent-pid PID`` (what :mod:`datagen.runs.processes` passes) it
first arranges to be killed the moment that process dies, however it dies, SIGKILL included
(:func:`assets.procutil.die_with_parent`: the kernel's parent-death signal on Linux, a polling thread
elsewhere). The scheduler starts each worker in a session of its own, so the worker leads a process group;
a worker that leads one also forks a small reaper that SIGKILLs the whole group once the worker is gone,
so processes Blender may have started cannot linger either. With ``--scratch DIR`` (the worker's own ``TMPDIR``,
which the scheduler made for it) the reaper also removes that folder: a worker that dies with its scheduler
leaves nothing in the machine's temporary folder either.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import socket
import sys
import tempfile
import time
import traceback
from dataclasses import replace
from pathlib import Path

from datagen.timing import Timing

EXIT_FAILED = 3
REAPER_POLL_S = 0.2


class _Loaded:
    """What a serving worker keeps between scenes: its library, the label meshes (one library per worker: the
    scheduler starts another worker for another library) and, with ``store_dir``, the Blender meshes of its
    scenes (:mod:`datagen.blender.mesh_store`, in that folder)."""

    def __init__(self, store_dir: Path | None = None) -> None:
        self._lib = None  # (root, Library, SceneMeshes)
        self.scenes = 0  # scenes begun by this process
        self.store_dir = store_dir
        self._store = None

    def store(self):
        """The Blender mesh store (None without ``store_dir``)."""
        if self._store is None and self.store_dir is not None:
            from datagen.blender.mesh_store import MeshStore

            self._store = MeshStore(self.store_dir)
        return self._store

    def get(self, lib_root: Path):
        """(Library, SceneMeshes) of ``lib_root``, opened on first use."""
        from assets.library import Library
        from datagen.labels import SceneMeshes

        if self._lib is None or self._lib[0] != lib_root:
            lib = Library.open(lib_root)
            self._lib = (lib_root, lib, SceneMeshes(lib))
        return self._lib[1:]


def run(spec_path: Path, lib_root: Path, out_dir: Path, result_path: Path, threads: int | None = None,
        loaded: _Loaded | None = None, cpu_start: float = 0.0) -> int:
    """Render the scene of ``spec_path`` into the BOP folder ``out_dir``; write the result JSON; the exit code.

    ``loaded``: a serving worker's library and meshes (a new one: load them); ``cpu_start``: this process's
    CPU time when the scene began (its result's ``cpu_total`` counts from there; a worker's first scene counts
    from the start of the process, imports included).
    """
    from dataset.io import write_json
    from datagen.scene_spec import SceneSpec

    loaded = loaded or _Loaded()
    loaded.scenes += 1
    spec = SceneSpec.from_json(spec_path.read_text())
    if threads:  # scheduling, not content: the scheduler shares the cores among its workers
        spec = replace(spec, render=replace(spec.render, threads=int(threads)))
    result = {"scene_id": spec.scene_id, "status": "failed",
              "worker": {"pid": os.getpid(), "scene": loaded.scenes}}  # its how-many-th scene
    t_start = time.perf_counter()
    try:
        from datagen.blender.execute import run_scene
        from datagen.blender.physics import SceneFailed
        from dataset.bop import write_bop_scene

        lib, meshes = loaded.get(lib_root)
        with tempfile.TemporaryDirectory(prefix=f"scene{spec.scene_id:06d}_") as work:
            try:
                scene = run_scene(spec, lib, Path(work), loaded.store())
            except SceneFailed as exc:
                result["reason"] = str(exc)
                write_json(result_path, result)
                return EXIT_FAILED
        timing = Timing(scene["timing"])
        with timing.phase("labels"):
            views = _labelled_views(scene, meshes, spec)
        with timing.phase("write"):
            write_bop_scene(out_dir, views, depth_scale=spec.render.depth_scale, rgb_format=spec.render.rgb_format)
        timing.update(total=time.perf_counter() - t_start,
                      cpu_total=time.process_time() - cpu_start,  # CPU-s, Cycles' threads (and imports) included
                      max_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)  # the process's peak
        result.update(status="ok", timing=dict(timing), physics=scene["physics"], render_device=scene["render_device"],
                      skipped=scene["skipped"],
                      escaped=scene["escaped"], n_objects=len(scene["objects"]),
                      obj_ids=sorted({o["obj_id"] for o in scene["objects"] if o["labelled"]}),
                      objects=[{"index": o["index"], "obj_id": o["obj_id"], "asset_key": o["asset_key"],
                                "diameter": o["diameter"], "T_world_obj": o["T_world_obj"].tolist(),
                                **({} if o["labelled"] else {"labelled": False})}
                               for o in scene["objects"]],
                      instances_per_view=[len(v["instances"]) for v in views])
        write_json(result_path, result)
        return 0
    except Exception as exc:
        result["reason"] = f"{type(exc).__name__}: {exc}"
        result["traceback"] = traceback.format_exc()
        write_json(result_path, result)
        return 1


def _labelled_views(scene: dict, meshes, spec) -> list[dict]:
    """The rendered views of ``scene`` (:func:`datagen.blender.execute.run_scene`) with their labels, and with the
    depth the spec's sensor measures when it has one."""
    from datagen.labels import view_labels

    views = [view_labels(v, scene["objects"], meshes, spec.render.depth_scale) for v in scene["views"]]
    if spec.depth_sensor is not None:
        views = [_with_sensor_depth(v, spec) for v in views]
    return views


def _with_sensor_depth(view: dict, spec) -> dict:
    """The labelled ``view`` with its depth as the spec's sensor measures it (labels stay those of the exact depth)."""
    from datagen.sensor_depth import glossy_drop_map, sensor_depth, view_rng

    sensor = spec.depth_sensor
    glossy = glossy_drop_map(view["inst"], view["instances"], spec.objects, sensor)
    rng = view_rng(spec.run_seed, spec.scene_id, view["view_id"])
    return dict(view, depth=sensor_depth(view["depth"], view["rgb"], float(view["K"][0, 0]), sensor, rng, glossy))


def serve(sock_fd: int, lib_root: Path, before_scene=None) -> int:
    """Render the jobs arriving on socket ``sock_fd`` one after another (module docstring) until it closes.

    ``before_scene(spec_path)``: called as each job starts (the test suite's faulty workers).
    """
    import shutil

    sock = socket.socket(fileno=sock_fd)
    store_dir = Path(tempfile.mkdtemp(prefix="fpsynth_meshes_"))  # in the worker's scratch folder, when it has one
    loaded, buffer, cpu_start = _Loaded(store_dir), b"", 0.0
    try:
        while True:
            job, fds, buffer = _receive(sock, buffer)
            if job is None:
                return 0
            try:
                with _output_to(Path(job["log"])):
                    if before_scene is not None:
                        before_scene(Path(job["spec"]))
                    rc = run(Path(job["spec"]), lib_root, Path(job["out"]), Path(job["result"]), job.get("threads"),
                             loaded, cpu_start)
            finally:
                for fd in fds:  # the scene's lock: free before the scheduler hears that the scene is done
                    os.close(fd)
            cpu_start = time.process_time()
            sock.sendall(json.dumps({"rc": rc}).encode() + b"\n")
    finally:
        shutil.rmtree(store_dir, ignore_errors=True)


def _receive(sock: socket.socket, buffer: bytes) -> tuple[dict | None, list[int], bytes]:
    """The next job line on ``sock`` with the descriptors sent along with it; (None, [], b"") at its end."""
    fds: list[int] = []
    while b"\n" not in buffer:
        data, got, _, _ = socket.recv_fds(sock, 65536, 4)
        fds.extend(got)
        if not data:
            for fd in fds:
                os.close(fd)
            return None, [], b""
        buffer += data
    line, buffer = buffer.split(b"\n", 1)
    return json.loads(line), fds, buffer


class _output_to:
    """Send this process's stdout and stderr (file descriptors 1 and 2, C code's output too) to the end of
    ``path``."""

    def __init__(self, path: Path):
        self.path = path

    def __enter__(self):
        _flush_all()
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o666)  # the scheduler made it empty
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        return self

    def __exit__(self, *exc):
        _flush_all()
        return False


def _flush_all() -> None:
    """Python's and C's buffered output written out (C's ``fflush(NULL)``), so none lands in the next log."""
    import ctypes

    sys.stdout.flush()
    sys.stderr.flush()
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


def stay_with_parent(parent_pid: int, scratch: Path | None = None) -> None:
    """Die with the scheduler ``parent_pid``; as a process-group leader, take the whole group along and remove
    ``scratch`` once gone (module docstring)."""
    from assets.procutil import die_with_parent

    die_with_parent(parent_pid)
    if os.getpgid(0) == os.getpid():
        _fork_group_reaper(scratch)


def _fork_group_reaper(scratch: Path | None = None) -> None:
    """Fork a child that waits for this process to end (its parent changes), removes ``scratch``, then SIGKILLs
    the process group.

    Called before anything heavy is imported, so the fork is cheap and the process has a single thread. The
    reaper is in the group too and goes with it. It closes every descriptor it inherited but its output, so
    that it holds nothing of the worker's: not the job socket of a serving worker, which may carry a scene's
    lock on its way (sent, not yet received), nor any lock a worker was started with. A scene's lock is then
    free once its worker is gone.
    """
    worker = os.getpid()
    if os.fork() != 0:
        return
    try:
        os.closerange(3, os.sysconf("SC_OPEN_MAX"))
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        while os.getppid() == worker:
            time.sleep(REAPER_POLL_S)
        if scratch is not None:
            import shutil

            shutil.rmtree(scratch, ignore_errors=True)
        os.killpg(os.getpgid(0), signal.SIGKILL)
    finally:
        os._exit(0)


def main(argv: list[str] | None = None, before_scene=None) -> int:
    """The command line (module docstring); ``before_scene``: see :func:`serve`."""
    # before numpy loads: a worker's matrices are small, and OpenBLAS's idle threads spin after each product,
    # CPU time taken from the other workers' Cycles (Cycles and Embree run their own threads)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--serve", type=int, default=None, metavar="FD", help="render the jobs arriving on socket FD")
    p.add_argument("--spec", type=Path)
    p.add_argument("--library", type=Path, required=True)
    p.add_argument("--out", type=Path)
    p.add_argument("--result", type=Path)
    p.add_argument("--dataset", type=Path, default=None, help="the dataset served (informational: process lists)")
    p.add_argument("--threads", type=int, default=None, help="render threads (default: the spec's render.threads)")
    p.add_argument("--parent-pid", type=int, default=None,
                   help="the scheduler's pid: die as soon as it does (and take this process group along)")
    p.add_argument("--scratch", type=Path, default=None,
                   help="this worker's own temporary folder: removed once the worker is gone (with --parent-pid)")
    a = p.parse_args(argv)
    if a.serve is None and not (a.spec and a.out and a.result):
        p.error("give --spec, --out and --result (one scene), or --serve FD")
    if a.parent_pid is not None:
        stay_with_parent(a.parent_pid, a.scratch)
    if a.serve is not None:
        return serve(a.serve, a.library, before_scene)
    if before_scene is not None:
        before_scene(a.spec)
    return run(a.spec, a.library, a.out, a.result, a.threads)


if __name__ == "__main__":
    sys.exit(main())
