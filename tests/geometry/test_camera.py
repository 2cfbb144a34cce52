"""Pinhole camera helpers and the Blender <-> OpenCV conversions (no bpy needed here)."""

import numpy as np
import pytest

from geometry.camera import (
    backproject,
    blender_to_intrinsics,
    blender_world_to_opencv,
    crop_affine,
    crop_intrinsics,
    depth_to_xyz,
    intrinsics_to_blender,
    look_at,
    opencv_to_blender_world,
    project,
)
from geometry.se3 import invert_T, make_T, random_rotation, transform_points

K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])


def _rigid_check(T):
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_project_closed_form_and_backproject_round_trip():
    pts = np.array([[0.1, -0.2, 2.0], [0.0, 0.0, 1.0], [-0.3, 0.05, 0.5]])
    uv = project(K, pts)
    np.testing.assert_allclose(uv[:, 0], 500.0 * pts[:, 0] / pts[:, 2] + 319.5)
    np.testing.assert_allclose(uv[:, 1], 500.0 * pts[:, 1] / pts[:, 2] + 239.5)
    np.testing.assert_allclose(backproject(K, uv, pts[:, 2]), pts, atol=1e-14)
    # Batched intrinsics: K (B, 3, 3) with points (B, N, 3).
    Kb = np.stack([K, K * [[2.0], [2.0], [1.0]]])
    uvb = project(Kb, np.stack([pts, pts]))
    np.testing.assert_allclose(uvb[0], uv)
    np.testing.assert_allclose(uvb[1], 2.0 * uv)


def test_depth_to_xyz_planar_depth_and_holes():
    depth = np.full((4, 6), 2.0)
    depth[1, 2] = 0.0
    Ks = np.array([[10.0, 0.0, 2.5], [0.0, 20.0, 1.5], [0.0, 0.0, 1.0]])
    xyz = depth_to_xyz(depth, Ks)
    assert xyz.shape == (4, 6, 3)
    np.testing.assert_array_equal(xyz[1, 2], 0.0)
    # Pixel (u, v) = (column 5, row 3): x = (5 - 2.5) * 2 / 10, y = (3 - 1.5) * 2 / 20, z = depth.
    np.testing.assert_allclose(xyz[3, 5], [0.5, 0.15, 2.0])
    mask = depth > 0
    np.testing.assert_allclose(xyz[mask][:, 2], 2.0)
    # Projecting the points back gives each pixel's own centre.
    v, u = np.nonzero(mask)
    np.testing.assert_allclose(project(Ks, xyz[mask]), np.stack([u, v], axis=-1), atol=1e-12)


def test_crop_integer_box_at_scale_one_is_a_pure_shift():
    box = np.array([10.0, 20.0, 110.0, 70.0])  # 100 x 50 box, output 100 x 50: scale 1
    A = crop_affine(box, (100, 50))
    np.testing.assert_allclose(A, [[1.0, 0.0, -10.5], [0.0, 1.0, -20.5], [0.0, 0.0, 1.0]])
    # A box on pixel edges is the array slice img[20:70, 10:110]: shift by whole pixels.
    Kc = crop_intrinsics(K, box - 0.5, (100, 50))
    np.testing.assert_allclose(Kc, K - [[0, 0, 10.0], [0, 0, 20.0], [0, 0, 0]])
    pt = np.array([0.05, -0.02, 1.3])
    np.testing.assert_allclose(project(Kc, pt), project(K, pt) - [10.0, 20.0])


def test_crop_scaled_box_maps_pixel_centres_and_edges():
    box = np.array([100.3, 50.7, 260.3, 130.7])  # 160 x 80 region resized to 64 x 32
    w, h = 64, 32
    Kc = crop_intrinsics(K, box, (w, h))
    # Output pixel (j, i) has its centre at x0 + (j + 0.5) * (x1 - x0) / w in the image.
    j, i = np.meshgrid(np.arange(w), np.arange(h))
    uv_crop = np.stack([j, i], axis=-1).reshape(-1, 2).astype(float)
    pts = backproject(Kc, uv_crop, np.full(len(uv_crop), 1.7))
    uv_img = project(K, pts)
    np.testing.assert_allclose(uv_img[:, 0], box[0] + (uv_crop[:, 0] + 0.5) * 160.0 / w, atol=1e-9)
    np.testing.assert_allclose(uv_img[:, 1], box[1] + (uv_crop[:, 1] + 0.5) * 80.0 / h, atol=1e-9)
    # The box edges are the crop's outer pixel edges.
    A = crop_affine(box, (w, h))
    np.testing.assert_allclose(A @ [box[0], box[1], 1.0], [-0.5, -0.5, 1.0], atol=1e-12)
    np.testing.assert_allclose(A @ [box[2], box[3], 1.0], [w - 0.5, h - 0.5, 1.0], atol=1e-12)
    # Batched K and boxes.
    Kb = crop_intrinsics(np.stack([K, K]), np.stack([box, box - 0.5]), (w, h))
    np.testing.assert_allclose(Kb[0], Kc)
    with pytest.raises(ValueError, match="x1 > x0"):
        crop_affine([10.0, 0.0, 5.0, 10.0], (4, 4))


def test_blender_default_camera_looks_down_minus_z():
    T = blender_world_to_opencv(np.eye(4))  # Blender camera at the origin, unrotated
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0])  # OpenCV z (forward) = Blender -z
    np.testing.assert_allclose(T[:3, 1], [0.0, -1.0, 0.0])  # OpenCV y (down) = Blender -y
    np.testing.assert_allclose(T[:3, 0], [1.0, 0.0, 0.0])
    # A point below the camera's view axis in the world is in front (z > 0) and below centre (y > 0).
    p_cam = transform_points(invert_T(T), [0.0, -0.1, -2.0])
    np.testing.assert_allclose(p_cam, [0.0, 0.1, 2.0])


