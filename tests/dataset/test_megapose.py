"""MegaPose export: our shards -> MegaPose's layout and keys, read back the way happypose's
``load_scene_ds_obs`` reads them (imageio PNG decoding, ``infos.json`` depth scale, xyzw quaternions)."""
from __future__ import annotations

import io
import json
import tarfile

import numpy as np
import pytest

from dataset.io import write_json
from dataset.layout import DatasetLayout
from dataset.megapose import export_megapose, transform_from_json
from dataset.shards import ShardIndex, decode_sample, read_shard, view_to_sample, write_shard

from tests.dataset.test_writers import _view


def _imread(data: bytes) -> np.ndarray:
    try:
        import imageio.v2 as imageio
    except ImportError:  # happypose reads with imageio; PIL gives the same arrays for PNG
        from PIL import Image

        return np.asarray(Image.open(io.BytesIO(data)))
    return np.asarray(imageio.imread(io.BytesIO(data)))


@pytest.fixture
def dataset(tmp_path):
    """A dataset folder holding only what the export reads: two shards of synthetic views and their index."""
    rng = np.random.default_rng(3)
    layout = DatasetLayout(tmp_path / "d")
    index = ShardIndex()
    views = {}
    for n, scene in enumerate((4, 5)):
        vs = [_view(rng, 0), _view(rng, 1)]
        vs[1]["instances"][2]["mask_visib"][:] = False  # hidden: not in the segmentation, not in object_datas
        vs[1]["instances"][2].update(px_count_visib=0, visib_fract=0.0, bbox_visib=[-1, -1, -1, -1])
        vs[1]["inst"][vs[1]["inst"] == 3] = 0
        samples = [view_to_sample(scene, v) for v in vs]
        name = f"all-{n:06d}.tar"
        write_shard(layout.shard(name), samples)
        index.add(name, [s["__key__"] for s in samples])
        views.update({s["__key__"]: (s, v) for s, v in zip(samples, vs)})
    index.save(layout.shards)
    return layout.root, views


def test_export_reads_back_exactly(tmp_path, dataset):
    root, views = dataset
    out = tmp_path / "mp"
    summary = export_megapose(root, out)
    assert summary.written == ["shard-000000.tar", "shard-000001.tar"] and summary.samples == 4
    depth_scale = json.loads((out / "infos.json").read_text())["depth_scale"]
    assert depth_scale == 1000
    seen = 0
    for shard in sorted(out.glob("*.tar")):
        with tarfile.open(shard) as tar:
            assert all(m.name.split(".", 1)[1] in {"rgb.png", "segmentation.png", "depth.png", "object_datas.json",
                                                   "camera_data.json", "infos.json"} for m in tar)
        for s in read_shard(shard):
            ours, view = views[s["__key__"]]
            decoded = decode_sample(ours)
            np.testing.assert_array_equal(_imread(s["rgb.png"]), decoded["rgb"])
            seg = _imread(s["segmentation.png"]).astype(np.uint32)
            depth = _imread(s["depth.png"]).astype(np.float32) / depth_scale
            # millimetres, rounded from the source's 0.1 mm steps
            assert np.abs(depth - decoded["depth"]).max() <= 0.5e-3 + 1e-6
            np.testing.assert_array_equal(depth == 0, view["depth"] == 0)
            cam = json.loads(s["camera_data.json"])
            np.testing.assert_allclose(cam["K"], view["K"], atol=0)
            assert cam["resolution"] == [view["height"], view["width"]]
            T_world_cam = transform_from_json(cam["TWC"])
            np.testing.assert_allclose(T_world_cam, view["T_world_cam"], atol=1e-12)
            infos = json.loads(s["infos.json"])
            assert f"{infos['scene_id']:06d}_{infos['view_id']:06d}" == s["__key__"]
            objects = json.loads(s["object_datas.json"])
            visible = [i for i, ins in enumerate(view["instances"]) if ins["px_count_visib"] > 0]
            assert [o["unique_id"] for o in objects] == [i + 1 for i in visible]
            for o in objects:
                ins = view["instances"][o["unique_id"] - 1]
                assert o["label"] == f"obj_{ins['obj_id']:06d}" and o["visib_fract"] == ins["visib_fract"]
                TCO = np.linalg.inv(T_world_cam) @ transform_from_json(o["TWO"])
                np.testing.assert_allclose(TCO, ins["T_cam_obj"], atol=1e-12)
                np.testing.assert_array_equal(seg == o["unique_id"], ins["mask_visib"])
                x, y, w, h = ins["bbox_obj"]
                assert o["bbox_amodal"] == [x, y, x + w, y + h]
            seen += 1
    assert seen == 4


def test_an_interrupted_export_resumes(tmp_path, dataset):
    root, _ = dataset
    out = tmp_path / "mp"
    export_megapose(root, out)
    first = (out / "shard-000001.tar").read_bytes()
    (out / "shard-000001.tar").unlink()
    again = export_megapose(root, out)
    assert again.kept == ["shard-000000.tar"] and again.written == ["shard-000001.tar"]
    assert (out / "shard-000001.tar").read_bytes() == first
    other = tmp_path / "other"
    (other / "shards").mkdir(parents=True)
    write_json(other / "shards" / "index.json", ShardIndex.load(DatasetLayout(root).shards).to_json())
    with pytest.raises(Exception, match="holds an export of"):
        export_megapose(other, out)


def test_the_command_line(tmp_path, dataset, capsys):
    from pipelines import dataset_tools

    root, _ = dataset
    assert dataset_tools.main(["export-megapose", str(root), "--out", str(tmp_path / "mp")]) == 0
    assert "megapose shards: 2 written" in capsys.readouterr().out
    missing = ["export-megapose", "--dataset", str(tmp_path / "none"), "--out", str(tmp_path / "x")]
    assert dataset_tools.main(missing) == 2
    assert "no shards to export" in capsys.readouterr().err
