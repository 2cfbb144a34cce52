"""Inference on imported FoundationPose weights: the foundationpose profile end to end (grid, iterations, mesh
re-centring and un-centring, the released crop rules) with PoseEstimator and PoseTracker."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from geometry.rotations import viewpoint_rotations
from geometry.se3 import geodesic_distance
from inference import NetInput, PoseEstimator, PoseTracker
from inference.estimator import offset_poses
from posenet.crops import WindowRule
from posenet.models import create_model
from posenet.released import import_foundationpose, write_run
from tests.inference.standins import K_TEST, AgreementRanker, ICPRefiner, asymmetric_mesh, pose, render_frames

OFFSET = np.array([0.03, -0.02, 0.01])  # the test mesh's origin is this far from its bounding-box centre (m)


@pytest.fixture(scope="module")
def offset_mesh():
    m = asymmetric_mesh()
    m.apply_translation(OFFSET)  # bounding-box centre at OFFSET: the released code re-centres it
    return m


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """Tiny released-layout runs (width 0.25, 32 x 32 crops) imported as exported folders."""
    root = tmp_path_factory.mktemp("fp")
    torch.manual_seed(0)
    runs = {name: write_run(create_model(f"{role}_foundationpose", width=0.25, input_size=32), root / name)
            for name, role in (("ref", "refiner"), ("sc", "ranker"))}
    return import_foundationpose(root / "out", runs["ref"], runs["sc"])


def test_imported_weights_drive_estimator_and_tracker_with_the_released_settings(imported, offset_mesh):
    est = PoseEstimator.from_pretrained(imported["refiner"], imported["ranker"])
    assert est.profile.name == "foundationpose" and len(est.rotations) == 252  # 42 views x 6 in-plane
    assert est.iterations == 5 and PoseTracker(est).iterations == 2
    assert est.refiner_input.window.focal == "max" and est.ranker_input.xyz_min_depth == 0.1
    assert est._shading(est.refiner_input).model == "camera_light"
    T_gt = pose(viewpoint_rotations(6, 2)[3], [0.02, 0.0, 0.5])
    rgb, depth, masks = render_frames([offset_mesh], T_gt[None])
    # No refinement: every hypothesis puts the mesh's bounding-box centre at the initial translation, and its
    # pose is given in the caller's frame (the mesh origin OFFSET away).
    grid = PoseEstimator.from_pretrained(imported["refiner"], imported["ranker"], n_views=6, n_inplane=2, iterations=0)
    res = grid.register(rgb, depth, K_TEST, masks[0], offset_mesh)
    centres = np.einsum("nij,j->ni", res.hypotheses[:, :3, :3], OFFSET) + res.hypotheses[:, :3, 3]
    np.testing.assert_allclose(centres, np.broadcast_to(res.t_init, centres.shape), atol=1e-9)
    # One refinement step and a tracked frame with the random-weight networks: shapes and finiteness.
    est = PoseEstimator.from_pretrained(imported["refiner"], imported["ranker"], n_views=6, n_inplane=2,
                                        iterations=1)
    res = est.register(rgb, depth, K_TEST, masks[0], offset_mesh)
    assert res.hypotheses.shape == (12, 4, 4) and np.isfinite(res.scores).all()
    tracker = PoseTracker(est, loss_threshold=-1e9)
    tracker.add("obj", offset_mesh, pose=T_gt)
    out = tracker.track(rgb, depth, K_TEST)
    assert np.isfinite(out["obj"]).all() and tracker.states["obj"].score is not None


def test_offset_poses_round_trip_and_move_the_origin():
    T = pose(viewpoint_rotations(6, 2)[7], [0.1, 0.0, 0.6])[None]
    c = np.array([0.01, 0.02, -0.03])
    Tc = offset_poses(T, c)
    p = np.array([0.05, -0.01, 0.02])  # a point of the mesh, in the mesh's frame
    np.testing.assert_allclose(Tc[0, :3, :3] @ (p - c) + Tc[0, :3, 3], T[0, :3, :3] @ p + T[0, :3, 3], atol=1e-12)
    np.testing.assert_allclose(offset_poses(Tc, -c), T, atol=1e-12)


def test_recentred_registration_recovers_the_pose_in_the_callers_frame(offset_mesh):
    """With the foundationpose profile the mesh is re-centred for rendering and refinement and the result
    un-centred: stand-in networks (ICP) recover the ground truth of a mesh whose origin is off its centre."""
    fp = dict(profile="foundationpose", xyz_per_component=True, window=WindowRule("max", integer_edges=True))
    est = PoseEstimator(ICPRefiner(), AgreementRanker(), NetInput(64, 1.2, xyz_min_depth=0.001, **fp),
                        NetInput(64, 1.1, xyz_min_depth=0.1, **fp), n_views=6, n_inplane=2, iterations=3)
    T_gt = pose(viewpoint_rotations(6, 2)[5], [0.01, -0.01, 0.45])
    rgb, depth, masks = render_frames([offset_mesh], T_gt[None])
    res = est.register(rgb, depth, K_TEST, masks[0], offset_mesh)
    assert np.degrees(geodesic_distance(res.pose[:3, :3], T_gt[:3, :3])) < 3.0
    assert np.linalg.norm(res.pose[:3, 3] - T_gt[:3, 3]) < 0.004
    model, c = est.render_model(est.mesh(offset_mesh))
    np.testing.assert_allclose(c, OFFSET, atol=1e-9)
    np.testing.assert_allclose(0.5 * (model.vertices.min(0) + model.vertices.max(0)), 0.0, atol=1e-12)