def test_blender_pose_round_trip_and_scale_rejected():
    rng = np.random.default_rng(0)
    T = make_T(random_rotation(rng), [0.3, -1.0, 2.0])
    M = opencv_to_blender_world(T)
    _rigid_check(M)
    np.testing.assert_allclose(M[:3, 3], T[:3, 3])
    np.testing.assert_allclose(blender_world_to_opencv(M), T, atol=1e-15)
    with pytest.raises(ValueError, match="rigid"):
        blender_world_to_opencv(np.diag([2.0, 2.0, 2.0, 1.0]))


@pytest.mark.parametrize("size", [(64, 48), (48, 64), (640, 480)])
def test_intrinsics_blender_round_trip(size):
    w, h = size
    for cx, cy in [(w / 2 - 0.5, h / 2 - 0.5), (w / 2 + 3.25, h / 2 - 7.0)]:
        Kx = np.array([[600.0, 0.0, cx], [0.0, 600.0, cy], [0.0, 0.0, 1.0]])
        cam = intrinsics_to_blender(Kx, w, h, sensor_width_mm=36.0)
        assert cam["sensor_fit"] == "HORIZONTAL"
        assert cam["lens_mm"] == pytest.approx(600.0 * 36.0 / w)
        kwargs = {k: cam[k] for k in ("lens_mm", "sensor_width_mm", "shift_x", "shift_y", "sensor_fit")}
        np.testing.assert_allclose(blender_to_intrinsics(width=w, height=h, **kwargs), Kx, atol=1e-9)


def test_blender_intrinsics_closed_forms():
    # No shift: principal point at (W/2 - 0.5, H/2 - 0.5); fx = lens / sensor * fitted dimension.
    np.testing.assert_allclose(
        blender_to_intrinsics(50.0, 36.0, 640, 480), [[50 / 36 * 640, 0, 319.5], [0, 50 / 36 * 640, 239.5], [0, 0, 1]]
    )
    # Positive shift_x moves the principal point left, positive shift_y moves it down, in units of the fitted size.
    Ks = blender_to_intrinsics(50.0, 36.0, 640, 480, shift_x=0.1, shift_y=0.1)
    np.testing.assert_allclose(Ks[:2, 2], [319.5 - 64.0, 239.5 + 64.0])
    # AUTO fits the larger dimension; VERTICAL fits sensor_height to the height.
    Ka = blender_to_intrinsics(50.0, 36.0, 480, 640, shift_x=0.1, sensor_fit="AUTO")
    np.testing.assert_allclose([Ka[0, 0], Ka[0, 2]], [50 / 36 * 640, 239.5 - 64.0])
    Kv = blender_to_intrinsics(50.0, 36.0, 640, 480, shift_y=0.1, sensor_fit="VERTICAL", sensor_height_mm=24.0)
    np.testing.assert_allclose([Kv[1, 1], Kv[1, 2]], [50 / 24 * 480, 239.5 + 48.0])
    with pytest.raises(ValueError, match="sensor_height_mm"):
        blender_to_intrinsics(50.0, 36.0, 640, 480, sensor_fit="VERTICAL")


def test_intrinsics_to_blender_rejects_non_square_pixels():
    with pytest.raises(ValueError, match="fx=500.0, fy=510.0"):
        intrinsics_to_blender([[500.0, 0, 320], [0, 510.0, 240], [0, 0, 1]], 640, 480)
    with pytest.raises(ValueError, match="K must be"):
        intrinsics_to_blender([[500.0, 1.0, 320], [0, 500.0, 240], [0, 0, 1]], 640, 480)


def test_look_at_aims_at_target_with_up_up():
    eye, target = np.array([1.0, -2.0, 1.5]), np.array([0.1, 0.2, 0.0])
    T = look_at(eye, target)
    _rigid_check(T)
    np.testing.assert_allclose(T[:3, 3], eye)
    T_cw = invert_T(T)
    dist = np.linalg.norm(target - eye)
    np.testing.assert_allclose(transform_points(T_cw, target), [0.0, 0.0, dist], atol=1e-12)
    # A point straight above the target is straight above the image centre (y < 0, x = 0).
    above = transform_points(T_cw, target + [0.0, 0.0, 0.1])
    assert above[1] < 0.0 and abs(above[0]) < 1e-12
    # Camera x is horizontal (no roll).
    assert abs(T[2, 0]) < 1e-12


def test_look_at_straight_down_and_roll():
    T = look_at([0.0, 0.0, 2.0], [0.0, 0.0, 0.0])
    _rigid_check(T)
    np.testing.assert_allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)  # x = +x, y = -y, z = -z
    T = look_at([0.0, 0.0, -2.0], [0.0, 0.0, 0.0])  # straight up, also parallel to up
    _rigid_check(T)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, 1.0])
    # Roll +90 deg: a point right of centre moves above centre (scene turns counter-clockwise).
    eye, target = np.array([2.0, 0.0, 0.0]), np.zeros(3)
    right = transform_points(invert_T(look_at(eye, target)), [0.0, 0.1, 0.0])
    assert right[0] > 0.0 and abs(right[1]) < 1e-12
    rolled = transform_points(invert_T(look_at(eye, target, roll=np.pi / 2)), [0.0, 0.1, 0.0])
    np.testing.assert_allclose(rolled, [0.0, -right[0], right[2]], atol=1e-12)
    with pytest.raises(ValueError, match="up must be"):
        look_at([1.0, 0.0, 0.0], [0.0, 0.0, 0.0], up=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="coincide"):
        look_at([1.0, 1.0, 1.0], [1.0, 1.0, 1.0])
