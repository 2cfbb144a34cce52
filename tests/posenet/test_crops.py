"""Crop windows, image crops and normalised xyz: closed forms and render/crop alignment."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from geometry.camera import depth_to_xyz, project
from geometry.render import MeshRenderer
from geometry.se3 import make_T, random_rotation
from geometry.camera import crop_intrinsics
from posenet.crops import crop_boxes, crop_windows, depth_to_xyz_map, inverse_K, normalize_xyz, warp_crops

K = np.array([[500.0, 0.0, 159.5], [0.0, 500.0, 119.5], [0.0, 0.0, 1.0]])
W, H = 320, 240


def test_window_centres_projected_translation_and_scales_with_diameter():
    rng = np.random.default_rng(0)
    t = np.stack([rng.uniform(-0.1, 0.1, 20), rng.uniform(-0.08, 0.08, 20), rng.uniform(0.3, 1.2, 20)], 1)
    d = rng.uniform(0.05, 0.3, 20)
    boxes, Kc = crop_windows(t, K, d, 1.2, 160)
    np.testing.assert_array_equal(boxes, crop_boxes(t, K, d, 1.2))
    np.testing.assert_array_equal(Kc, crop_intrinsics(np.broadcast_to(K, (20, 3, 3)), boxes, (160, 160)))
    uv = project(Kc, t[:, None, :])[:, 0]
    np.testing.assert_allclose(uv, 79.5, atol=1e-9)  # crop centre in pixel-centre coordinates
    side = boxes[:, 2] - boxes[:, 0]
    np.testing.assert_allclose(side, 1.2 * d * 500.0 / t[:, 2])
    np.testing.assert_allclose(boxes[:, 3] - boxes[:, 1], side)
    # The crop's focal length: 160 px span 1.2 diameters at the object's depth.
    np.testing.assert_allclose(Kc[:, 0, 0] * 1.2 * d / t[:, 2], 160.0)


def test_window_needs_positive_depth():
    with pytest.raises(ValueError, match="t_z > 0"):
        crop_boxes([[0, 0, -0.1]], K, [0.1], 1.2)


def test_unit_scale_crop_is_an_exact_slice():
    img = torch.rand(3, H, W)
    r0, c0, n = 37, 101, 64
    box = [c0 - 0.5, r0 - 0.5, c0 + n - 0.5, r0 + n - 0.5]
    for mode in ("bilinear", "nearest"):
        out = warp_crops(img, [box], n, mode)[0]
        torch.testing.assert_close(out, img[:, r0:r0 + n, c0:c0 + n], atol=1e-4, rtol=0)  # float32 grid round-off
    outside = warp_crops(img, [[-100.0, -100.0, -20.0, -20.0]], 16, "nearest")
    assert not outside.any()


def test_unit_scale_window_render_is_the_slice_of_the_full_render():
    """Pixel for pixel: a scale-1 window renders exactly what the full image has in that slice."""
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    r = MeshRenderer("cpu")
    r.add_mesh(0, mesh.vertices, mesh.faces)
    T = make_T(random_rotation(np.random.default_rng(3)), [0.02, 0.01, 0.5])
    n, r0, c0 = 96, 70, 120
    box = np.array([[c0 - 0.5, r0 - 0.5, c0 + n - 0.5, r0 + n - 0.5]])
    full = r.render([0], T[None], K, W, H, outputs=("mask", "xyz"))
    win = r.render([0], T[None], crop_intrinsics(K, box, (n, n)), n, n, outputs=("mask", "xyz"))
    assert win["mask"][0].sum() > 1000
    np.testing.assert_array_equal(win["mask"][0], full["mask"][0, r0:r0 + n, c0:c0 + n])
    np.testing.assert_allclose(win["xyz"][0], full["xyz"][0, r0:r0 + n, c0:c0 + n], atol=1e-6)
    cropped = warp_crops(torch.as_tensor(full["xyz"][0]).permute(2, 0, 1), box, n, "nearest")[0]
    np.testing.assert_allclose(cropped.permute(1, 2, 0).numpy(), win["xyz"][0], atol=1e-5)


def test_render_in_window_matches_crop_of_full_render():
    """The same window drives the render (K_crop) and the image crop: masks align pixel for pixel."""
    rng = np.random.default_rng(1)
    mesh = trimesh.creation.box((0.08, 0.05, 0.03))
    r = MeshRenderer("cpu")
    r.add_mesh(0, mesh.vertices, mesh.faces)
    T = make_T(random_rotation(rng), [0.03, -0.02, 0.6])
    diam = float(np.linalg.norm([0.08, 0.05, 0.03]))
    side = 80  # window side so that the crop is an integer 2x upsampling, sampled at pixel centres
    box = crop_boxes(T[None, :3, 3], K, [diam], 1.2)[0]
    box = np.array([box[0], box[1], box[0] + side / 2, box[1] + side / 2])  # 40 px window -> 80 px crop
    full = r.render([0], T[None], K, W, H, outputs=("mask", "xyz"))
    crop = r.render([0], T[None], crop_intrinsics(K, box[None], (side, side)), side, side, outputs=("mask", "xyz"))
    # Nearest-neighbour crop of the full render vs the window render: equal up to silhouette-edge pixels.
    m_full = warp_crops(torch.as_tensor(full["mask"][0], dtype=torch.float32)[None], box[None], side, "nearest")[0, 0]
    m_crop = torch.as_tensor(crop["mask"][0], dtype=torch.float32)
    iou = (m_full * m_crop).sum() / ((m_full + m_crop) > 0).sum()
    assert iou > 0.93 and m_crop.sum() > 500
    # Bilinear at an integer upscale: crop pixel j samples the full image at x0 + (j + 0.5) / 2.
    x_full = warp_crops(torch.as_tensor(full["xyz"][0]).permute(2, 0, 1), box[None], side, "nearest")[0]
    both = (m_full > 0) & (m_crop > 0)
    err = (x_full - torch.as_tensor(crop["xyz"][0]).permute(2, 0, 1)).norm(dim=0)[both]
    assert float(err.median()) < 2e-3  # neighbouring surface points, under half a full-image pixel apart


def test_depth_to_xyz_map_matches_geometry():
    rng = np.random.default_rng(2)
    depth = rng.uniform(0.4, 1.5, (H, W)).astype(np.float32)
    depth[rng.random((H, W)) < 0.1] = 0.0
    got = depth_to_xyz_map(torch.as_tensor(depth), K).permute(1, 2, 0).numpy()
    np.testing.assert_allclose(got, depth_to_xyz(depth, K), atol=1e-5)


def test_inverse_K():
    Kb = np.array([[[450.0, 0.2, 63.5], [0, 470.0, 47.5], [0, 0, 1]], K])
    np.testing.assert_allclose(inverse_K(Kb) @ Kb, np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-14)


def test_normalize_xyz_closed_form_and_zeroing():
    xyz = torch.zeros(1, 3, 2, 3)
    t = torch.tensor([[0.1, 0.0, 1.0]])
    r = torch.tensor([0.05])
    pts = [[0.1, 0.0, 1.0], [0.12, 0.01, 0.98], [0.1, 0.0, 1.0 + 0.1], [0.1 + 0.0999, 0.0, 1.0], [0, 0, 0],
           [0.1, 0.0, 1.0 - 0.05]]
    for k, p in enumerate(pts):
        xyz[0, :, k // 3, k % 3] = torch.tensor(p)
    out = normalize_xyz(xyz, t, r)[0].permute(1, 2, 0).reshape(6, 3)
    want = torch.tensor([[0, 0, 0], [0.4, 0.2, -0.4], [0, 0, 0], [1.998, 0, 0], [0, 0, 0], [0, 0, -1.0]])
    # pts[2] is exactly 2 radii away (|.| >= 2: zeroed); pts[4] is invalid (z = 0).
    torch.testing.assert_close(out, want, atol=1e-5, rtol=0)
