"""Scene generation on Ray: one task per shard chunk, running the same scene jobs as the local pool.

    generate_dataset(out, n, ..., ray="local")      # Ray on this machine (tests, benchmarks)
    generate_dataset(out, n, ..., ray="auto")       # the running cluster (``ray start`` on every node)
    generate_dataset(out, n, ..., ray="ray://head:10001")

How a run is split: shard ``n`` holds scenes ``[n*S, (n+1)*S)`` (``writer.scenes_per_shard``); one Ray task
renders the unfinished scenes of one shard, one after another, in a serving ``python -m datagen.worker``
process (:func:`datagen.runs.jobs.run_scene_job`, the local pool's code path: a fresh process after
:data:`~datagen.runs.processes.SCENES_PER_WORKER` scenes, a time-out or a crash), then writes that shard itself
from the scene folders (:func:`datagen.runs.shards.write_chunk_shard`) and returns the scenes' results and the
shard's index entry. The driver only writes models (once per obj_id), merges index entries into
``shards/index.json`` at the end and keeps the manifest, so no single process handles every image.

What does not depend on where a scene ran: its spec is sampled inside the task from (seed, scene id, config,
catalogue) (:class:`datagen.runs.jobs.SceneJobs`), and a shard's bytes depend only on its scenes.

Stopping: Ctrl-C or SIGTERM in the driver cancels every pending task with ``force=True``, which kills the
task's Ray worker; its scene worker dies with it (:mod:`datagen.worker` never outlives its parent), and so it
does when a node's Ray worker dies for any other reason. Exit statuses are those of ``pipelines/generate.py``.

Failures: a scene whose worker dies or fails is reported as failed exactly as locally (its chunk goes on and
its shard holds the other scenes); re-running the same command resumes. A task whose Ray worker itself dies
(node lost, out of memory) is retried up to ``MAX_RETRIES`` times and keeps the scenes its earlier attempt
finished. A node that dies abruptly (its raylet killed, the machine gone) can use those retries up at once:
until the cluster has declared it dead, Ray may place the retries on it again. So the driver submits a chunk
whose task failed for good again, ``RESUBMITS`` times, ``RESUBMIT_DELAY_S`` later; if it still fails, its
unfinished scenes are reported failed and the driver writes the shard. Each scene's result records the Ray
node that ran it (``ray_node``).

Requirements: this package installed on every node; ``out`` and the asset library either on a filesystem
every node sees at the same path (tasks read and write there only: no node needs another node's temporary
files) or behind URLs (``s3://bucket/prefix``: tasks fetch library folders into a node-local cache, render
into node-local scratch and send finished scenes and shards to the bucket; the driver writes the manifest
and the index; ``datagen.runs.storage``). Progress is reported per finished chunk. Everything a task needs
travels in its arguments (the :class:`~datagen.runs.jobs.SceneJobs`, render threads and worker program
included), not in environment variables.
"""
from __future__ import annotations

import os
import signal
import threading
import time
import warnings
from dataclasses import replace
from typing import Any

from datagen.runs.jobs import SceneJobs, scene_done
from datagen.runs.library_cache import LibraryCache
from datagen.runs.processes import WorkerSet
from datagen.runs.shards import ShardScheduler, write_chunk_shard
from datagen.runs.state import RunState
from datagen.runs.storage import RunStorage
from dataset.io import read_json, write_json
from dataset.layout import DatasetLayout

RAY_EXTRA = "pip install -e '.[distributed]'"
MAX_RETRIES = 3
"""Ray's own retries of a chunk task whose worker died."""
RESUBMITS = 2
"""Times the driver submits a chunk again after its task failed for good (module docstring: a lost node)."""
RESUBMIT_DELAY_S = 20.0
"""How long the driver waits before that: longer than Ray takes to declare a silent node dead."""


