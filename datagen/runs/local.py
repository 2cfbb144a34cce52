"""The local scheduler: scenes in a pool of threads, each sending its scenes to its own serving worker process.

Ctrl-C, or SIGTERM turned into ``KeyboardInterrupt`` by ``pipelines/cli.py``, kills every running worker (and
its process group) before the exception goes on: finished scenes are kept, the rest is done on resume.
"""
from __future__ import annotations

from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

from datagen.runs.jobs import SceneJobs
from datagen.runs.processes import WorkerSet
from datagen.runs.shards import ShardScheduler
from datagen.runs.state import RunState


def run_local(jobs: SceneJobs, todo: list[int], workers: int, state: RunState, shards: ShardScheduler) -> None:
    """Run the ``todo`` scenes on ``workers`` threads, recording results in ``state`` and writing every shard
    of ``shards`` as soon as its scenes are finished."""
    running = WorkerSet()
    pool = ThreadPoolExecutor(max_workers=workers)
    futures = {}
    try:
        for sid in todo:
            futures[pool.submit(jobs.run, sid, running)] = sid
        pending = set(futures)
        while pending:
            finished_now, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished_now:
                state.add(futures[fut], fut.result())
            shards.flush(state.ok, state.finished)
    except BaseException:
        running.stop_all()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        running.close()
