"""Targets and distractors (``generate.py --targets LIB --distractors LIB2 --preset bop``) and the target dataset's
camera (``--camera``, ``--match-test``), without Blender: catalogues, scene specs, camera settings."""
from __future__ import annotations

import json

import numpy as np
import pytest

from assets import Library
from datagen.camera_match import camera_overrides, camera_settings, match_split_overrides
from datagen.config import load_generate_config
from datagen.scene_sampling import sample_scene, world_half_extents
from datagen.targets import scene_library, target_catalogue
from dataset.bop import write_bop_scene
from dataset.models import read_models_info
from geometry.errors import ConfigError
from geometry.se3 import quat_wxyz_to_matrix

from tests.bop_set import OBJ_IDS, bop_meshes


def _lib(bop_targets, tiny_library, tmp_path, distractors=True):
    return scene_library(tmp_path / "scene_lib", Library.open(bop_targets),
                         Library.open(tiny_library) if distractors else None)


def test_targets_keep_their_obj_ids_and_true_sizes_and_distractors_never_take_one(bop_targets, bop_objects,
                                                                                   tiny_library, tmp_path):
    cfg = load_generate_config("bop")
    cat = target_catalogue(cfg, _lib(bop_targets, tiny_library, tmp_path), seed=0, split=None)
    info = read_models_info(bop_objects / "models")
    targets = [e for e in cat if e.role == "target"]
    distractors = [e for e in cat if e.role == "distractor"]
    assert sorted(e.obj_id for e in targets) == list(OBJ_IDS)
    for e in targets:
        assert e.diameter == pytest.approx(info[e.obj_id]["diameter"] / 1000.0, rel=1e-6) and e.labelled
    assert len(distractors) == 8 * int(cfg.objects.sizes_per_asset) and all(e.labelled for e in distractors)
    assert min(e.obj_id for e in distractors) == 1000
    assert len({e.obj_id for e in cat}) == len(cat)
    for sid in range(6):  # every scene: targets.count targets, objects.count distractors, never a target's obj_id
        spec = sample_scene(cfg, 0, sid, cat)
        ids = [o.obj_id for o in spec.objects]
        assert sum(i in OBJ_IDS for i in ids) == 20 and all(i in OBJ_IDS or i >= 1000 for i in ids)
        assert 15 <= sum(i >= 1000 for i in ids) <= 20
        assert all(o.metallic == 0.0 for o in spec.objects if o.obj_id in OBJ_IDS)  # targets keep their look
        by_id = {e.obj_id: e for e in targets}
        assert all(o.diameter == by_id[o.obj_id].diameter for o in spec.objects if o.obj_id in OBJ_IDS)
    unlabelled = load_generate_config("bop", ["targets.distractor_labels=false"])
    cat = target_catalogue(unlabelled, _lib(bop_targets, tiny_library, tmp_path), seed=0, split=None)
    spec = sample_scene(unlabelled, 0, 0, cat)
    assert [o.labelled for o in spec.objects] == [o.obj_id in OBJ_IDS for o in spec.objects]


def test_distractor_obj_ids_must_lie_above_every_target(bop_targets, tiny_library, tmp_path):
    cfg = load_generate_config("bop", ["targets.distractor_obj_ids_from=12"])
    with pytest.raises(ConfigError, match="would let distractors take target obj_ids .*up to 12") as err:
        target_catalogue(cfg, _lib(bop_targets, tiny_library, tmp_path), seed=0, split=None)
    assert "targets.distractor_obj_ids_from=1000" in err.value.hint


def test_targets_alone_and_upright(bop_targets, tmp_path):
    cfg = load_generate_config("bop", ["targets.upright=true", "targets.count=[4,4]"])
    cat = target_catalogue(cfg, _lib(bop_targets, None, tmp_path, distractors=False), seed=0, split=None)
    spec = sample_scene(cfg, 0, 3, cat)
    assert len(spec.objects) == 4 and {o.obj_id for o in spec.objects} <= set(OBJ_IDS)
    for o in spec.objects:  # z up: turned about the world z axis only
        np.testing.assert_allclose(quat_wxyz_to_matrix(o.quaternion)[:, 2], [0, 0, 1], atol=1e-12)