def import_ray():
    """The ``ray`` module, or an ImportError that names the extra to install."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError(f"distributed generation needs Ray: {RAY_EXTRA}") from exc
    return ray


def init_ray(address: str = "local", num_cpus: int | None = None) -> bool:
    """Start or join Ray unless this process already did; True when this call did (the caller shuts it down).

    ``address``: ``"local"`` starts a Ray instance on this machine with ``num_cpus`` CPUs (default: all) and
    no dashboard; ``"auto"`` or an address joins a cluster (``num_cpus`` is ignored).
    """
    ray = import_ray()
    if ray.is_initialized():
        return False
    # ray.init replaces the SIGTERM handler with one that calls sys.exit; put the caller's back (pipelines/cli.py
    # turns SIGTERM into KeyboardInterrupt), so that SIGTERM stops a Ray run like Ctrl-C, with exit status 143
    main_thread = threading.current_thread() is threading.main_thread()
    sigterm = signal.getsignal(signal.SIGTERM) if main_thread else None
    try:
        if address == "local":
            ray.init(num_cpus=num_cpus or os.cpu_count() or 1, include_dashboard=False, logging_level="warning")
        else:
            ray.init(address=address, logging_level="warning")
    finally:
        if sigterm is not None:
            signal.signal(signal.SIGTERM, sigterm)
    return True


# ------------------------------------------------------------------------------------------- the task
def render_chunk(jobs: SceneJobs, n: int, todo: list[int], done: list[int]) -> dict[str, Any]:
    """Body of one Ray task: render the ``todo`` scenes of shard ``n``, then write the shard.

    ``done``: the shard's scenes that had succeeded before (they are not rendered again). Returns
    ``{"n": n, "results": {scene_id: result}, "shard": (name, index entry)}``. For a dataset URL the task works in
    a node-local scratch folder and sends each finished scene and the shard there (``datagen.runs.storage``);
    for a library URL it uses this node's library cache (``datagen.runs.library_cache``).
    """
    jobs = replace(jobs, node=import_ray().get_runtime_context().get_node_id())
    if jobs.lib_url:
        jobs = replace(jobs, lib_root=LibraryCache(jobs.lib_url).root)
    if jobs.remote is None:
        return _render_chunk_in(jobs, RunStorage(jobs.out), n, todo, done)
    scratch = RunStorage.open(jobs.remote)
    try:
        for d in DatasetLayout(scratch.local).work_dirs():
            d.mkdir(parents=True, exist_ok=True)
        return _render_chunk_in(replace(jobs, out=scratch.local), scratch, n, todo, done)
    finally:
        scratch.close()


def _render_chunk_in(jobs: SceneJobs, store: RunStorage, n: int, todo: list[int], done: list[int]) -> dict[str, Any]:
    """:func:`render_chunk` with the run's files in ``store`` (``jobs.out`` is its local folder)."""
    results: dict[int, dict] = {}
    with WorkerSet() as running:  # cancelled (KeyboardInterrupt) or crashed: it leaves no Blender behind
        for sid in todo:
            if store.scene_done_remote(sid) if store.remote else scene_done(jobs.out, sid):
                results[sid] = read_json(DatasetLayout(jobs.out).result(sid))  # done by an earlier attempt
                continue
            results[sid] = jobs.run(sid, running)
    scenes = sorted(set(done) | {s for s, r in results.items() if r.get("status") == "ok"})
    store.pull_scenes(scenes)
    shard = write_chunk_shard(jobs.out, jobs.split, n, scenes)
    store.push_shard(shard[0])
    return {"n": n, "results": results, "shard": shard}


