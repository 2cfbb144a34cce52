"""Ray-distributed generation (``ray="local"``, 2 CPUs) against the process-pool run of the same seed.

One Ray run of the 3 tiny scenes of the shared ``dataset`` fixture (seed 5, 2 scenes per shard, so two chunk
tasks) is made with the worker of scene 1 killed, then resumed; the checks read it. The retry tests make no
new scenes: their tasks only write a shard from scene folders that exist.
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

from datagen.generate import generate_dataset
from datagen.runs.jobs import SceneJobs
from dataset.shards import read_shard

from tests.conftest import TINY
from tests.datagen import faults

pytestmark = pytest.mark.blender
SHARDS = ("all-000000.tar", "all-000001.tar")
LABEL_FILES = ("scene_gt.json", "scene_camera.json", "scene_gt_info.json")


@pytest.fixture(scope="module")
def ray_local():
    try:
        from datagen.runs.distributed import import_ray, init_ray
        ray = import_ray()
    except ImportError as exc:
        pytest.skip(str(exc))
    started = init_ray("local", num_cpus=2)
    yield ray
    if started:
        ray.shutdown()


@pytest.fixture(scope="module")
def ray_run(ray_local, tiny_library, tmp_path_factory):
    """The Ray run: first with scene 1's worker SIGKILLed, then resumed. Returns what each step left."""
    out = tmp_path_factory.mktemp("ray") / "d"
    first = generate_dataset(out, 3, assets=tiny_library, preset="fast", overrides=TINY, seed=5, split=None,
                             progress=False, ray="local", worker=faults.kill_scenes_worker(1))
    after_first = {"failures": json.loads((out / "failures.json").read_text()),
                   "index": json.loads((out / "shards" / "index.json").read_text())}
    second = generate_dataset(out, 3, assets=tiny_library, preset="fast", overrides=TINY, seed=5, split=None,
                              progress=False, ray="local")
    return out, first, second, after_first


def test_killed_scene_is_reported_and_its_shard_holds_the_rest(ray_run):
    out, first, _, after = ray_run
    assert first.done_now == 2 and list(first.failed) == [1] and "signal 9" in first.failed[1]
    assert after["failures"] == {"000001": first.failed[1]}
    shards = after["index"]["shards"]
    assert shards["all-000000.tar"]["keys"] == ["000000_000000", "000000_000001"]
    assert shards["all-000001.tar"]["keys"] == ["000002_000000", "000002_000001"]


def test_resume_completes_the_dataset(ray_run):
    out, _, second, _ = ray_run
    assert second.done_before == 2 and second.done_now == 1 and not second.failed
    assert json.loads((out / "failures.json").read_text()) == {}
    manifest = json.loads((out / "dataset.json").read_text())
    assert manifest["counts"]["scenes"] == 3 and manifest["counts"]["images"] == 6
    assert not list((out / ".work" / "shard_index").iterdir())  # every index part was merged


def test_ray_and_process_pool_give_identical_labels_and_shards(ray_run, dataset):
    out = ray_run[0]
    for sid in range(3):
        for name in LABEL_FILES:
            assert (out / "scenes" / f"{sid:06d}" / name).read_text() == \
                (dataset / "scenes" / f"{sid:06d}" / name).read_text(), (sid, name)
    for shard in SHARDS:
        ray_samples = list(read_shard(out / "shards" / shard))
        pool_samples = list(read_shard(dataset / "shards" / shard))
        assert [s["__key__"] for s in ray_samples] == [s["__key__"] for s in pool_samples]
        assert [s["meta.json"] for s in ray_samples] == [s["meta.json"] for s in pool_samples]
    assert json.loads((out / "shards" / "index.json").read_text()) == \
        json.loads((dataset / "shards" / "index.json").read_text())
    assert (out / "models" / "models_info.json").read_text() == (dataset / "models" / "models_info.json").read_text()


def _jobs(out: Path) -> SceneJobs:
    """Jobs for tasks that render nothing (every scene of their chunk is done)."""
    return SceneJobs(out=out, lib_root=out, config={}, seed=5, catalogue=(), variants={}, hdr_files=(), timeout=60.0,
                     threads=1, split="all", scenes_per_shard=2)


def test_a_crashed_task_is_retried(ray_local, dataset, tmp_path):
    """The task's own Ray worker dies on the first attempt; Ray runs it again and the shard is the same."""
    out = tmp_path / "d"
    shutil.copytree(dataset, out)
    (out / "shards" / "all-000001.tar").unlink()
    ray_local.cloudpickle.register_pickle_by_value(faults)  # Ray's workers need not find the tests package
    task = ray_local.remote(num_cpus=1, max_retries=1)(faults.dying_once(tmp_path / "markers"))
    result = ray_local.get(task.remote(_jobs(out), 1, [], [2]), timeout=400)  # generous: a busy machine
    assert (tmp_path / "markers" / "chunk_000001").exists()  # the first attempt did die
    name, entry = result["shard"]
    assert name == "all-000001.tar" and entry["keys"] == ["000002_000000", "000002_000001"]
    assert (out / "shards" / name).read_bytes() == (dataset / "shards" / name).read_bytes()


def test_a_task_that_keeps_crashing_reports_its_scenes(ray_local, dataset, tiny_library, tmp_path, monkeypatch):
    import datagen.runs.distributed as distributed

    out = tmp_path / "d"
    shutil.copytree(dataset, out)
    (out / ".work" / "results" / "000002.json").unlink()  # scene 2 is to do again
    monkeypatch.setattr(distributed, "MAX_RETRIES", 0)
    monkeypatch.setattr(distributed, "RESUBMITS", 0)
    ray_local.cloudpickle.register_pickle_by_value(faults)
    monkeypatch.setattr(distributed, "render_chunk", faults.dying_once(tmp_path / "markers"))
    summary = generate_dataset(out, 3, assets=tiny_library, preset="fast", overrides=TINY, seed=5, split=None,
                               progress=False, ray="local")
    assert summary.done_before == 2 and summary.done_now == 0 and list(summary.failed) == [2]
    assert "Ray task of shard 1 failed" in summary.failed[2]
    assert json.loads((out / "failures.json").read_text()) == {"000002": summary.failed[2]}
    index = json.loads((out / "shards" / "index.json").read_text())
    assert index["shards"]["all-000001.tar"]["count"] == 0  # written by the driver, without the failed scene


def test_missing_ray_names_the_extra(monkeypatch):
    from datagen.runs.distributed import import_ray

    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(ImportError, match=r"pip install -e '\.\[distributed\]'"):
        import_ray()