def test_a_target_off_its_box_centre_starts_inside_its_drop_box(bop_targets, tmp_path):
    """A BOP model's origin need not be its box centre: the drop box around the origin holds the turned model."""
    cfg = load_generate_config("bop")
    (ell,) = [e for e in target_catalogue(cfg, _lib(bop_targets, None, tmp_path, False), 0, None) if e.obj_id == 3]
    mesh = bop_meshes()[3]
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        half = world_half_extents(ell, tuple(q))
        turned = mesh.vertices @ quat_wxyz_to_matrix(q).T
        assert np.all(np.abs(turned) <= half + 1e-9)


def test_a_targets_library_must_hold_a_bop_dataset(tiny_library, tmp_path):
    with pytest.raises(ConfigError, match="has no BOP obj_id") as err:
        scene_library(tmp_path / "x", Library.open(tiny_library), None)
    assert "--source bop:DIR" in err.value.hint


def test_camera_json_gives_every_view_that_K_and_size(tmp_path):
    path = tmp_path / "camera.json"
    path.write_text(json.dumps({"cx": 80.3, "cy": 57.9, "depth_scale": 0.1, "fx": 143.2, "fy": 143.2,
                                "height": 120, "width": 160}))
    overrides, record = camera_overrides(path)
    cfg = load_generate_config("fast", overrides)
    assert record["width"] == 160 and record["rendered_f"] == pytest.approx(143.2)
    from datagen.scene_spec import CatalogueEntry

    cat = [CatalogueEntry(1, "k" * 16, "k" * 16, 0, 0.1, 0.08, "box", "train", (0.08, 0.05, 0.04))]
    for sid in range(3):
        for cam in sample_scene(cfg, 0, sid, cat).cameras:
            np.testing.assert_array_equal(cam.K, [[143.2, 0, 80.3], [0, 143.2, 57.9], [0, 0, 1]])
            assert (cam.width, cam.height) == (160, 120)
    # LM-O's camera: fx and fy 0.2 % apart; Blender's square pixels take their geometric mean
    path.write_text(json.dumps({"cx": 325.26, "cy": 242.05, "fx": 572.41, "fy": 573.57, "height": 480, "width": 640}))
    cfg = load_generate_config("fast", camera_overrides(path)[0])
    K = np.asarray(sample_scene(cfg, 0, 0, cat).cameras[0].K)
    assert K[0, 0] == K[1, 1] == pytest.approx(np.sqrt(572.41 * 573.57)) and tuple(K[:2, 2]) == (325.26, 242.05)
    path.write_text(json.dumps({"cx": 3, "cy": 2, "fx": 500, "height": 480, "width": 640}))
    with pytest.raises(Exception, match="field 'fy' must be a positive number"):
        camera_overrides(path)


def _test_split(root, distances, elevations_deg):
    """A BOP test split (no images needed for the geometry): one object at the given distances and elevations
    above the world's xy plane, cameras' world poses in scene_camera.json."""
    from tests.bop_set import write_bop_objects
    from geometry.camera import look_at

    write_bop_objects(root)
    views = []
    for v, (d, el) in enumerate(zip(distances, elevations_deg)):
        a = np.radians(el)
        eye = d * np.array([np.cos(a), 0.0, np.sin(a)])
        T_world_cam = look_at(eye, np.zeros(3), up=(0.0, 0.0, 1.0))
        T_cam_obj = np.linalg.inv(T_world_cam)
        views.append({"view_id": v, "width": 32, "height": 24, "K": np.array([[30.0, 0, 15.5], [0, 30.0, 11.5],
                                                                              [0, 0, 1]]),
                      "T_world_cam": T_world_cam, "rgb": np.zeros((24, 32, 3), np.uint8),
                      "depth": np.zeros((24, 32), np.float32), "inst": np.zeros((24, 32), np.uint16),
                      "instances": [{"obj_id": 3, "T_cam_obj": T_cam_obj, "bbox_obj": [0, 0, 4, 4],
                                     "bbox_visib": [0, 0, 4, 4], "px_count_all": 16, "px_count_valid": 16,
                                     "px_count_visib": 16, "visib_fract": 1.0,
                                     "mask": np.ones((24, 32), bool), "mask_visib": np.ones((24, 32), bool)}]})
    write_bop_scene(root / "test" / "000002", views, rgb_format="png")
    return root / "test"