# ------------------------------------------------------------------------------------------- the driver
def run_on_ray(address: str, jobs: SceneJobs, todo: list[int], state: RunState, shards: ShardScheduler) -> None:
    """Run the ``todo`` scenes as chunk tasks on Ray, recording results in ``state`` and index entries in
    ``shards``, which is saved at the end."""
    ray = import_ray()
    started = init_ray(address)
    try:
        task = ray.remote(num_cpus=jobs.threads, max_retries=MAX_RETRIES, retry_exceptions=False)(render_chunk)
        chunks: dict[int, list[int]] = {}
        for sid in todo:
            chunks.setdefault(sid // jobs.scenes_per_shard, []).append(sid)
        _warn_if_few_chunks(len(chunks), len(todo), ray.cluster_resources().get("CPU", 0), jobs.threads)
        jobs_ref = ray.put(jobs)
        refs: dict[Any, int] = {}  # task -> its chunk
        pending: list[Any] = []

        def submit(n: int) -> None:
            ref = task.remote(jobs_ref, n, chunks[n], sorted(set(shards.members[n]) & state.ok))
            refs[ref] = n
            pending.append(ref)

        for n in sorted(chunks):
            submit(n)
        resubmits, due = dict.fromkeys(chunks, 0), []  # due: (monotonic time, chunk) to submit again
        sigterm = _SigtermLatch()
        try:
            while pending or due:
                for item in [d for d in due if d[0] <= time.monotonic()]:
                    due.remove(item)
                    submit(item[1])
                wait_s = max(0.1, min(due)[0] - time.monotonic()) if due else None
                ready, rest = ray.wait(pending, num_returns=1, timeout=wait_s) if pending else ([], [])
                if not pending:
                    time.sleep(wait_s)
                pending[:] = rest
                for ref in ready:
                    n = refs[ref]
                    try:
                        out = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        lost = not isinstance(exc, (ray.exceptions.RayTaskError, ray.exceptions.TaskCancelledError))
                        if lost and resubmits[n] < RESUBMITS:
                            resubmits[n] += 1  # e.g. its node was lost (module docstring)
                            due.append((time.monotonic() + RESUBMIT_DELAY_S, n))
                        else:
                            _chunk_failed(jobs, n, chunks[n], exc, state)
                        continue
                    for sid in sorted(out["results"]):
                        if jobs.remote:  # the driver's copy (at the URL already)
                            write_json(DatasetLayout(jobs.out).result(sid), out["results"][sid])
                        state.add(sid, out["results"][sid])
                    shards.record(*out["shard"])
                shards.flush(state.ok, state.finished)  # only writes shards whose task failed
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM: kill the tasks' Ray workers; their scene workers die with them
            for ref in pending:
                ray.cancel(ref, force=True)
            sigterm.replay()
            raise
        finally:
            sigterm.close()
            shards.save()
    finally:
        if started:
            ray.shutdown()


class _SigtermLatch:
    """Records SIGTERM while Ray waits, to raise the caller's own exception for it afterwards.

    Ray's wait loop turns whatever a Python signal handler raises into a plain ``KeyboardInterrupt``, so the
    ``Terminated`` of ``pipelines/cli.py`` would arrive as Ctrl-C (exit status 130 instead of 143). The latch
    wraps the handler in place (when it is a Python function) and :meth:`replay` calls it again outside Ray.
    """

    def __init__(self) -> None:
        self.seen = False
        main_thread = threading.current_thread() is threading.main_thread()
        self._previous = signal.getsignal(signal.SIGTERM) if main_thread else None
        if callable(self._previous):
            signal.signal(signal.SIGTERM, self._on_sigterm)

    def _on_sigterm(self, signum, frame) -> None:
        self.seen = True
        self._previous(signum, frame)

    def replay(self) -> None:
        if self.seen and callable(self._previous):
            self.close()
            self._previous(signal.SIGTERM, None)

    def close(self) -> None:
        if callable(self._previous) and signal.getsignal(signal.SIGTERM) == self._on_sigterm:
            signal.signal(signal.SIGTERM, self._previous)


def _chunk_failed(jobs: SceneJobs, n: int, sids: list[int], exc: Exception, state: RunState) -> None:
    """A chunk task failed for good: keep the scenes it finished, report the others failed."""
    first_line = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    store = RunStorage(jobs.out, jobs.remote)
    for sid in sids:
        path = DatasetLayout(jobs.out).result(sid)
        if store.scene_done_remote(sid) if store.remote else scene_done(jobs.out, sid):
            state.add(sid, read_json(path))
            continue
        result = {"scene_id": sid, "status": "failed",
                  "reason": f"Ray task of shard {n} failed ({MAX_RETRIES} retries): {type(exc).__name__}: {first_line}"}
        write_json(path, result)
        state.add(sid, result)


def _warn_if_few_chunks(n_chunks: int, n_scenes: int, cpus: float, threads: int) -> None:
    slots = int(cpus // max(threads, 1))
    if 0 < n_chunks < min(slots, n_scenes):
        warnings.warn(f"only {n_chunks} shard chunk(s) for {slots} Ray task slots: one task renders one shard's "
                      f"scenes in turn, so lower writer.scenes_per_shard to use the whole cluster", stacklevel=3)
