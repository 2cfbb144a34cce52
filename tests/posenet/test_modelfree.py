"""The model-free setup on small synthetic references (no Blender): a coloured procedural mug rendered by our own
renderer from 16 cameras around and above it, reconstructed with a small field, scored against the true mesh.

The full-size check of the issue's thresholds on Blender references is ``tests/datagen/test_references.py``
(marked slow).
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from dataset.models import mesh_diameter
from geometry.se3 import geodesic_distance, rotation_about_axis
from posenet.modelfree import (FieldSettings, ReferenceError, chamfer, color_error, fused_points, normaliser,
                               read_references, reconstruct, select_views, surface_distances)

from tests.posenet.modelfree_views import H, W, mug, occluded_references, synthetic_references, write_references

SMALL = FieldSettings(steps=250, rays=512, colour_rays=128, hull_points=2048, resolutions=(8, 16, 32, 64))
"""A field small enough for the default test run (a few hundred steps on 2 cores)."""


@pytest.fixture(scope="module")
def refs_and_truth():
    return synthetic_references(mug())


@pytest.fixture(scope="module")
def reconstruction(refs_and_truth):
    refs, _ = refs_and_truth
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        return reconstruct(refs, SMALL, voxel=0.003)
    finally:
        torch.set_num_threads(n)


# ------------------------------------------------------------------------------------------------ geometry

def test_reconstruction_matches_the_true_mesh(refs_and_truth, reconstruction):
    """Chamfer under 4 % of the diameter and the diameter within 6 % at this small size (the issue's 2 % / 3 % at
    full size: the slow Blender test)."""
    _, truth = refs_and_truth
    rec = reconstruction
    d_true = mesh_diameter(truth.vertices)
    d_rec = mesh_diameter(rec.vertices)
    cd = chamfer(rec.vertices, rec.faces, truth.vertices, truth.faces, n=5000)
    assert cd < 0.04 * d_true, (cd, d_true)
    assert abs(d_rec - d_true) < 0.06 * d_true, (d_rec, d_true)
    to_truth, _ = surface_distances(rec.vertices, rec.faces, truth.vertices, truth.faces, n=5000)
    assert np.median(to_truth) < 0.02 * d_true  # the reconstruction lies on the true surface
    assert rec.faces.shape[1] == 3 and rec.vertices.shape[1] == 3


def test_handle_is_reconstructed(reconstruction):
    """The handle (x in [0.035, 0.065] m) is part of the mesh: the reconstruction is not a blob."""
    v = reconstruction.vertices
    assert v[:, 0].max() > 0.055 and v[:, 0].min() < -0.035


def test_colours_match_the_references(refs_and_truth, reconstruction):
    refs, _ = refs_and_truth
    rec = reconstruction
    err = color_error(refs, rec.vertices, rec.faces, rec.colors)
    assert err < 0.1, err
    assert rec.seen.mean() > 0.6  # most vertices coloured from the views, not guessed


def test_reconstruction_is_repeatable(refs_and_truth, reconstruction):
    """Same references and seed: the same loss history (the field's randomness is seeded)."""
    refs, _ = refs_and_truth
    short = FieldSettings(**{**SMALL.to_json(), "steps": 3, "resolutions": tuple(SMALL.resolutions)})
    from posenet.modelfree import fit_field

    norm = normaliser(fused_points(refs))
    _, h1 = fit_field(refs, norm, short)
    _, h2 = fit_field(refs, norm, short)
    assert h1[-1]["total"] == h2[-1]["total"]


# ------------------------------------------------------------------------------------------------ occlusion

@pytest.fixture(scope="module")
def occluded():
    return occluded_references(mug())


def test_other_objects_do_not_carve_the_object(occluded):
    """A post beside the mug hides part of it in every view: with the post's pixels known as occluders (a scene's
    other instances), points just inside the true surface are not taken for free space; without, half are."""
    from dataclasses import replace

    from dataset.ply import vertex_normals
    from posenet.modelfree import carve
    from posenet.modelfree.normalize import EMPTY, device_views

    refs, _ = occluded
    m = mug()
    v = np.asarray(m.vertices)
    pts = v - 0.002 * vertex_normals(v, np.asarray(m.faces))  # 2 mm inside
    assert refs.occluder.any(axis=(1, 2)).sum() >= 12  # most views are partly occluded

    def empty_fraction(r):
        norm = normaliser(fused_points(r))
        state = carve(device_views(r, torch.device("cpu")), torch.as_tensor(norm.to_norm(pts)), norm, 0.01)
        return float((state.numpy() == EMPTY).mean())

    assert empty_fraction(refs) < 0.01
    assert empty_fraction(replace(refs, occluder=None)) > 0.2  # what the occluder pixels prevent


def test_occluded_scene_reads_with_its_occluders(occluded, tmp_path):
    """A scene of two objects: naming obj_id 1 reads its visible masks and the other instance's as occluders."""
    refs, T_post = occluded
    folder = write_references(tmp_path / "scene", refs.subset(range(6)), T_ref_other=T_post)
    got = read_references(folder, obj_id=1)
    np.testing.assert_array_equal(got.mask, refs.mask[:6])
    np.testing.assert_array_equal(got.occluder, refs.occluder[:6])
    np.testing.assert_allclose(got.T_cam_ref, refs.T_cam_ref[:6], atol=1e-6)
    post = read_references(folder, obj_id=2)  # the other way round: the post, with the mug as its occluder
    np.testing.assert_array_equal(post.occluder, refs.mask[:6])
    with pytest.raises(ReferenceError, match=r"holds 2 objects \[1, 2\]; name the one"):
        read_references(folder)


def test_frames_where_the_object_is_hidden_are_left_out(occluded, tmp_path):
    """A tracking sequence lists an object in frames where nothing of it shows: those are not reference views."""
    from dataclasses import replace

    refs, T_post = occluded
    sub = refs.subset(range(6))
    mask, occ = sub.mask.copy(), sub.occluder.copy()
    occ[2] |= mask[2]  # frame 2: the post hides the whole mug
    mask[2] = False
    folder = write_references(tmp_path / "scene", replace(sub, mask=mask, occluder=occ), T_ref_other=T_post)
    got = read_references(folder, obj_id=1)
    assert got.view_ids == (0, 1, 3, 4, 5)


# ------------------------------------------------------------------------------------------------ views

def test_farthest_rotation_selection_spreads_the_views():
    refs, _ = synthetic_references(mug(), n=40)
    sel = select_views(refs, 16)
    assert len(sel) == 16 and sel.view_ids[0] == 0
    R = sel.T_cam_ref[:, :3, :3]
    first = refs.T_cam_ref[:16, :3, :3]

    def min_gap(Rs):
        d = geodesic_distance(Rs[:, None], Rs[None])
        return (d + 10 * np.eye(len(Rs))).min()

    assert min_gap(R) > min_gap(first)
    assert select_views(sel, 16) is sel  # no more than asked: nothing to choose


# ------------------------------------------------------------------------------------------------ folders

@pytest.fixture(scope="module")
def ref_folder(tmp_path_factory, refs_and_truth):
    refs, _ = refs_and_truth
    return write_references(tmp_path_factory.mktemp("refs") / "r", refs.subset(range(6)))


def _copy(folder: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "refs"
    shutil.copytree(folder, dst)
    return dst


def test_reference_folder_reads_back(ref_folder, refs_and_truth):
    refs, _ = refs_and_truth
    got = read_references(ref_folder)
    assert got.view_ids == tuple(range(6))
    np.testing.assert_allclose(got.T_cam_ref, refs.T_cam_ref[:6], atol=1e-6)
    np.testing.assert_array_equal(got.mask, refs.mask[:6])
    assert np.abs(got.depth - refs.depth[:6]).max() < 1e-4  # uint16 at 0.1 mm
    by_obj = read_references(ref_folder, obj_id=1)  # the object's frame from scene_gt.json: the same here
    np.testing.assert_allclose(by_obj.T_cam_ref, got.T_cam_ref, atol=1e-6)


def test_missing_depth_is_named(ref_folder, tmp_path):
    d = _copy(ref_folder, tmp_path)
    (d / "depth" / "000002.png").unlink()
    with pytest.raises(ReferenceError, match=r"view 2 has no depth image .*000002\.png"):
        read_references(d)


def test_empty_mask_is_named(ref_folder, tmp_path):
    from PIL import Image

    d = _copy(ref_folder, tmp_path)
    for folder in ("mask", "mask_visib"):
        Image.fromarray(np.zeros((H, W), np.uint8)).save(d / folder / "000003_000000.png")
    with pytest.raises(ReferenceError, match="view 3: the mask is empty"):
        read_references(d)


def test_too_few_views(ref_folder, tmp_path):
    d = _copy(ref_folder, tmp_path)
    cams = json.loads((d / "scene_camera.json").read_text())
    (d / "scene_camera.json").write_text(json.dumps({k: cams[k] for k in ("0", "1", "2")}))
    with pytest.raises(ReferenceError, match="3 reference view.*at least 4"):
        read_references(d)


def test_pose_that_disagrees_with_the_depth(ref_folder, tmp_path):
    d = _copy(ref_folder, tmp_path)
    cams = json.loads((d / "scene_camera.json").read_text())
    R = np.asarray(cams["4"]["cam_R_w2c"]).reshape(3, 3)
    t = np.asarray(cams["4"]["cam_t_w2c"])
    turn = rotation_about_axis(np.array([0.0, 1.0, 0.0]), np.radians(25))  # view 4 looks 25 deg to one side
    cams["4"]["cam_R_w2c"] = (turn @ R).ravel().tolist()
    cams["4"]["cam_t_w2c"] = (turn @ t).tolist()
    (d / "scene_camera.json").write_text(json.dumps(cams))
    with pytest.raises(ReferenceError, match=r"poses do not agree with the depth: view 4 \("):
        read_references(d)


def test_poses_in_metres_instead_of_millimetres(ref_folder, tmp_path):
    d = _copy(ref_folder, tmp_path)
    cams = json.loads((d / "scene_camera.json").read_text())
    for c in cams.values():
        c["cam_t_w2c"] = [x / 1000.0 for x in c["cam_t_w2c"]]
    (d / "scene_camera.json").write_text(json.dumps(cams))
    with pytest.raises(ReferenceError, match="every view disagrees: are cam_t_w2c in millimetres"):
        read_references(d)


def test_not_a_reference_folder(tmp_path):
    with pytest.raises(ReferenceError, match="scene_camera.json not found"):
        read_references(tmp_path)


def test_reconstruct_cli_refuses_a_bad_folder_in_one_line(ref_folder, tmp_path, capsys):
    """pipelines/reconstruct.py: a bad reference folder is exit 2 with one line naming the file; nothing written."""
    from pipelines import reconstruct as cli

    d = _copy(ref_folder, tmp_path)
    (d / "depth" / "000001.png").unlink()
    rc = cli.main(["--refs", str(d), "--out", str(tmp_path / "out"), "--steps", "5"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "view 1 has no depth image" in err[0] and "000001.png" in err[0], err
    assert not (tmp_path / "out").exists()
