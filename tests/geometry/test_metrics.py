"""Pose metrics against closed forms: ADD/ADD-S, AUC, ADD-0.1d, errors, BOP'19 MSSD/MSPD/VSD and recalls."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from geometry.metrics import (
    BOP19_VSD_TAUS,
    add,
    adds,
    bop19_pose_errors,
    depth_to_distance,
    mspd,
    mssd,
    rotation_error,
    rotation_error_deg,
    symmetry_transforms,
    translation_error,
    vsd,
    vsd_from_depths,
)
from geometry.recall import add_recall, ar_mspd, ar_mssd, ar_vsd, auc, bop19_average_recall, recall
from geometry.render import MeshRenderer
from geometry.se3 import random_rotation, rotation_about_axis

Z = np.array([0.0, 0.0, 1.0])


def rot_z(angle: float) -> np.ndarray:
    return rotation_about_axis(Z, angle)


def cylinder_points(radius: float, height: float, n_angles: int, n_rings: int) -> np.ndarray:
    """Points on the side of a z-axis cylinder at angles 2 pi k / n_angles, all at distance ``radius`` from the axis."""
    a = 2.0 * np.pi * np.arange(n_angles) / n_angles
    z = np.linspace(-height / 2, height / 2, n_rings)
    A, Zs = np.meshgrid(a, z)
    return np.stack([radius * np.cos(A), radius * np.sin(A), Zs], axis=-1).reshape(-1, 3)


@pytest.fixture(scope="module")
def rng() -> np.random.Generator:
    return np.random.default_rng(8)


# ---------------------------------------------------------------------------- ADD, ADD-S, errors


def test_pure_translation_offset_gives_add_equal_to_offset(rng):
    pts = rng.uniform(-0.05, 0.05, size=(500, 3))
    R = random_rotation(rng)
    t = np.array([0.02, -0.01, 0.6])
    offset = np.array([0.003, -0.004, 0.012])  # |offset| = 0.013
    assert add(R, t + offset, R, t, pts) == pytest.approx(0.013, abs=1e-12)
    e_s = adds(R, t + offset, R, t, pts)
    assert 0.0 < e_s <= 0.013 + 1e-12
    assert add(R, t, R, t, pts) == pytest.approx(0.0, abs=1e-12)
    assert adds(R, t, R, t, pts) == pytest.approx(0.0, abs=1e-12)


def test_add_of_rotation_about_cylinder_axis_is_the_chord_and_adds_vanishes(rng):
    r = 0.04
    pts = cylinder_points(r, 0.1, n_angles=72, n_rings=5)
    R_g, t_g = random_rotation(rng), np.array([0.0, 0.05, 0.7])
    theta = 2.0 * np.pi * 7 / 72  # a whole number of sample spacings: the point set maps onto itself
    R_e = R_g @ rot_z(theta)
    assert add(R_e, t_g, R_g, t_g, pts) == pytest.approx(2 * r * np.sin(theta / 2), rel=1e-12)
    assert adds(R_e, t_g, R_g, t_g, pts) == pytest.approx(0.0, abs=1e-12)
    # Off the sampling grid ADD-S is bounded by the chord of half a sample spacing.
    R_e2 = R_g @ rot_z(1.234)
    assert adds(R_e2, t_g, R_g, t_g, pts) <= 2 * r * np.sin(np.pi / 72 / 2) + 1e-12


def test_add_and_adds_batched_match_single_calls(rng):
    pts = rng.uniform(-0.05, 0.05, size=(200, 3))
    R_e, t_e = random_rotation(rng, 6), rng.normal(0, 0.05, size=(6, 3)) + [0, 0, 0.5]
    R_g, t_g = random_rotation(rng), np.array([0.0, 0.0, 0.5])
    batch_add, batch_adds = add(R_e, t_e, R_g, t_g, pts), adds(R_e, t_e, R_g, t_g, pts)
    assert batch_add.shape == batch_adds.shape == (6,)
    for i in range(6):
        assert batch_add[i] == pytest.approx(add(R_e[i], t_e[i], R_g, t_g, pts), rel=1e-12)
        assert batch_adds[i] == pytest.approx(adds(R_e[i], t_e[i], R_g, t_g, pts), rel=1e-12)
    assert np.all(batch_adds <= batch_add + 1e-12)


def test_adds_direction_is_ground_truth_to_nearest_estimate():
    pts = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.1, 0.0, 0.0]])
    R = np.eye(3)
    t_g = np.array([0.0, 0.0, 1.0])
    t_e = t_g + [0.09, 0.0, 0.0]  # estimated points at x = 0.09, 0.10, 0.19; GT points at 0, 0.01, 0.1
    # GT -> nearest estimate: 0.09, 0.08, 0 (mean 0.17 / 3); the other direction would give 0.1 / 3.
    assert adds(R, t_e, R, t_g, pts) == pytest.approx(0.17 / 3)


def test_rotation_and_translation_errors():
    assert rotation_error(rot_z(np.deg2rad(30)), np.eye(3)) == pytest.approx(np.pi / 6)
    assert rotation_error_deg(np.eye(3), rot_z(np.deg2rad(-170))) == pytest.approx(170.0)
    batch = rotation_error_deg(np.stack([rot_z(np.deg2rad(a)) for a in (0, 45, 180)]), np.eye(3))
    np.testing.assert_allclose(batch, [0, 45, 180], atol=1e-9)
    assert translation_error([0.3, 0.4, 1.0], [0.0, 0.0, 1.0]) == pytest.approx(0.5)
    np.testing.assert_allclose(translation_error(np.zeros((2, 3)), [[0, 0, 1], [0, 2, 0]]), [1, 2])
    with pytest.raises(ValueError, match="t_est"):
        translation_error([1.0, 2.0], [0.0, 0.0])


# ---------------------------------------------------------------------------- AUC and ADD-0.1d


@pytest.mark.parametrize("step", [0.001, None])
def test_auc_extremes_and_uniform_closed_form(step):
    assert auc(np.zeros(10), step=step) == pytest.approx(1.0)
    assert auc([0.1000001, 0.5, np.inf, np.nan], step=step) == 0.0
    # Errors at the midpoints of 2000 equal bins on [0, 0.2]: A(d) = d / 0.2 on the grid, AUC = 1/4.
    uniform = 0.2 * (np.arange(2000) + 0.5) / 2000
    assert auc(uniform, step=step) == pytest.approx(0.25, abs=1e-12)
    assert auc(uniform, step=step, percent=True) == pytest.approx(25.0, abs=1e-10)


def test_auc_single_error_and_sampling_definition():
    # One error between two grid points: the trapezoid gives the exact 1 - e / 0.1.
    assert auc([0.0305]) == pytest.approx(0.695, abs=1e-12)
    assert auc([0.0305], step=None) == pytest.approx(0.695, abs=1e-12)
    # Exactly at the last threshold: counted as accurate at d = 0.1 only -> half a trapezoid.
    assert auc([0.1, 0.1]) == pytest.approx(0.5 * 0.001 / 0.1)
    assert auc([0.1, 0.1], step=None) == 0.0
    # A different range rescales the thresholds.
    assert auc([0.01], max_threshold=0.02, step=None) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="multiple of step"):
        auc([0.0], step=0.003)
    with pytest.raises(ValueError, match="empty"):
        auc([])


def test_add_recall_is_strict_and_counts_missing_as_failures():
    errors = [0.001, 0.0099, 0.0101, 0.02, np.nan]
    assert add_recall(errors, 0.1) == pytest.approx(0.4)
    assert add_recall(errors, [0.1, 0.1, 0.2, 0.1, 0.1]) == pytest.approx(0.6)
    assert add_recall(errors, 0.1, fraction=0.25) == pytest.approx(0.8)
    assert add_recall([0.25, 0.125], 1.0, fraction=0.25) == 0.5  # exactly at the threshold fails
    with pytest.raises(ValueError, match="one value per target"):
        add_recall(errors, [0.1, 0.2])


# ---------------------------------------------------------------------------- symmetries, MSSD, MSPD


def test_symmetry_transforms_in_metres():
    assert symmetry_transforms({}).shape == (1, 4, 4)
    flip = rot_z(np.pi)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = flip, [0.02, 0.0, 0.0]
    S = symmetry_transforms({"symmetries_discrete": [T.reshape(-1).tolist()]})
    assert S.shape == (2, 4, 4)
    np.testing.assert_allclose(S[0], np.eye(4))
    np.testing.assert_allclose(S[1], T)
    # Continuous about an axis through offset (0.01, 0, 0) m: 315 samples, the axis points stay fixed.
    sym = {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0.01, 0.0, 0.0]}]}
    C = symmetry_transforms(sym)
    assert C.shape == (315, 4, 4)
    on_axis = np.array([0.01, 0.0, 0.3, 1.0])
    np.testing.assert_allclose(C @ on_axis, np.tile(on_axis, (315, 1)), atol=1e-12)
    angles = np.sort(np.arctan2(C[:, 1, 0], C[:, 0, 0]) % (2 * np.pi))
    np.testing.assert_allclose(np.diff(angles), 2 * np.pi / 315, atol=1e-9)
    both = symmetry_transforms({**sym, "symmetries_discrete": [T.reshape(-1).tolist()]})
    assert both.shape == (630, 4, 4)
    with pytest.raises(ValueError, match="16 numbers"):
        symmetry_transforms({"symmetries_discrete": [[1.0, 0.0, 0.0]]})
    with pytest.raises(ValueError, match="not a rigid transform"):
        symmetry_transforms({"symmetries_discrete": [(2 * np.eye(4)).reshape(-1).tolist()]})
    with pytest.raises(ValueError, match="axis"):
        symmetry_transforms({"symmetries_continuous": [{"offset": [0.0, 0.0, 0.0]}]})


def test_mssd_of_cylinder_is_zero_under_its_continuous_symmetry_and_the_chord_without(rng):
    r = 0.04
    pts = cylinder_points(r, 0.1, n_angles=36, n_rings=4)
    S = symmetry_transforms({"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]})
    R_g, t_g = random_rotation(rng), np.array([0.01, -0.02, 0.8])
    theta = 2.0 * np.pi * 40 / 315  # one of the discretised symmetry angles
    R_e = R_g @ rot_z(theta)
    assert mssd(R_e, t_g, R_g, t_g, pts, S) == pytest.approx(0.0, abs=1e-12)
    assert mssd(R_e, t_g, R_g, t_g, pts) == pytest.approx(2 * r * np.sin(theta / 2), rel=1e-12)
    # Off the discretisation, the error is at most the chord of half a step.
    R_e2 = R_g @ rot_z(1.2345)
    assert mssd(R_e2, t_g, R_g, t_g, pts, S) <= 2 * r * np.sin(np.pi / 315 / 2) + 1e-12
    # A translation is not hidden by the symmetry: MSSD = |offset|.
    assert mssd(R_e, t_g + [0, 0, 0.01], R_g, t_g, pts, S) == pytest.approx(0.01, abs=1e-12)


def test_mssd_discrete_symmetry_of_a_box_and_batching(rng):
    a, b, c = 0.03, 0.02, 0.01
    pts = np.array([[sx * a, sy * b, sz * c] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    flip = np.eye(4)
    flip[:3, :3] = rot_z(np.pi)
    S = symmetry_transforms({"symmetries_discrete": [flip.reshape(-1).tolist()]})
    R_g, t_g = random_rotation(rng), np.array([0.0, 0.0, 0.5])
    R_e = R_g @ rot_z(np.pi)
    assert mssd(R_e, t_g, R_g, t_g, pts, S) == pytest.approx(0.0, abs=1e-12)
    assert mssd(R_e, t_g, R_g, t_g, pts) == pytest.approx(2 * np.hypot(a, b), rel=1e-12)
    R_b = random_rotation(rng, 5)
    t_b = t_g + rng.normal(0, 0.01, size=(5, 3))
    batch = mssd(R_b, t_b, R_g, t_g, pts, S)
    assert batch.shape == (5,)
    for i in range(5):
        assert batch[i] == pytest.approx(mssd(R_b[i], t_b[i], R_g, t_g, pts, S), rel=1e-12)
        # The maximum distance bounds the mean (ADD), and symmetry only lowers it.
        assert add(R_b[i], t_b[i], R_g, t_g, pts) <= mssd(R_b[i], t_b[i], R_g, t_g, pts) + 1e-12
        assert batch[i] <= mssd(R_b[i], t_b[i], R_g, t_g, pts) + 1e-12


def test_mspd_of_a_translation_along_x_is_f_dx_over_nearest_depth(rng):
    K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
    pts = np.array([[sx * 0.03, sy * 0.02, sz * 0.025] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    R, t_g = np.eye(3), np.array([0.0, 0.0, 0.5])
    dx = 0.01
    expected = 600.0 * dx / 0.475  # every point moves by f dx / z; the nearest (z = 0.475) the most
    assert mspd(R, t_g + [dx, 0, 0], R, t_g, pts, K) == pytest.approx(expected, rel=1e-12)
    assert mspd(R, t_g, R, t_g, pts, K) == pytest.approx(0.0, abs=1e-9)
    flip = np.eye(4)
    flip[:3, :3] = rot_z(np.pi)
    with_sym = mspd(np.eye(3), t_g + [dx, 0, 0], R, t_g, pts, K, np.stack([np.eye(4), flip]))
    assert with_sym == pytest.approx(expected, rel=1e-12)  # the flipped box projects farther off
    assert mspd(rot_z(np.pi), t_g, R, t_g, pts, K, np.stack([np.eye(4), flip])) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="behind the camera"):
        mspd(R, [0, 0, 0.01], R, t_g, pts, K)


# ---------------------------------------------------------------------------- VSD

W, H = 64, 48
F = 100.0
K_BOX = np.array([[F, 0.0, 31.5], [0.0, F, 23.5], [0.0, 0.0, 1.0]])
HALF = 0.05  # box half-extent in x and y; the front face at z = 0.5 spans exactly 20 x 20 pixels
BOX_DIAMETER = float(np.sqrt(0.1**2 + 0.1**2 + 0.05**2))


def box_pose(x: float = 0.0, dz: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, 0.0, 0.525 + dz]  # box depth 0.05: front face at z = 0.5 + dz
    return T


@pytest.fixture(scope="module")
def box_renderer() -> MeshRenderer:
    box = trimesh.creation.box(extents=(2 * HALF, 2 * HALF, 0.05))
    r = MeshRenderer("cpu")
    r.add_mesh("box", box.vertices, box.faces)
    return r


def render_box(renderer: MeshRenderer, T: np.ndarray) -> np.ndarray:
    return renderer.render(["box"], T[None], K_BOX, W, H, outputs=("depth",))["depth"][0]


def vsd_box(renderer, depth_test, T_est, T_gt=None, **kw) -> np.ndarray:
    T_gt = box_pose() if T_gt is None else T_gt
    return vsd(depth_test, K_BOX, T_est[:3, :3], T_est[:3, 3], T_gt[:3, :3], T_gt[:3, 3], renderer, "box",
               BOX_DIAMETER, **kw)


def test_depth_to_distance_closed_form():
    K = np.array([[10.0, 0.0, 1.0], [0.0, 20.0, 2.0], [0.0, 0.0, 1.0]])
    depth = np.full((5, 12), 2.0)
    depth[0, 0] = 0.0
    dist = depth_to_distance(depth, K)
    assert dist[2, 1] == pytest.approx(2.0)  # the principal point
    assert dist[2, 11] == pytest.approx(2.0 * np.sqrt(2.0))  # one focal length to the right
    assert dist[0, 0] == 0.0


def test_vsd_identical_pose_is_zero_and_the_box_covers_20x20_pixels(box_renderer):
    depth = render_box(box_renderer, box_pose())
    assert np.count_nonzero(depth) == 400 and np.allclose(depth[depth > 0], 0.5, atol=1e-6)
    e = vsd_box(box_renderer, depth, box_pose())
    assert e.shape == (len(BOP19_VSD_TAUS),)
    np.testing.assert_allclose(e, 0.0)


def test_vsd_depth_shift_beyond_delta(box_renderer):
    depth = render_box(box_renderer, box_pose())
    e = vsd_box(box_renderer, depth, box_pose(dz=0.04))
    # Every overlapping pixel is off by ~0.04 m = 0.267 diameters: cost 1 for tau <= 0.25.
    taus = np.asarray(BOP19_VSD_TAUS)
    np.testing.assert_allclose(e[taus < 0.26], 1.0)
    # For larger tau only the silhouette difference counts: the front face at 0.54 m covers
    # pixels within F * 0.05 / 0.54 = 9.26 px of the principal point: 18 x 18 of the 20 x 20.
    np.testing.assert_allclose(e[taus > 0.26], 1.0 - 18**2 / 20**2)


def test_vsd_half_of_the_visible_surface_off(box_renderer):
    depth = render_box(box_renderer, box_pose())
    # Shifted by half its width at the same depth: 200 px shared, 400 px exclusive -> 400 / 600.
    np.testing.assert_allclose(vsd_box(box_renderer, depth, box_pose(x=HALF)), 2.0 / 3.0)


def test_vsd_visibility_under_occlusion(box_renderer):
    depth = render_box(box_renderer, box_pose())
    occluded = depth.copy()
    occluded[:, :32] = 0.3  # an occluder in front of the left half of the image
    # Identical pose: only the visible right half is compared.
    np.testing.assert_allclose(vsd_box(box_renderer, occluded, box_pose()), 0.0)
    # Shifted right: GT visible 200 px, estimate visible 400 px (all in the free half), shared 200.
    np.testing.assert_allclose(vsd_box(box_renderer, occluded, box_pose(x=HALF)), 0.5)
    # Shifted left, hidden entirely behind the occluder: nothing of the visible GT is explained.
    np.testing.assert_allclose(vsd_box(box_renderer, occluded, box_pose(x=-HALF)), 1.0)
    # Missing test depth (0) counts as visible, so a hole in the measurement changes nothing.
    holed = depth.copy()
    holed[20:30, 20:30] = 0.0
    np.testing.assert_allclose(vsd_box(box_renderer, holed, box_pose(x=HALF)), 2.0 / 3.0)


def test_vsd_truncated_linear_cost_in_metres():
    K = np.array([[50.0, 0.0, 4.5], [0.0, 50.0, 3.5], [0.0, 0.0, 1.0]])
    gt = np.zeros((8, 10))
    gt[2:6, 3:7] = 0.5
    est = np.where(gt > 0, 0.506, 0.0)  # 6 mm behind: within delta, so visible
    taus = [0.004, 0.01]
    e = vsd_from_depths(gt, est, gt, K, diameter=0.2, taus=taus, normalized_by_diameter=False, cost="tlinear")
    v, u = np.nonzero(gt)
    ray = np.sqrt(1.0 + ((u - 4.5) / 50.0) ** 2 + ((v - 3.5) / 50.0) ** 2)
    expected = [np.mean(np.minimum(1.0, 0.006 * ray / tau)) for tau in taus]
    np.testing.assert_allclose(e, expected, rtol=1e-12)
    assert e[0] == pytest.approx(1.0)
    # Step cost with the same geometry: 0.006 m >= 0.004 everywhere, < 0.01 everywhere.
    np.testing.assert_allclose(vsd_from_depths(gt, est, gt, K, 0.2, taus=taus, normalized_by_diameter=False), [1, 0])
    # Nothing rendered and nothing measured: error 1.
    np.testing.assert_allclose(vsd_from_depths(gt, np.zeros_like(gt), np.zeros_like(gt), K, 0.2), 1.0)
    with pytest.raises(ValueError, match="share one"):
        vsd_from_depths(gt, est[:4], gt, K, 0.2)


# ---------------------------------------------------------------------------- recalls


def test_recall_and_average_recalls():
    np.testing.assert_allclose(recall([0.1, 0.2, np.inf], [0.1, 0.25]), [0.0, 2 / 3])
    # MSSD, diameter 0.1 m: thresholds 5..50 mm; 0 passes 10, 27.5 mm passes 5 (30..50), inf none.
    assert ar_mssd([0.0, 0.0275, np.inf], 0.1) == pytest.approx(0.5)
    # MSPD: thresholds 5..50 px at 640 px wide, 10..100 px at 1280.
    assert ar_mspd([0.0, 55.0], 640) == pytest.approx(0.5)
    assert ar_mspd([0.0, 55.0], 1280) == pytest.approx(0.75)
    # VSD: all-zero row correct at all 100 (tau, theta) pairs; 0.27 correct for theta 0.3..0.5.
    assert ar_vsd(np.array([np.zeros(10), np.full(10, 0.27)])) == pytest.approx(0.75)
    scores = bop19_average_recall(np.array([np.zeros(10), np.full(10, 0.27)]), [0.0, 0.0275], [0.0, 55.0], 0.1, 1280)
    assert scores["AR_VSD"] == pytest.approx(0.75)
    assert scores["AR_MSSD"] == pytest.approx(0.75)
    assert scores["AR_MSPD"] == pytest.approx(0.75)
    assert scores["AR"] == pytest.approx(0.75)
    with pytest.raises(ValueError, match="one entry per target"):
        bop19_average_recall(np.zeros((3, 10)), [0.0, 0.0], [0.0, 0.0], 0.1, 640)


def test_bop19_pose_errors_of_the_ground_truth_score_full_recall(box_renderer):
    depth = render_box(box_renderer, box_pose())
    pts = np.array([[sx * HALF, sy * HALF, sz * 0.025] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    T = box_pose()
    err = bop19_pose_errors(depth, K_BOX, T[:3, :3], T[:3, 3], T[:3, :3], T[:3, 3], pts, None, box_renderer, "box",
                            BOX_DIAMETER)
    np.testing.assert_allclose(err["vsd"], 0.0)
    assert err["mssd"] == pytest.approx(0.0, abs=1e-12) and err["mspd"] == pytest.approx(0.0, abs=1e-9)
    scores = bop19_average_recall(err["vsd"][None], [err["mssd"]], [err["mspd"]], BOX_DIAMETER, W)
    assert scores == {"AR_VSD": 1.0, "AR_MSSD": 1.0, "AR_MSPD": 1.0, "AR": 1.0}
