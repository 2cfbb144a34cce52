"""Failures on purpose, for the generation tests; nothing here is imported by the library.

* A scene worker that dies by SIGKILL (or hangs) on chosen scenes and is ``datagen.worker`` for the others::

      generate_dataset(..., worker=kill_scenes_worker(1, 2))     # or hang_scenes_worker(1)
      python -m tests.datagen.faults worker --kill-scenes 1,2 -- --spec ... (what that worker program runs)

* ``pipelines/generate.py`` with that worker (for the command-line tests)::

      python -m tests.datagen.faults generate --kill-scenes 2 -- --scenes 3 --dataset DIR ...   # or --hang-scenes 1

* :func:`dying_once`: a Ray chunk task (``datagen.runs.distributed.render_chunk``) whose Ray worker kills
  itself the first time it runs each chunk (a marker file per chunk in ``marker_dir``), so Ray retries it.
  Ray's workers need not find the ``tests`` package: register this module with
  ``ray.cloudpickle.register_pickle_by_value`` first.
"""
from __future__ import annotations

import functools
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def kill_scenes_worker(*scene_ids: int) -> tuple[str, ...]:
    """The ``worker`` program of ``generate_dataset`` that SIGKILLs itself for ``scene_ids``."""
    return ("-m", "tests.datagen.faults", "worker", "--kill-scenes", ",".join(str(int(s)) for s in scene_ids), "--")


def hang_scenes_worker(*scene_ids: int) -> tuple[str, ...]:
    """The ``worker`` program of ``generate_dataset`` that hangs (sleeps an hour) on ``scene_ids``."""
    return ("-m", "tests.datagen.faults", "worker", "--hang-scenes", ",".join(str(int(s)) for s in scene_ids), "--")


def dying_once(marker_dir: str | Path):
    """A Ray chunk task body: ``render_chunk(jobs, n, todo, done)``, except that the first attempt of chunk ``n``
    kills its own process (a marker ``chunk_{n:06d}`` in ``marker_dir`` remembers it)."""
    marker_dir = str(marker_dir)

    def render_chunk_dying_once(jobs: Any, n: int, todo: list[int], done: list[int]) -> dict[str, Any]:
        from datagen.runs.distributed import render_chunk

        marker = Path(marker_dir) / f"chunk_{n:06d}"
        if not marker.exists():
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text("killed once\n")
            os.kill(os.getpid(), signal.SIGKILL)
        return render_chunk(jobs, n, todo, done)

    return render_chunk_dying_once


def _worker(kill: set[int], argv: list[str], hang: bool = False) -> int:
    from datagen.worker import main

    def before_scene(spec: Path) -> None:
        if int(json.loads(spec.read_text())["scene_id"]) in kill:
            # what a killed Blender leaves behind: its own temporary folder, with a render in it
            (Path(tempfile.mkdtemp(prefix="blender_")) / "view_000000.exr").write_bytes(b"\0" * 1024)
            if hang:
                time.sleep(3600)
            os.kill(os.getpid(), signal.SIGKILL)

    return main(argv, before_scene=before_scene)


def _generate(scenes: set[int], argv: list[str], hang: bool = False) -> int:
    import pipelines.generate as command

    # the command as it is, its run given the failing worker program (test code patching a test process)
    worker = (hang_scenes_worker if hang else kill_scenes_worker)(*sorted(scenes))
    command.generate_dataset = functools.partial(command.generate_dataset, worker=worker)
    return command.main(argv)


def main(argv: list[str] | None = None) -> int:
    """``worker|generate --kill-scenes|--hang-scenes IDS -- ARGS...`` (module docstring)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if (len(argv) < 4 or argv[0] not in ("worker", "generate") or argv[3] != "--"
            or argv[1] not in ("--kill-scenes", "--hang-scenes")):
        raise SystemExit("usage: python -m tests.datagen.faults worker|generate --kill-scenes|--hang-scenes 1,2 -- "
                         f"ARGS; got {argv}")
    scenes = {int(s) for s in argv[2].split(",") if s.strip()}
    hang = argv[1] == "--hang-scenes"
    if argv[0] == "generate":
        return _generate(scenes, argv[4:], hang)
    return _worker(scenes, argv[4:], hang)


if __name__ == "__main__":
    sys.exit(main())
