"""ModelFreeObject: built from reference views, saved and loaded, and accepted wherever a mesh is (register).

The references are synthetic (our renderer, no Blender): the asymmetric block of the estimator tests seen from 16
cameras. Registration uses the stand-in networks of ``standins.py`` with the reconstruction and with the true mesh,
on the same frame: the reconstruction must do about as well (the end-to-end comparison with trained networks is a
measurement, not a test: ``benchmarks/modelfree_register.py``, docs/modelfree.md).
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dataset.mesh import load_bop_model, load_mesh
from geometry.metrics import adds
from geometry.rotations import viewpoint_rotations
from inference import ModelFreeObject, PoseEstimator
from inference.inputs import InputError
from posenet.net_input import NetInput
from posenet.modelfree import FieldSettings

from tests.inference.standins import K_TEST, AgreementRanker, ICPRefiner, asymmetric_mesh, pose, render_frames
from tests.posenet.modelfree_views import synthetic_references

SMALL = FieldSettings(steps=200, rays=512, colour_rays=128, hull_points=2048, resolutions=(8, 16, 32, 64))


@pytest.fixture(scope="module")
def truth():
    return asymmetric_mesh()


@pytest.fixture(scope="module")
def built(truth):
    refs, _ = synthetic_references(truth)
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        return ModelFreeObject.build(refs, settings=SMALL, voxel=0.003)
    finally:
        torch.set_num_threads(n)


def test_save_and_load(built, tmp_path):
    out = built.save(tmp_path / "obj", obj_id=7)
    for name in ("model.ply", "model.json", "field.safetensors", "preview.png", "models/models_info.json",
                 "models/obj_000007.ply"):
        assert (out / name).is_file(), name
    back = ModelFreeObject.load(out)
    np.testing.assert_allclose(back.mesh.vertices, built.mesh.vertices, atol=1e-6)  # metres, as built
    np.testing.assert_array_equal(back.mesh.vertex_colors, built.mesh.vertex_colors)
    assert back.diameter == pytest.approx(built.diameter, rel=1e-6)
    assert back.info["diameter_m"] == pytest.approx(built.diameter) and back.info["bop_obj_id"] == 7
    bop = load_bop_model(out / "models", 7)  # the BOP copy reads back in metres too
    assert bop.diameter == pytest.approx(built.diameter, rel=1e-5)


def test_a_model_free_object_is_a_mesh(built):
    assert load_mesh(built) is built.mesh


def test_load_names_a_wrong_folder(tmp_path):
    with pytest.raises(InputError, match="not a model-free object folder"):
        ModelFreeObject.load(tmp_path)


def test_register_with_the_reconstruction(built, truth):
    """Same frame, same networks: the reconstruction's ADD-S is within 20 % of the true mesh's (plus 1 mm)."""
    T_gt = pose(viewpoint_rotations(12, 1)[5], [0.01, -0.01, 0.45])
    rgb, depth, masks = render_frames([truth], T_gt[None])
    est = PoseEstimator(ICPRefiner(), AgreementRanker(), NetInput(64, 1.2), NetInput(64, 1.1), n_views=12,
                        n_inplane=1, iterations=3)
    pts = np.asarray(truth.vertices)
    errors = {}
    for name, mesh in (("true", truth), ("reconstructed", built)):
        T = est.register(rgb, depth, K_TEST, masks[0], mesh).pose
        errors[name] = float(adds(T[:3, :3], T[:3, 3], T_gt[:3, :3], T_gt[:3, 3], pts))
    assert errors["reconstructed"] <= 1.2 * errors["true"] + 0.001, errors
