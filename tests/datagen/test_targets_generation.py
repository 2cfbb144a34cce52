"""``generate.py --targets LIB --distractors LIB2 --preset bop --camera camera.json`` end to end on tiny Blender
scenes: targets keep their obj_ids, frames and true sizes in the labels and models/, distractors never take a target's
obj_id (or stay out of the labels), the views have the camera's K and size, and training targets of symmetric
targets are symmetry-aware."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from dataset import read_bop_scene
from dataset.models import read_models_info
from dataset.ply import read_ply
from datagen.generate import generate_dataset
from training.data.meshes import ObjectModels
from training.stages import Symmetries, refiner_targets

from tests.bop_set import OBJ_IDS, bop_meshes

pytestmark = pytest.mark.blender

TINY_BOP = ["targets.count=[3,3]", "objects.count=[3,3]", "cameras.count=2", "render.samples=4",
            "render.denoise=false", "cameras.radius=[0.35,0.5]", "physics.max_seconds=8.0", "platform.size=[0.5,0.6]",
            "drop.area_fraction=0.5", "writer.scenes_per_shard=2"]
"""The bop preset shrunk for tests: 3 targets and 3 distractors, 2 views."""
CAMERA = {"cx": 62.8, "cy": 49.1, "depth_scale": 0.1, "fx": 110.0, "fy": 110.0, "height": 96, "width": 128}


def _camera(tmp: Path) -> Path:
    path = tmp / "camera.json"
    path.write_text(json.dumps(CAMERA))
    return path


@pytest.fixture(scope="module")
def bop_run(bop_targets, tiny_library, tmp_path_factory):
    from pipelines.generate import main

    tmp = tmp_path_factory.mktemp("bop_run")
    out = tmp / "pbr"
    argv = ["--scenes", "2", "--dataset", str(out), "--targets", str(bop_targets), "--distractors", str(tiny_library),
            "--preset", "bop", "--camera", str(_camera(tmp)), "--workers", "2", "--seed", "3", "--split", "all"]
    assert main(argv + TINY_BOP) == 0
    return out, argv


def test_targets_keep_obj_ids_frames_and_true_sizes(bop_run, bop_objects):
    out, _ = bop_run
    source = read_models_info(bop_objects / "models")
    info = read_models_info(out / "models")
    seen = set()
    for sid in range(2):
        for view in read_bop_scene(out / "scenes" / f"{sid:06d}"):
            ids = [ins["obj_id"] for ins in view["instances"]]
            assert all(i in OBJ_IDS or i >= 1000 for i in ids)  # distractors never take a target's obj_id
            seen |= set(ids)
    assert seen & set(OBJ_IDS) and {i for i in seen if i >= 1000}
    for obj_id in seen & set(OBJ_IDS):
        assert info[obj_id]["diameter"] == pytest.approx(source[obj_id]["diameter"], rel=1e-3)
        vert, _, _ = read_ply(out / "models" / f"obj_{obj_id:06d}.ply")
        v = np.stack([vert["x"], vert["y"], vert["z"]], 1) / 1000.0
        np.testing.assert_allclose([v.min(0), v.max(0)], bop_meshes()[obj_id].bounds, atol=1e-5)  # its own frame
        colors = np.unique(np.stack([vert["red"], vert["green"], vert["blue"]], 1), axis=0)
        assert (len(colors) > 1) == (obj_id == 3)  # the model's own vertex colours, else the one Blender paints
    objects = json.loads((out / "objects.json").read_text())["objects"]
    assert {objects[str(i)]["role"] for i in OBJ_IDS} == {"target"}
    np.testing.assert_allclose(info[12]["symmetries_discrete"], source[12]["symmetries_discrete"], atol=1e-6)
    assert info[7]["symmetries_continuous"] == source[7]["symmetries_continuous"]


def test_views_have_the_cameras_K_and_size(bop_run):
    out, _ = bop_run
    for sid in range(2):
        for view in read_bop_scene(out / "scenes" / f"{sid:06d}"):
            np.testing.assert_allclose(view["K"], [[110.0, 0, 62.8], [0, 110.0, 49.1], [0, 0, 1]])
            assert view["rgb"].shape == (96, 128, 3)
    manifest = json.loads((out / "dataset.json").read_text())
    assert manifest["camera"]["fx"] == 110.0 and manifest["config"]["cameras"]["K"] == [110.0, 110.0, 62.8, 49.1]
    assert json.loads((out / "camera.json").read_text())["cx"] == 62.8


def test_symmetric_targets_get_symmetry_aware_training_targets(bop_run):
    """The models_info.json symmetries (the BOP dataset's, in its frame): a hypothesis turned by a symmetry of the
    target has no rotation to learn; an asymmetric target's has."""
    out, _ = bop_run
    sym = Symmetries(ObjectModels(out / "models"))

    def rot_target(obj_id, R_delta, symmetries):
        T_gt = torch.eye(4, dtype=torch.float64)[None].clone()
        T_gt[0, :3, 3] = torch.tensor([0.0, 0.0, 0.5])
        T_hyp = T_gt.clone()
        T_hyp[0, :3, :3] = torch.as_tensor(R_delta)
        _, dR = refiner_targets(T_hyp, T_gt, torch.tensor([0.05]), math.radians(20.0), symmetries, [obj_id])
        return float(dR.abs().max())

    def rz(deg):
        a = math.radians(deg)
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])

    assert rot_target(12, rz(180.0), sym) < 1e-5 and rot_target(12, rz(180.0), None) > 0.9
    assert rot_target(7, rz(73.0), sym) < 0.03 and rot_target(7, rz(73.0), None) > 0.9  # continuous about z
    plain = rot_target(3, rz(10.0), None)
    assert plain > 0.3 and rot_target(3, rz(10.0), sym) == pytest.approx(plain)


def test_rerun_resumes(bop_run):
    from pipelines.generate import main

    out, argv = bop_run
    assert main(argv + TINY_BOP) == 0
    manifest = json.loads((out / "dataset.json").read_text())
    assert manifest["counts"]["scenes"] == 2


def test_unlabelled_distractors_are_rendered_but_in_no_label(bop_targets, tiny_library, tmp_path):
    out = tmp_path / "pbr"
    s = generate_dataset(out, 1, assets=tiny_library, targets=bop_targets, preset="bop", workers=1, seed=3, split=None,
                         progress=False, overrides=["image.width=128", "image.height=96", "cameras.fx=[450,450]",
                                                    "targets.distractor_labels=false"] + TINY_BOP)
    assert s.done_now == 1
    ids = {ins["obj_id"] for view in read_bop_scene(out / "scenes" / "000000") for ins in view["instances"]}
    assert ids and ids <= set(OBJ_IDS)
    assert set(read_models_info(out / "models")) <= set(OBJ_IDS)
    result = json.loads((out / ".work" / "results" / "000000.json").read_text())
    assert sum(o.get("labelled", True) is False for o in result["objects"]) >= 2  # rendered, in the scene
    assert result["obj_ids"] == sorted(ids | set(result["obj_ids"])) and set(result["obj_ids"]) <= set(OBJ_IDS)
