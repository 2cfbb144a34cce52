"""One scene, start to finish, in its own process: Blender, labels, BOP folder.

    python -m datagen.worker --spec SPEC.json --library LIB --out DATASET/scenes/000017 --result RESULT.json
                             [--threads N] [--parent-pid PID]

Exit code 0 = written, 3 = the scene failed for a recorded reason (e.g. objects fell through the platform),
anything else = a crash (the scheduler records stderr). The result JSON holds timings and counts.

``--threads``: render threads (the scheduler shares the cores among its workers; scheduling, not content, so
it overrides the spec's ``render.threads`` without changing the scene).

A worker never outlives its scheduler. With ``--parent-pid PID`` (what :mod:`datagen.runs.processes` passes) it
first arranges to be killed the moment that process dies, however it dies, SIGKILL included
(:func:`assets.procutil.die_with_parent`: the kernel's parent-death signal on Linux, a polling thread
elsewhere). The scheduler starts each worker in a session of its own, so the worker leads a process group;
a worker that leads one also forks a small reaper that SIGKILLs the whole group once the worker is gone,
so processes Blender may have started cannot linger either.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import time
import traceback
from dataclasses import replace
from pathlib import Path

EXIT_FAILED = 3
REAPER_POLL_S = 0.2


def run(spec_path: Path, lib_root: Path, out_dir: Path, result_path: Path, threads: int | None = None) -> int:
    """Render the scene of ``spec_path`` into the BOP folder ``out_dir``; write the result JSON; the exit code."""
    from dataset.io import write_json
    from datagen.scene_spec import SceneSpec

    spec = SceneSpec.from_json(spec_path.read_text())
    if threads:  # scheduling, not content: the scheduler shares the cores among its workers
        spec = replace(spec, render=replace(spec.render, threads=int(threads)))
    result = {"scene_id": spec.scene_id, "status": "failed"}
    t_start = time.perf_counter()
    try:
        from assets.library import Library
        from datagen.blender.execute import run_scene
        from datagen.blender.physics import SceneFailed
        from datagen.labels import SceneMeshes, view_labels
        from dataset.bop import write_bop_scene

        lib = Library.open(lib_root)
        with tempfile.TemporaryDirectory(prefix=f"scene{spec.scene_id:06d}_") as work:
            try:
                scene = run_scene(spec, lib, Path(work))
            except SceneFailed as exc:
                result["reason"] = str(exc)
                write_json(result_path, result)
                return EXIT_FAILED
        t0 = time.perf_counter()
        meshes = SceneMeshes(lib)
        views = [view_labels(v, scene["objects"], meshes, spec.render.depth_scale) for v in scene["views"]]
        t_labels = time.perf_counter() - t0
        t0 = time.perf_counter()
        write_bop_scene(out_dir, views, depth_scale=spec.render.depth_scale, rgb_format=spec.render.rgb_format)
        t_write = time.perf_counter() - t0
        timing = dict(scene["timing"], labels=t_labels, write=t_write, total=time.perf_counter() - t_start,
                      cpu_total=time.process_time())  # this process's CPU-s, imports and Cycles' threads included
        result.update(status="ok", timing=timing, physics=scene["physics"], render_device=scene["render_device"],
                      skipped=scene["skipped"],
                      escaped=scene["escaped"], n_objects=len(scene["objects"]),
                      obj_ids=sorted({o["obj_id"] for o in scene["objects"]}),
                      objects=[{"index": o["index"], "obj_id": o["obj_id"], "asset_key": o["asset_key"],
                                "diameter": o["diameter"], "T_world_obj": o["T_world_obj"].tolist()}
                               for o in scene["objects"]],
                      instances_per_view=[len(v["instances"]) for v in views])
        write_json(result_path, result)
        return 0
    except Exception as exc:
        result["reason"] = f"{type(exc).__name__}: {exc}"
        result["traceback"] = traceback.format_exc()
        write_json(result_path, result)
        return 1


def stay_with_parent(parent_pid: int) -> None:
    """Die with the scheduler ``parent_pid``; as a process-group leader, take the whole group along (docstring)."""
    from assets.procutil import die_with_parent

    die_with_parent(parent_pid)
    if os.getpgid(0) == os.getpid():
        _fork_group_reaper()


def _fork_group_reaper() -> None:
    """Fork a child that waits for this process to end (its parent changes), then SIGKILLs the process group.

    Called before anything heavy is imported, so the fork is cheap and the process has a single thread. The
    reaper is in the group too and goes with it; it also holds what the worker inherited (the scene lock of
    :mod:`datagen.runs.processes`), so that is released only when the last process of the group is gone.
    """
    worker = os.getpid()
    if os.fork() != 0:
        return
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        while os.getppid() == worker:
            time.sleep(REAPER_POLL_S)
        os.killpg(os.getpgid(0), signal.SIGKILL)
    finally:
        os._exit(0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--spec", type=Path, required=True)
    p.add_argument("--library", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--result", type=Path, required=True)
    p.add_argument("--threads", type=int, default=None, help="render threads (default: the spec's render.threads)")
    p.add_argument("--parent-pid", type=int, default=None,
                   help="the scheduler's pid: die as soon as it does (and take this process group along)")
    a = p.parse_args(argv)
    if a.parent_pid is not None:
        stay_with_parent(a.parent_pid)
    return run(a.spec, a.library, a.out, a.result, a.threads)


if __name__ == "__main__":
    sys.exit(main())
