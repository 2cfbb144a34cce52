"""The output-folder layout: one name per file, and what the generator, the tools and training use."""
from __future__ import annotations

from pathlib import Path

from dataset.layout import DEFAULT_DATASET, DatasetLayout, model_file_name, scene_dir_name, shard_name, shard_prefix


def test_every_path_of_the_contract(tmp_path):
    d = DatasetLayout(tmp_path)
    rel = {k: getattr(d, k).relative_to(tmp_path).as_posix() for k in
           ("manifest", "objects", "failures", "splits_file", "merge_file", "models", "models_info", "scenes",
            "shards", "shard_index", "splits", "work", "results", "shard_index_parts", "camera")}
    assert rel == {"manifest": "dataset.json", "objects": "objects.json", "failures": "failures.json",
                   "splits_file": "splits.json", "merge_file": "merge.json", "models": "models",
                   "models_info": "models/models_info.json", "scenes": "scenes", "shards": "shards",
                   "shard_index": "shards/index.json", "splits": "splits", "work": ".work",
                   "results": ".work/results", "shard_index_parts": ".work/shard_index", "camera": "camera.json"}
    assert d.scene(17) == tmp_path / "scenes" / "000017" and d.model(3) == tmp_path / "models" / "obj_000003.ply"
    assert d.shard("all-000001.tar") == tmp_path / "shards" / "all-000001.tar"
    assert d.split_shards("val") == tmp_path / "splits" / "val"
    assert [p.name for p in d.work_dirs()] == ["specs", "results", "logs", "shard_index", "locks"]
    assert d.spec(2).relative_to(tmp_path).as_posix() == ".work/specs/000002.json"
    assert d.result(2).name == "000002.json" and d.log(2).name == "000002.log" and d.lock(2).name == "000002.lock"
    assert d.shard_index_part("train-000000.tar").name == "train-000000.tar.json"


def test_names_and_scene_ids(tmp_path):
    assert scene_dir_name(5) == "000005" and model_file_name(12) == "obj_000012.ply"
    assert shard_name("train", 3) == "train-000003.tar" and shard_prefix("train-000003.tar") == "train"
    assert DEFAULT_DATASET == Path("out/dataset")
    d = DatasetLayout(tmp_path)
    assert d.scene_ids() == []
    for name in ("000002", "000000", "notes", ".000001.tmp"):
        (tmp_path / "scenes" / name).mkdir(parents=True)
    assert d.scene_ids() == [0, 2]
