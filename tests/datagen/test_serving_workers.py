"""Scene workers serve scene after scene (``datagen.worker --serve``, :mod:`datagen.runs.processes`): a scene is
the same whoever renders it and after how many others, a worker is replaced after its share of scenes, after a
time-out and after a crash, and none is left behind."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

from datagen.generate import generate_dataset
from datagen.runs import jobs, processes
from dataset.bop import read_bop_scene
from tests.conftest import TINY
from tests.datagen import faults

pytestmark = pytest.mark.blender

LABEL_FILES = ("scene_gt.json", "scene_camera.json", "scene_gt_info.json")


def _results(out: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((out / ".work" / "results").glob("*.json"))]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/cmdline").read_bytes() != b"" if Path("/proc").exists() else True


def test_a_worker_serves_its_share_of_scenes_and_each_scene_is_the_one_a_fresh_worker_renders(
        dataset, tiny_library, tmp_path, monkeypatch):
    """One worker thread, two scenes per worker: scenes 0 and 1 in one process, scene 2 in a fresh one; the
    labels are byte for byte those of the ``dataset`` run (two workers: scene 1 was a fresh worker's first)."""
    monkeypatch.setattr(processes, "SCENES_PER_WORKER", 2)
    out = tmp_path / "d"
    s = generate_dataset(out, 3, assets=tiny_library, preset="fast", overrides=TINY, workers=1, seed=5,
                         split=None, progress=False)
    assert s.done_now == 3 and not s.failed
    served = [(r["worker"]["pid"], r["worker"]["scene"]) for r in _results(out)]
    assert [n for _, n in served] == [1, 2, 1]
    assert served[0][0] == served[1][0] != served[2][0]
    assert not any(_alive(pid) for pid, _ in served)  # the run ended its workers
    for sid in range(3):
        for name in LABEL_FILES:
            assert (out / "scenes" / f"{sid:06d}" / name).read_bytes() == \
                (dataset / "scenes" / f"{sid:06d}" / name).read_bytes(), (sid, name)
    rgb_a = read_bop_scene(dataset / "scenes" / "000001")[0]["rgb"].astype(float)
    rgb_b = read_bop_scene(out / "scenes" / "000001")[0]["rgb"].astype(float)
    assert np.abs(rgb_a - rgb_b).mean() < 1.0
    # each scene's log holds its own Blender output, and only its own
    for sid in range(3):
        log = (out / ".work" / "logs" / f"{sid:06d}.log").read_text()
        assert f"scene{sid:06d}_" in log and all(f"scene{o:06d}_" not in log for o in range(3) if o != sid)


def test_a_scene_that_hangs_times_out_and_a_fresh_worker_renders_the_next(tiny_library, tmp_path, monkeypatch):
    """Scene 1's worker hangs. Every scene is given the configured time-out, and the hung one is then cut to
    20 s: a time-out short enough for the suite would also cut the other scenes on a busy machine."""
    machine_tmp = tmp_path / "machine_tmp"
    machine_tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(machine_tmp))
    monkeypatch.setenv("TMPDIR", str(machine_tmp))
    given = {}

    def run_worker(out, lib_root, spec_json, sid, timeout, *args):
        given[sid] = timeout
        return processes.run_worker(out, lib_root, spec_json, sid, 20.0 if sid == 1 else timeout, *args)

    monkeypatch.setattr(jobs, "run_worker", run_worker)
    out = tmp_path / "d"
    s = generate_dataset(out, 3, assets=tiny_library, preset="fast", overrides=TINY + ["writer.scene_timeout_s=900"],
                         workers=1, seed=5, split=None, progress=False, worker=faults.hang_scenes_worker(1))
    assert given == {0: 900.0, 1: 900.0, 2: 900.0}
    assert s.done_now == 2 and list(s.failed) == [1] and "timed out after 20 s" in s.failed[1]
    ok = {r["scene_id"]: r["worker"] for r in _results(out) if r["status"] == "ok"}
    assert ok[0]["pid"] != ok[2]["pid"] and ok[2]["scene"] == 1  # the hung worker was replaced
    assert list(machine_tmp.iterdir()) == []  # its scratch folder went with it
    assert not any(_alive(w["pid"]) for w in ok.values())