def test_match_test_spans_the_test_splits_distances_and_elevations(tmp_path):
    d = np.linspace(0.7, 1.3, 21)
    el = np.linspace(20.0, 70.0, 21)
    split = _test_split(tmp_path / "lmo", d, el)
    overrides, record = match_split_overrides(split)
    cfg = load_generate_config("bop", overrides)
    lo, hi = cfg.cameras.radius
    assert lo == pytest.approx(np.percentile(d, 5)) and hi == pytest.approx(np.percentile(d, 95))
    lo, hi = cfg.cameras.elevation_deg
    assert lo == pytest.approx(np.percentile(el, 5), abs=1e-6) and hi == pytest.approx(np.percentile(el, 95), abs=1e-6)
    assert record["poses"] == 21 and record["up"] == ["world z (cam_R_w2c)"]
    assert record["distance_m"]["median"] == pytest.approx(1.0)
    # without the cameras' world poses, "up" is the object's z axis (here the same: the object stands upright)
    for path in split.glob("*/scene_camera.json"):
        cams = json.loads(path.read_text())
        path.write_text(json.dumps({k: {x: c[x] for x in ("cam_K", "depth_scale")} for k, c in cams.items()}))
    again, record = match_split_overrides(split)
    assert record["up"] == ["object z"]
    np.testing.assert_allclose(_values(again), _values(overrides), atol=1e-6)
    # identity world poses in every view (a writer without a world frame): no world, the object's z axis again
    for path in split.glob("*/scene_camera.json"):
        cams = json.loads(path.read_text())
        path.write_text(json.dumps({k: {**c, "cam_R_w2c": np.eye(3).ravel().tolist(), "cam_t_w2c": [0, 0, 0]}
                                    for k, c in cams.items()}))
    identity, record = match_split_overrides(split)
    assert record["up"] == ["object z"] and record["below_fraction"] == 0.0
    np.testing.assert_allclose(_values(identity), _values(overrides), atol=1e-6)
    overrides, record = camera_settings(None, split)
    assert set(record) == {"camera_match"}


def _values(overrides: list[str]) -> list[float]:
    return [float(x) for o in overrides for x in o.split("=")[1].strip("[]").split(",")]


def test_match_test_warns_when_the_cameras_look_from_below(tmp_path):
    """Elevations are clipped to [0, 90] deg; a split seen mostly from below its objects' horizontal plane says so."""
    split = _test_split(tmp_path / "below", np.linspace(0.7, 1.3, 9), np.linspace(-70.0, -20.0, 9))
    with pytest.warns(UserWarning, match=r"below the object's horizontal plane \(world z \(cam_R_w2c\) up\) for "
                                         r"100 % of the targets.*cameras.elevation_deg=\[LO,HI\]"):
        overrides, record = match_split_overrides(split)
    assert record["below_fraction"] == 1.0 and _values(overrides)[2:] == [0.0, 0.0]


def test_generate_cli_refuses_bad_target_options_before_writing(tiny_library, tmp_path, capsys):
    from pipelines.generate import main

    out = tmp_path / "ds"
    assert main(["--scenes", "1", "--dataset", str(out), "--distractors", str(tiny_library)]) == 2
    assert "--distractors: only with --targets" in capsys.readouterr().err
    bad = tmp_path / "camera.json"
    bad.write_text(json.dumps({"fx": 500, "cx": 3, "cy": 2, "width": 64, "height": 48}))
    assert main(["--scenes", "1", "--dataset", str(out), "--targets", str(tiny_library), "--camera", str(bad)]) == 2
    assert "field 'fy' must be a positive number" in capsys.readouterr().err
    assert main(["--scenes", "1", "--dataset", str(out), "--targets", str(tiny_library), "--preset", "bop"]) == 2
    assert "has no BOP obj_id" in capsys.readouterr().err
    assert not out.exists()
