"""PoseEstimator: recovery of a known pose with stand-in networks, crop alignment, the translation guess,
symmetric clustering, ranking all hypotheses at once, exported models, and clear input errors."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from geometry.rotations import viewpoint_rotations
from geometry.se3 import geodesic_distance
from inference import InputError, NetInput, PoseEstimator, rank_all
from tests.inference.standins import (H_TEST, K_TEST, W_TEST, AgreementRanker, ICPRefiner, asymmetric_mesh, pose,
                                      render_frames)
from posenet.export import ExportedModelError, export
from posenet.models import create_model

GRID = (6, 2)  # 12 hypotheses: enough to hold the ground truth, fast on 2 cores


@pytest.fixture(scope="module")
def mesh() -> trimesh.Trimesh:
    return asymmetric_mesh()


@pytest.fixture(scope="module")
def scene(mesh):
    """The mesh at a grid rotation (so the hypotheses include it), rendered at 160x120."""
    T_gt = pose(viewpoint_rotations(*GRID)[5], [0.01, -0.01, 0.45])
    rgb, depth, masks = render_frames([mesh], T_gt[None])
    return rgb, depth, masks[0], T_gt


def _estimator(**kw) -> PoseEstimator:
    args = dict(n_views=GRID[0], n_inplane=GRID[1], iterations=3)
    args.update(kw)
    return PoseEstimator(ICPRefiner(), AgreementRanker(), NetInput(64, 1.2), NetInput(64, 1.1), **args)


def test_register_recovers_ground_truth(scene, mesh):
    rgb, depth, mask, T_gt = scene
    res = _estimator().register(rgb, depth, K_TEST, mask, mesh)
    assert res.hypotheses.shape == (12, 4, 4) and res.scores.shape == (12,)
    assert np.all(np.diff(res.scores) <= 0) and res.score == res.scores[0]
    np.testing.assert_array_equal(res.pose, res.hypotheses[0])
    assert np.degrees(geodesic_distance(res.pose[:3, :3], T_gt[:3, :3])) < 2.0
    assert np.linalg.norm(res.pose[:3, 3] - T_gt[:3, 3]) < 0.003  # 3% of the 10 cm object
    # the initial translation was the median depth (front surface), a few cm short of the centre
    assert 0.005 < T_gt[2, 3] - res.t_init[2] < 0.05
    assert set(res.timings) == {"hypotheses", "refine", "select", "total"}
    assert res.timings["total"] >= res.timings["refine"] > 0
    # wrong rotations (>= 30 deg away on this grid) score clearly lower than the selected one
    others = [geodesic_distance(T[:3, :3], T_gt[:3, :3]) > np.radians(20) for T in res.hypotheses]
    assert res.scores[0] > max(s for s, o in zip(res.scores, others) if o) + 0.05


def test_box_detection_recovers_ground_truth(scene, mesh):
    rgb, depth, mask, T_gt = scene
    ys, xs = np.nonzero(mask)
    box = [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]  # [x, y, w, h]
    res = _estimator().register(rgb, depth, K_TEST, box, mesh)
    assert np.degrees(geodesic_distance(res.pose[:3, :3], T_gt[:3, :3])) < 2.0
    assert np.linalg.norm(res.pose[:3, 3] - T_gt[:3, 3]) < 0.003


def test_crops_align_with_renders_at_ground_truth(scene, mesh):
    """At the true pose the observed xyz crop equals the render pixel for pixel (training's pre-processing)."""
    rgb, depth, _, T_gt = scene
    est = _estimator()
    obs = est.observe(rgb, depth, K_TEST)
    model = est.mesh(mesh)
    rendered, observed = est._pairs(obs, [model.key], T_gt[None], np.array([model.diameter]), est.refiner_input)
    r, o = rendered[0, 3:], observed[0, 3:]
    rv, ov = (r != 0).any(0), (o != 0).any(0)
    both = rv & ov
    assert both.sum() > 500
    assert (both.sum() / rv.sum()) > 0.9  # erosion only removes a rim
    diff_mm = (r - o)[:, both] * model.radius * 1000
    # One image pixel spans z / f = 2 mm here; nearest-pixel sampling of the observation leaves
    # about half of that per point, but no bias: a window off by half a pixel would shift ~1 mm.
    assert diff_mm.norm(dim=0).median() < 1.5
    assert diff_mm.mean(dim=1).abs().max() < 0.3
    # RGB: the render and the image agree inside the silhouette (same shading model)
    assert (rendered[0, :3] - observed[0, :3]).abs().mean(0)[both].median() < 0.03


def test_initial_translation_is_the_detection_centre_at_median_depth():
    plane = trimesh.creation.box((0.4, 0.3, 0.01))
    T = pose(np.eye(3), [0.0, 0.0, 0.6])  # front face at z = 0.595
    rgb, depth, _ = render_frames([plane], T[None])
    est = _estimator()
    obs = est.observe(rgb, depth, K_TEST)
    mask = np.zeros((H_TEST, W_TEST), bool)
    mask[40:61, 100:131] = True  # centre pixel (115, 50)
    t = est.initial_translation(obs, mask)
    z = 0.595
    expected = np.array([(115 - K_TEST[0, 2]) / K_TEST[0, 0] * z, (50 - K_TEST[1, 2]) / K_TEST[1, 1] * z, z])
    np.testing.assert_allclose(t, expected, atol=1e-5)


def test_symmetric_duplicates_are_clustered_away(scene, mesh):
    est = PoseEstimator(ICPRefiner(), AgreementRanker(), NetInput(64, 1.2), NetInput(64, 1.1), n_views=42,
                        n_inplane=12, iterations=0)
    full = len(est.rotations)
    assert full == 504
    flip = np.diag([-1.0, -1.0, 1.0, 1.0]).reshape(-1).tolist()  # 180 deg about z, BOP 4x4 (mm)
    two = est._rotations(est_sym({"symmetries_discrete": [flip]}))
    assert 0.4 * full <= len(two) <= 0.6 * full  # about half survive a 2-fold symmetry
    cont = est._rotations(est_sym({"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}))
    assert len(cont) < 0.2 * full  # only the tilt of the axis matters for a body of revolution
    assert len(est._rotations(None)) == full


def est_sym(info):
    from inference import check_symmetries

    return check_symmetries(info)


def test_rank_all_scores_every_hypothesis_in_one_group():
    torch.manual_seed(0)
    ranker = create_model("ranker", width=0.125, input_size=32, dropout=0.0).eval()
    with torch.no_grad():  # at init the shared positional embedding dominates every pair feature
        ranker.pos_embed.zero_()
    r, o = torch.randn(7, 6, 32, 32), torch.randn(7, 6, 32, 32)
    with torch.no_grad():
        ref = ranker(r[None], o[None])[0]
    got = rank_all(ranker, r, o, chunk=3)
    torch.testing.assert_close(got, ref, rtol=1e-4, atol=1e-5)
    # the group matters: scoring a subset on its own gives other scores (cross-hypothesis attention)
    with torch.no_grad():
        alone = ranker(r[None, :3], o[None, :3])[0]
    assert not torch.allclose(alone, ref[:3], atol=1e-4)


def _tiny_exports(tmp_path):
    torch.manual_seed(0)
    extra = {"normalisers": {"rgb": {"mean": [0.5, 0.5, 0.5], "std": [0.25, 0.25, 0.25]}}, "data_manifest_hash": None}
    ref = export(create_model("refiner", width=0.125, input_size=32), tmp_path / "refiner", {**extra, "crop_ratio": 1.2})
    rank = export(create_model("ranker", width=0.125, input_size=40), tmp_path / "ranker", {**extra, "crop_ratio": 1.1})
    return ref, rank


def test_from_pretrained_reads_the_export_config(tmp_path, scene, mesh):
    ref, rank = _tiny_exports(tmp_path)
    est = PoseEstimator.from_pretrained(ref, rank, n_views=6, n_inplane=2, iterations=1)
    assert est.refiner_input == NetInput(32, 1.2, (0.5, 0.5, 0.5), (0.25, 0.25, 0.25))
    assert est.ranker_input.size == 40 and est.ranker_input.crop_ratio == 1.1
    assert est.batch_size == 64  # the CPU default
    rgb, depth, mask, _ = scene
    res = est.register(rgb, depth, K_TEST, mask, mesh)
    assert res.hypotheses.shape == (12, 4, 4) and np.all(np.isfinite(res.scores))
    R = res.hypotheses[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-6)
    assert np.all(res.hypotheses[:, 2, 3] >= 0.5 * est.mesh(mesh).diameter)  # kept in front of the camera
    # selection in chunks of 5 pairs gives the scores of one ranker call over all 12 hypotheses
    est.batch_size = 5
    obs = est.observe(rgb, depth, K_TEST)
    model = est.mesh(mesh)
    got = est.score_together(obs, model, res.hypotheses)
    r, o = est._pairs(obs, [model.key] * 12, res.hypotheses, np.full(12, model.diameter), est.ranker_input)
    with torch.no_grad():
        ref = est.ranker(r[None], o[None])[0].double().numpy()
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)
    with pytest.raises(ExportedModelError, match="holds a 'ranker'.*swapped"):
        PoseEstimator.from_pretrained(rank, ref)


@pytest.mark.parametrize("case, match", [
    ("depth_zero", "depth is 0 .* everywhere"),
    ("depth_mm", "millimetres"),
    ("empty_mask", "mask is empty"),
    ("sizes", "rgb is 240x320 .* depth is 120x160"),
    ("mask_size", "mask is 120x160"),
    ("mesh_mm", r"mesh diameter is \d+(\.\d+)? m — is it in millimetres\? scale it by 0.001"),
    ("mesh_tiny", "mesh diameter is .* must be in metres"),
    ("box_outside", "no area inside"),
    ("box_negative", "needs w > 0"),
    ("no_depth_in_mask", "depth is 0 .* at every one of the"),
    ("bad_K", "K must be upper triangular"),
])
def test_bad_inputs_give_clear_errors(scene, mesh, case, match):
    rgb, depth, mask, _ = scene
    K, m, det = K_TEST, mesh, mask
    if case == "depth_zero":
        depth = np.zeros_like(depth)
    elif case == "depth_mm":
        depth = depth * 1000.0
    elif case == "empty_mask":
        det = np.zeros_like(mask)
    elif case == "sizes":
        depth = depth[::2, ::2]
    elif case == "mask_size":
        det = mask[::2, ::2]
    elif case == "mesh_mm":
        m = mesh.copy()
        m.apply_scale(1000.0)
    elif case == "mesh_tiny":
        m = mesh.copy()
        m.apply_scale(0.01)
    elif case == "box_outside":
        det = [500, 500, 20, 20]
    elif case == "box_negative":
        det = [60, 40, -40, 30]  # [x, y, w, h] with w < 0
    elif case == "no_depth_in_mask":
        det = np.zeros_like(mask)
        det[:5, :5] = True  # background corner: no depth
    elif case == "bad_K":
        K = K_TEST.copy()
        K[2, 2] = 2.0
    with pytest.raises(InputError, match=match):
        _estimator().register(rgb, depth, K, det, m)


def test_box_format_xyxy(scene, mesh):
    rgb, depth, mask, _ = scene
    ys, xs = np.nonzero(mask)
    est = _estimator(box_format="xyxy", iterations=0)
    obs = est.observe(rgb, depth, K_TEST)
    from inference import detection_mask

    a = detection_mask([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], obs.shape, "xyxy")
    b = detection_mask([xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1], obs.shape, "xywh")
    np.testing.assert_array_equal(a, b)
    assert a.sum() == (xs.max() - xs.min() + 1) * (ys.max() - ys.min() + 1)


def test_lazy_depth_filtering_equals_filtering_the_whole_frame(scene):
    """Regions are filtered with a margin, so their values are those of training's whole-image filters."""
    from posenet.crops import depth_to_xyz_map
    from posenet.depth import DepthFilterSpec

    rgb, depth, _, _ = scene
    full = DepthFilterSpec().apply(torch.as_tensor(depth))
    xyz = depth_to_xyz_map(full, K_TEST)
    obs = _estimator().observe(rgb, depth, K_TEST)
    box = np.array([[120.3, 70.8, 190.1, 150.6]])
    obs.ensure(box)
    r = (slice(69, 153), slice(119, 193))
    assert obs._done[r].all() and obs._done.mean() < 0.15  # only the window's region was filtered
    # depth bit for bit; points to float32 rounding (rays are computed per patch)
    torch.testing.assert_close(obs._filtered[r], full[r], rtol=0, atol=0)
    torch.testing.assert_close(obs._xyz[(slice(None),) + r], xyz[(slice(None),) + r], rtol=0, atol=1e-6)
    torch.testing.assert_close(obs.depth, full, rtol=0, atol=0)  # and the rest, on demand
    torch.testing.assert_close(obs.xyz, xyz, rtol=0, atol=1e-6)
