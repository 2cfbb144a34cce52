"""Rotation sampling, farthest-point selection and symmetry-aware clustering."""

import numpy as np
import pytest

from geometry.camera import project
from geometry.rotations import (
    cluster_rotations,
    farthest_rotation_selection,
    fibonacci_sphere,
    icosphere_vertices,
    symmetric_distance,
    view_directions,
    viewpoint_rotations,
)
from geometry.se3 import geodesic_distance, make_T, random_rotation, rotation_about_axis, transform_points


def _min_pairwise_angle(v):
    cos = np.clip(v @ v.T, -1.0, 1.0)
    np.fill_diagonal(cos, -1.0)
    return np.arccos(cos.max())


def _about_z(deg):
    return rotation_about_axis(np.array([0.0, 0.0, 1.0]), np.deg2rad(np.asarray(deg, dtype=float)))


def test_icosphere_counts_unit_and_min_angle():
    for s, n in [(0, 12), (1, 42), (2, 162)]:
        v = icosphere_vertices(s)
        assert v.shape == (n, 3)
        np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-15)
    # Icosahedron edges subtend arccos(1/sqrt(5)); one subdivision adds edge midpoints, and the
    # closest pair is a vertex and the midpoint of one of its edges: half that angle.
    assert _min_pairwise_angle(icosphere_vertices(0)) == pytest.approx(np.arccos(1 / np.sqrt(5)), abs=1e-12)
    assert _min_pairwise_angle(icosphere_vertices(1)) == pytest.approx(0.5 * np.arccos(1 / np.sqrt(5)), abs=1e-12)
    # No duplicates and centred on the origin.
    np.testing.assert_allclose(icosphere_vertices(1).sum(axis=0), 0.0, atol=1e-12)


def test_view_directions_icosphere_or_fibonacci():
    np.testing.assert_array_equal(view_directions(42), icosphere_vertices(1))
    d = view_directions(100)
    np.testing.assert_array_equal(d, fibonacci_sphere(100))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=0.02)
    assert _min_pairwise_angle(d) > 0.5 * np.sqrt(4 * np.pi / 100)  # spread, no clumps


@pytest.mark.parametrize("n_views", [42, 30])
def test_viewpoint_rotations_are_rotations_looking_at_the_object(n_views):
    n_inplane = 12
    R = viewpoint_rotations(n_views, n_inplane)
    assert R.shape == (n_views * n_inplane, 3, 3)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    d = np.repeat(view_directions(n_views), n_inplane, axis=0)
    # Row 2 of R_cam_obj is the camera z axis in the object frame: from the camera (at r*d) to the origin.
    np.testing.assert_allclose(R[:, 2, :], -d, atol=1e-12)
    # With t = (0, 0, r) the camera centre is at r*d in the object frame and the origin projects to (cx, cy).
    r = 0.7
    T = make_T(R, np.array([0.0, 0.0, r]))
    centre_obj = -np.einsum("nji,j->ni", R, np.array([0.0, 0.0, r]))
    np.testing.assert_allclose(centre_obj, r * d, atol=1e-12)
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    uv = project(K, transform_points(T, np.zeros((1, 3)))[:, 0])
    np.testing.assert_allclose(uv, np.broadcast_to([31.5, 23.5], uv.shape), atol=1e-12)
    # In-plane angles of one view are 2 pi k / n about the camera z axis.
    rel = R[1:n_inplane] @ R[0].T
    np.testing.assert_allclose(rel[:, 2], np.broadcast_to([0.0, 0.0, 1.0], (n_inplane - 1, 3)), atol=1e-12)
    np.testing.assert_allclose(geodesic_distance(R[0], R[1]), 2 * np.pi / n_inplane, atol=1e-12)


def test_viewpoint_rotations_cover_so3():
    R = viewpoint_rotations(42, 12)
    rng = np.random.default_rng(0)
    probe = random_rotation(rng, 200)
    nearest = geodesic_distance(probe[:, None], R[None]).min(axis=1)
    assert nearest.max() < np.deg2rad(30.0)


def test_fps_on_rotations_about_z_picks_0_then_180():
    R = _about_z(np.arange(0, 360, 10))
    idx = farthest_rotation_selection(R, 4)
    assert idx[:2].tolist() == [0, 18]
    assert sorted(idx[2:].tolist()) == [9, 27]  # then 90 and 270
    assert len(set(farthest_rotation_selection(R, 36).tolist())) == 36
    assert farthest_rotation_selection(R, 2, start=5).tolist() == [5, 23]


def test_fps_with_180_symmetry_treats_0_and_180_as_equal():
    R = _about_z(np.arange(0, 360, 10))
    idx = farthest_rotation_selection(R, 2, symmetries=[_about_z(180.0)])
    assert idx.tolist() == [0, 9]  # 90 deg is now the farthest from 0 (180 is a duplicate)


def test_cluster_rotations_halves_a_set_with_exact_180_symmetry():
    rng = np.random.default_rng(1)
    S = rotation_about_axis([0.0, 1.0, 0.0], np.pi)
    base = random_rotation(rng, 10)
    R = np.concatenate([base, base @ S])
    assert len(cluster_rotations(R, np.deg2rad(1.0))) == 20
    kept = cluster_rotations(R, np.deg2rad(1.0), symmetries=[np.eye(3), S])
    assert kept.tolist() == list(range(10))
    # Threshold semantics: neighbours 10 deg apart survive a 5 deg threshold, not a 15 deg one.
    Rz = _about_z([0.0, 10.0, 20.0, 30.0])
    assert cluster_rotations(Rz, np.deg2rad(5.0)).tolist() == [0, 1, 2, 3]
    assert cluster_rotations(Rz, np.deg2rad(15.0)).tolist() == [0, 2]


def test_symmetric_distance_is_min_over_equivalents():
    S = _about_z(120.0)
    R1 = _about_z(0.0)
    R2 = _about_z(130.0)
    assert symmetric_distance(R1, R2) == pytest.approx(np.deg2rad(130.0))
    assert symmetric_distance(R1, R2, [S, S @ S]) == pytest.approx(np.deg2rad(10.0))
    with pytest.raises(ValueError, match="3x3"):
        symmetric_distance(R1, R2, [np.eye(4)])
