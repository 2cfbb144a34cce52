"""Dataset tools on generated data: merge keeps every sample once with consistent ids, split by object, reindex.

Inputs: the shared 3-scene ``dataset`` (seed 5) and one more scene with seed 6, whose object sizes differ, so
its obj_ids are new (asset, size) pairs; merging [dataset, seed 6, dataset] then checks that the third input
reuses the first input's obj_ids.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from dataset.tools import asset_splits, merge_datasets, reindex, split_by_object, split_rank
from dataset.shards import iter_shard_metas
from dataset.models import model_file_name
from dataset.ply import read_ply_model
from dataset.shards import parse_key, read_shard, sample_key

from tests.conftest import TINY

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def other(tiny_library, tmp_path_factory) -> Path:
    from datagen.generate import generate_dataset

    out = tmp_path_factory.mktemp("other") / "d"
    s = generate_dataset(out, 1, assets=tiny_library, preset="fast", overrides=TINY, workers=1, seed=6, split=None,
                         progress=False)
    assert s.done_now == 1, s.lines()
    return out


@pytest.fixture(scope="module")
def merged(dataset, other, tmp_path_factory):
    out = tmp_path_factory.mktemp("merged") / "m"
    summary = merge_datasets(out, [dataset, other, dataset], link=True)
    return out, summary


def _samples(root: Path) -> dict[str, dict]:
    index = json.loads((root / "shards" / "index.json").read_text())
    out = {}
    for name in sorted(index["shards"]):
        for s in read_shard(root / "shards" / name):
            assert s["__key__"] not in out, f"{s['__key__']} appears twice"
            out[s["__key__"]] = s
    return out


def test_merge_keeps_every_sample_exactly_once(merged, dataset, other):
    out, summary = merged
    inputs = [dataset, other, dataset]
    got = _samples(out)
    expected = set()
    for k, (root, smap, omap) in enumerate(zip(inputs, summary.scene_maps, summary.obj_id_maps)):
        for key, src in _samples(root).items():
            sid, vid = parse_key(key)
            new_key = sample_key(smap[sid], vid)
            assert new_key not in expected
            expected.add(new_key)
            dst = got[new_key]
            for f in ("rgb.jpg", "depth.png", "inst.png"):
                assert dst[f] == src[f], (key, f)
            m_src, m_dst = json.loads(src["meta.json"]), json.loads(dst["meta.json"])
            assert m_dst["scene_id"] == smap[sid]
            assert [i["obj_id"] for i in m_dst["instances"]] == [omap[i["obj_id"]] for i in m_src["instances"]]
            for a, b in zip(m_src["instances"], m_dst["instances"]):
                assert {**a, "obj_id": 0} == {**b, "obj_id": 0}
    assert set(got) == expected and len(got) == 2 * (3 + 1 + 3)
    assert sorted({parse_key(k)[0] for k in got}) == list(range(7))
    index = json.loads((out / "shards" / "index.json").read_text())
    assert sum(e["count"] for e in index["shards"].values()) == len(got)


def test_merge_gives_one_obj_id_per_asset_and_size(merged, dataset, other):
    out, summary = merged
    first, second, third = summary.obj_id_maps
    assert third == first and all(k == v for k, v in first.items())  # the first input keeps its ids
    assert not set(second.values()) & set(first.values())  # other sizes: new obj_ids
    objects = json.loads((out / "objects.json").read_text())["objects"]
    pairs = [(r["asset_key"], r["diameter_m"]) for r in objects.values()]
    assert len(pairs) == len(set(pairs))
    info = json.loads((out / "models" / "models_info.json").read_text())
    for root, omap in ((dataset, first), (other, second)):
        for ply in (root / "models").glob("obj_*.ply"):
            old = int(ply.stem.split("_")[1])
            v_old, f_old, _, _ = read_ply_model(ply)
            v_new, f_new, _, _ = read_ply_model(out / "models" / model_file_name(omap[old]))
            assert (v_old == v_new).all() and (f_old == f_new).all()
            assert info[str(omap[old])]["asset_key"] == objects[str(omap[old])]["asset_key"]


def test_merge_remaps_bop_labels_and_usd(merged, other):
    out, summary = merged
    smap, omap = summary.scene_maps[1], summary.obj_id_maps[1]
    src, dst = other / "scenes" / "000000", out / "scenes" / f"{smap[0]:06d}"
    gt_src = json.loads((src / "scene_gt.json").read_text())
    gt_dst = json.loads((dst / "scene_gt.json").read_text())
    for v in gt_src:
        assert [omap[e["obj_id"]] for e in gt_src[v]] == [e["obj_id"] for e in gt_dst[v]]
        assert [e["cam_t_m2c"] for e in gt_src[v]] == [e["cam_t_m2c"] for e in gt_dst[v]]
    assert (src / "scene_camera.json").read_text() == (dst / "scene_camera.json").read_text()
    assert json.loads((src / "scene_gt.json").read_text()) == gt_src  # the input was not written through the link
    coco_src = json.loads((src / "scene_gt_coco.json").read_text())
    coco_dst = json.loads((dst / "scene_gt_coco.json").read_text())
    assert [omap[a["category_id"]] for a in coco_src["annotations"]] == [a["category_id"] for a in
                                                                         coco_dst["annotations"]]
    for a in coco_dst["annotations"]:
        assert a["category_id"] == gt_dst[str(a["image_id"])][a["inst"]]["obj_id"]
    assert {c["id"] for c in coco_dst["categories"]} == {a["category_id"] for a in coco_dst["annotations"]} | {
        e["obj_id"] for v in gt_dst.values() for e in v}
    from pxr import Usd

    def ids(path):
        stage = Usd.Stage.Open(str(path))
        return [p.GetAttribute("fpsynth:obj_id").Get() for p in stage.GetPrimAtPath("/World/Objects").GetChildren()]

    assert ids(dst / "scene.usda") == [omap[i] for i in ids(src / "scene.usda")]
    stage = Usd.Stage.Open(str(dst / "scene.usda"))
    assert stage.GetPrimAtPath("/World").GetCustomDataByKey("fpsynth:scene_id") == smap[0]
    for p in stage.GetPrimAtPath("/World/Objects").GetChildren():
        assert p.GetChildren(), f"{p.GetPath()}: its model reference does not resolve"


def test_merge_refuses_a_non_empty_output(dataset, tmp_path):
    (tmp_path / "x").write_text("")
    with pytest.raises(ValueError, match="not empty"):
        merge_datasets(tmp_path, [dataset])


def test_split_by_object_assigns_every_instance_once(merged):
    out, _ = merged
    work = out.parent / "split_work"
    shutil.copytree(out, work, dirs_exist_ok=True)
    splits = split_by_object(work, val_fraction=0.25, seed=3, shards=True)
    objects = json.loads((work / "objects.json").read_text())["objects"]
    assert len(splits["assets"]["val"]) == 2 and len(splits["assets"]["train"]) == 6  # 8 assets, 25 % val
    val_assets = set(splits["assets"]["val"])
    seen = {}
    for name in sorted((work / "shards").glob("*.tar")):
        for key, meta in iter_shard_metas(name):
            for i, ins in enumerate(meta["instances"]):
                want = "val" if objects[str(ins["obj_id"])]["original_key"] in val_assets else "train"
                seen[(key, i)] = want
    listed = [(key, i, s) for s in ("train", "val") for key, idx in splits["samples"][s].items() for i in idx]
    assert len(listed) == len(seen) == len({(k, i) for k, i, _ in listed})
    assert all(seen[(k, i)] == s for k, i, s in listed)
    for s in ("train", "val"):
        keys = [smp["__key__"] for p in sorted((work / "splits" / s).glob("*.tar")) for smp in read_shard(p)]
        assert keys == sorted(splits["samples"][s]) and len(keys) == len(set(keys))
        for p in sorted((work / "splits" / s).glob("*.tar")):
            for key, meta in iter_shard_metas(p):
                assert meta["split"] == s and meta["split_instances"] == splits["samples"][s][key]
        index = json.loads((work / "splits" / s / "index.json").read_text())
        assert sum(e["count"] for e in index["shards"].values()) == len(keys)


def test_library_split_and_fraction_edge_cases(dataset):
    objects = json.loads((dataset / "objects.json").read_text())
    lib = asset_splits(objects)
    assert set(lib.values()) == {"train"}  # the tiny library puts everything in train
    assert list(asset_splits(objects, 0.0).values()).count("val") == 0
    assert list(asset_splits(objects, 0.01).values()).count("val") == 1  # > 0 means at least one
    assert asset_splits(objects, 0.5, seed=1) == asset_splits(objects, 0.5, seed=1)
    with pytest.raises(ValueError, match="val_fraction"):
        asset_splits(objects, 1.0)


def test_the_split_rank_is_pinned():
    """Which object lands in which split is part of a dataset's identity: the rank is sha256("seed:key")'s first
    8 bytes over 2**64, for the asset library's split and for asset_splits alike."""
    assert split_rank("asset_00", 0) == 0.8798727304063654 and split_rank("asset_00", 1) == 0.5305528257741755
    keys = [f"asset_{i:02d}" for i in range(20)]
    objects = {"objects": {str(i): {"asset_key": k} for i, k in enumerate(keys)}}
    val = {seed: sorted(k for k, s in asset_splits(objects, 0.25, seed=seed).items() if s == "val") for seed in (0, 3)}
    assert val == {0: ["asset_05", "asset_08", "asset_10", "asset_11", "asset_19"],
                   3: ["asset_05", "asset_06", "asset_09", "asset_11", "asset_14"]}


def test_reindex_recomputes_the_index(dataset, tmp_path):
    work = tmp_path / "d"
    shutil.copytree(dataset, work)
    before = json.loads((work / "shards" / "index.json").read_text())
    (work / "shards" / "index.json").unlink()
    index = reindex(work)
    assert json.loads((work / "shards" / "index.json").read_text()) == before
    assert index.count == 6 and json.loads((work / "dataset.json").read_text())["counts"]["images"] == 6


def test_cli(dataset, tmp_path):
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    work = tmp_path / "d"
    shutil.copytree(dataset, work)
    (work / "shards" / "index.json").unlink()
    run = subprocess.run([sys.executable, str(root / "pipelines" / "dataset_tools.py"), "reindex", "--dataset", str(work)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "6 samples" in run.stdout and (work / "shards" / "index.json").is_file()
