"""SO(3)/SE(3) helpers against closed forms."""

import numpy as np
import pytest

from geometry.se3 import (
    geodesic_distance,
    invert_T,
    make_T,
    orthonormalize,
    perturb_rotation,
    random_rotation,
    rotation_about_axis,
    skew,
    so3_exp,
    so3_log,
    transform_points,
)

RZ90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def test_skew_is_cross_product():
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((2, 5, 3))
    np.testing.assert_allclose((skew(a) @ b[..., None])[..., 0], np.cross(a, b), atol=1e-14)


def test_exp_90_deg_about_z():
    np.testing.assert_allclose(so3_exp([0.0, 0.0, np.pi / 2]), RZ90, atol=1e-15)
    np.testing.assert_allclose(rotation_about_axis([0.0, 0.0, 5.0], np.pi / 2), RZ90, atol=1e-15)
    np.testing.assert_allclose(so3_log(RZ90), [0.0, 0.0, np.pi / 2], atol=1e-15)


def test_exp_matches_rodrigues_closed_form_and_is_stable_near_zero():
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    K = skew(axis)
    for theta in [0.0, 1e-12, 1e-7, 1e-5, 1e-4, 3e-4, 0.3, 2.0, np.pi]:
        expect = np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K
        np.testing.assert_allclose(so3_exp(axis * theta), expect, atol=1e-15)


def test_log_of_exp_round_trip_including_near_pi():
    rng = np.random.default_rng(1)
    axes = rng.standard_normal((7, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.array([0.0, 1e-10, 1e-6, 1e-4, 0.5, np.pi / 2, 2.5, np.pi - 1e-3, np.pi - 1e-6, np.pi - 1e-9])
    w = axes[:, None, :] * angles[None, :, None]  # (7, 10, 3): batched
    np.testing.assert_allclose(so3_log(so3_exp(w)), w, atol=1e-9)


def test_log_at_exactly_pi_gives_a_valid_rotation_vector():
    for axis in np.eye(3).tolist() + [[1.0, 1.0, 0.0], [-1.0, 2.0, 3.0]]:
        axis = np.asarray(axis) / np.linalg.norm(axis)
        R = so3_exp(axis * np.pi)
        w = so3_log(R)
        assert np.linalg.norm(w) == pytest.approx(np.pi, abs=1e-12)
        assert abs(abs(w @ axis) - np.pi) < 1e-9  # the same axis up to sign
        np.testing.assert_allclose(so3_exp(w), R, atol=1e-12)


def test_geodesic_distance_of_known_pairs():
    rng = np.random.default_rng(2)
    R = random_rotation(rng)
    assert geodesic_distance(R, R) == pytest.approx(0.0, abs=1e-15)
    assert geodesic_distance(np.eye(3), RZ90) == pytest.approx(np.pi / 2, abs=1e-15)
    for theta in [1e-9, 1e-5, 0.7, np.pi - 1e-7, np.pi]:
        d = geodesic_distance(R, R @ rotation_about_axis([0.3, -1.0, 2.0], theta))
        assert d == pytest.approx(theta, abs=1e-12)
    # Batched and symmetric.
    Rs = random_rotation(rng, 6)
    np.testing.assert_allclose(geodesic_distance(Rs[:, None], Rs[None]), geodesic_distance(Rs[None], Rs[:, None]),
                               atol=1e-12)


def test_random_rotations_are_rotations_and_uniform():
    rng = np.random.default_rng(3)
    R = random_rotation(rng, 20000)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # Haar measure: E[R] = 0 and the angle density is (1 - cos t) / pi, so E[cos t] = -1/2.
    np.testing.assert_allclose(R.mean(axis=0), np.zeros((3, 3)), atol=0.02)
    angle = geodesic_distance(np.eye(3), R)
    assert np.cos(angle).mean() == pytest.approx(-0.5, abs=0.02)
    assert random_rotation(rng).shape == (3, 3)
    assert random_rotation(rng, (np.int64(2), 3)).shape == (2, 3, 3, 3)


def test_perturb_rotation_angle_bound_and_distribution():
    rng = np.random.default_rng(4)
    R = random_rotation(rng, 4000)
    max_angle = np.deg2rad(20.0)
    Rp = perturb_rotation(R, max_angle, rng)
    angle = geodesic_distance(R, Rp)
    assert angle.max() <= max_angle + 1e-12
    assert angle.mean() == pytest.approx(max_angle / 2, rel=0.05)  # uniform on [0, max]
    # Left multiplication: the perturbation axis is spread over the sphere in the target frame.
    axes = so3_log(Rp @ np.swapaxes(R, -1, -2))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.abs(axes).mean(axis=0), [0.5, 0.5, 0.5], atol=0.03)
    # A single rotation, and the same draws from the same seed.
    one = perturb_rotation(np.eye(3), 0.1, np.random.default_rng(7))
    assert one.shape == (3, 3) and geodesic_distance(np.eye(3), one) <= 0.1
    np.testing.assert_array_equal(one, perturb_rotation(np.eye(3), 0.1, np.random.default_rng(7)))


def test_make_invert_transform_points():
    rng = np.random.default_rng(5)
    R = random_rotation(rng, 3)
    t = rng.standard_normal((3, 3))
    T = make_T(R, t)
    np.testing.assert_allclose(invert_T(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-14)
    np.testing.assert_allclose(T @ invert_T(T), np.broadcast_to(np.eye(4), T.shape), atol=1e-14)
    pts = rng.standard_normal((3, 10, 3))
    out = transform_points(T, pts)
    expect = np.einsum("bij,bnj->bni", R, pts) + t[:, None, :]
    np.testing.assert_allclose(out, expect, atol=1e-14)
    np.testing.assert_allclose(transform_points(invert_T(T), out), pts, atol=1e-13)
    # One pose on many points, and a single point.
    T0 = make_T(RZ90, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(transform_points(T0, [[1.0, 0.0, 0.0]]), [[1.0, 3.0, 3.0]], atol=1e-15)
    np.testing.assert_allclose(transform_points(T0, [1.0, 0.0, 0.0]), [1.0, 3.0, 3.0], atol=1e-15)


def test_orthonormalize_projects_to_nearest_rotation():
    rng = np.random.default_rng(6)
    R = random_rotation(rng, 5)
    noisy = R + 1e-3 * rng.standard_normal(R.shape)
    Ro = orthonormalize(noisy)
    np.testing.assert_allclose(Ro @ np.swapaxes(Ro, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Ro), 1.0, atol=1e-12)
    assert np.all(geodesic_distance(Ro, R) < 5e-3)
    np.testing.assert_allclose(orthonormalize(R), R, atol=1e-12)
    # A scaled rotation (a scale folded into R) comes back as the rotation; a reflection gets det +1.
    np.testing.assert_allclose(orthonormalize(3.0 * RZ90), RZ90, atol=1e-12)
    assert np.linalg.det(orthonormalize(np.diag([1.0, 1.0, -1.0]))) == pytest.approx(1.0)


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="so3_exp: rotvec"):
        so3_exp(np.zeros(4))
    with pytest.raises(ValueError, match="zero-length axis"):
        rotation_about_axis([0.0, 0.0, 0.0], 1.0)
