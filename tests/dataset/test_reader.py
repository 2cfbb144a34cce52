"""The one BOP reader (``BopDataset``): our scene folders and a real BOP split, labels in metres, no global cache."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from PIL import Image

from dataset.layout import DatasetLayout
from dataset.models import models_info_entry, write_models_info
from dataset.ply import write_ply_model
from dataset.reader import BopDataset, DatasetError, split_object_ids

from tests.dataset.test_writers import H, SCALE, W, _view


@pytest.fixture
def root(tmp_path):
    """Our layout: scenes/000003 with two views, models/ with the obj_ids they use."""
    rng = np.random.default_rng(3)
    views = [_view(rng, 0), _view(rng, 1)]
    from dataset.bop import write_bop_scene

    layout = DatasetLayout(tmp_path / "ds")
    write_bop_scene(layout.scene(3), views, depth_scale=SCALE, rgb_format="png")
    v = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.03, 0.03) for z in (-0.01, 0.01)])
    f = np.array([[0, 1, 2], [1, 3, 2]])
    ids = sorted({ins["obj_id"] for view in views for ins in view["instances"]})
    for obj_id in ids:
        write_ply_model(layout.model(obj_id), v, f)
    write_models_info(layout.models, {i: models_info_entry(v) for i in ids})
    return layout.root, views


def test_view_labels_are_the_written_labels_in_metres(root):
    root, views = root
    ds = BopDataset(root)
    got = list(ds.view_labels())
    assert [(v.scene_id, v.view_id) for v in got] == [(3, 0), (3, 1)]
    for labels, view in zip(got, views):
        assert (labels.width, labels.height) == (W, H)
        np.testing.assert_allclose(labels.K, view["K"])
        assert len(labels.instances) == len(view["instances"])
        for a, b in zip(labels.instances, view["instances"]):
            assert a.obj_id == b["obj_id"] and a.visib_fract == b["visib_fract"]
            assert (a.px_count_visib, a.px_count_all) == (b["px_count_visib"], b["px_count_all"])
            assert list(a.bbox_obj) == b["bbox_obj"] and list(a.bbox_visib) == b["bbox_visib"]
            np.testing.assert_allclose(a.T_cam_obj, b["T_cam_obj"], atol=1e-9)
    assert list(ds.view_labels(max_scenes=0)) == []
    assert ds.diameter(views[0]["instances"][0]["obj_id"]) == pytest.approx(np.sqrt(0.04**2 + 0.06**2 + 0.02**2))


def test_image_and_targets(root):
    root, views = root
    ds = BopDataset(root)
    img = ds.image(3, 1)
    np.testing.assert_array_equal(img["rgb"], views[1]["rgb"])
    assert np.abs(img["depth"] - views[1]["depth"]).max() <= SCALE / 2000 + 1e-6
    mask = ds.mask_visib(img["instances"][0], img["depth"].shape)
    np.testing.assert_array_equal(mask, views[1]["instances"][0]["mask_visib"])
    targets = ds.targets(min_visib_fract=0.0)
    assert len(targets) == sum(len(v["instances"]) for v in views)
    assert ds.model(views[0]["instances"][0]["obj_id"]).diameter == pytest.approx(ds.diameter(
        views[0]["instances"][0]["obj_id"]))


def test_hidden_instances_are_never_targets(root):
    """scene_gt.json lists hidden objects too (visib_fract 0): no detection can find them."""
    root, views = root
    path = root / "scenes" / "000003" / "scene_gt_info.json"
    info = json.loads(path.read_text())
    info["1"][2].update(px_count_visib=0, visib_fract=0.0, bbox_obj=[-1] * 4, bbox_visib=[-1] * 4)
    path.write_text(json.dumps(info))
    targets = BopDataset(root).targets(min_visib_fract=0.0)
    assert len(targets) == sum(len(v["instances"]) for v in views) - 1
    assert (3, 1, 2) not in {(t.scene_id, t.im_id, t.inst) for t in targets}


def test_a_new_reader_reads_the_files_again(root):
    """No path-keyed global cache: a file rewritten on disk is what the next reader sees."""
    root, views = root
    first = next(BopDataset(root).view_labels())
    gt_path = DatasetLayout(root).scene(3) / "scene_gt.json"
    gt = json.loads(gt_path.read_text())
    gt["0"][0]["cam_t_m2c"] = [1.0, 2.0, 3000.0]
    gt_path.write_text(json.dumps(gt))
    again = next(BopDataset(root).view_labels())
    assert again.instances[0].T_cam_obj[2, 3] == pytest.approx(3.0) != first.instances[0].T_cam_obj[2, 3]


def test_a_real_bop_split_without_gt_info_and_with_gray_images(root):
    """``test/`` as the scene folder, no scene_gt_info.json, grey images under ``gray/``."""
    root, views = root
    scene = root / "test" / "000003"
    shutil.copytree(DatasetLayout(root).scene(3), scene)
    shutil.rmtree(DatasetLayout(root).scenes)
    (scene / "scene_gt_info.json").unlink()
    (scene / "gray").mkdir()
    for p in sorted((scene / "rgb").iterdir()):
        Image.open(p).convert("L").save(scene / "gray" / (p.stem + ".png"))
    shutil.rmtree(scene / "rgb")
    ds = BopDataset(root)
    assert ds.name == "ds-test" and ds.scene_ids() == [3]
    labels = list(ds.view_labels())
    assert (labels[0].width, labels[0].height) == (W, H) and labels[0].instances[0].visib_fract is None
    assert ds.image(3, 0)["rgb"].shape == (H, W, 3)
    with pytest.raises(DatasetError, match="no scene folder"):
        shutil.rmtree(root / "test")
        BopDataset(root)


def test_inference_re_exports_the_dataset_reader():
    inference = pytest.importorskip("inference")
    import dataset.mesh
    import dataset.reader
    import dataset.results

    assert inference.BopDataset is dataset.reader.BopDataset and inference.Target is dataset.reader.Target
    assert inference.read_bop_csv is dataset.results.read_bop_csv
    assert inference.load_mesh is dataset.mesh.load_mesh
    # The mesh type has one import path, its home module.
    assert not hasattr(inference, "MeshModel") and not hasattr(dataset, "MeshModel")


def test_rotations_off_so3_are_read_as_their_nearest_rotation(root, recwarn):
    """Real BOP ground truth (LM-O: orthonormal to about 1e-2) is projected onto SO(3) as it is read, with one
    warning naming how many deviate and the largest deviation; orthonormal ground truth is read as written."""
    from geometry.se3 import orthonormalize

    root, views = root
    clean = [[ins.T_cam_obj for ins in v.instances] for v in BopDataset(root).view_labels()]
    assert BopDataset(root).projected_rotations is None and not recwarn.list
    path = root / "scenes" / "000003" / "scene_gt.json"
    gts = json.loads(path.read_text())
    gts["1"][0]["cam_R_m2c"] = (np.asarray(gts["1"][0]["cam_R_m2c"]) * 1.01).tolist()  # |R^T R - I| = 0.0201
    path.write_text(json.dumps(gts))
    ds = BopDataset(root)
    with pytest.warns(UserWarning, match=r"1 ground-truth rotation\(s\) .* = 2\.01e-02\)") as caught:
        got = [[ins.T_cam_obj for ins in v.instances] for v in ds.view_labels()]
    assert len(caught) == 1 and ds.projected_rotations["count"] == 1
    assert ds.projected_rotations["max_deviation"] == pytest.approx(0.0201)
    R = got[1][0][:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R, orthonormalize(clean[1][0][:3, :3] * 1.01), atol=1e-12)
    np.testing.assert_allclose(got[1][0], clean[1][0], atol=1e-9)  # a uniform scale projects back to R itself
    np.testing.assert_allclose(ds.image(3, 1)["instances"][0]["T_cam_obj"], got[1][0])


def test_split_object_ids_read_objects_json_and_name_the_option(tmp_path):
    with pytest.raises(DatasetError, match="data.instances.object_split needs our objects.json"):
        split_object_ids(tmp_path, "val", "data.instances.object_split")
    (tmp_path / "objects.json").write_text(json.dumps({"objects": {"1": {"split": "train"}, "2": {"split": "val"},
                                                                   "3": {"split": "val"}}}))
    assert split_object_ids(tmp_path, "val") == {2, 3}
    with pytest.raises(DatasetError, match=r"--split='test': .*no object has split 'test' .*\['train', 'val'\]"):
        split_object_ids(tmp_path, "test", "--split")
