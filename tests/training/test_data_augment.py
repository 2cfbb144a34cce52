"""Observed-crop augmentations: identities, geometry of depth noise and occluders, determinism."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from training.data.augment import AugmentSpec, augment_crops
from geometry.camera import crop_intrinsics
from posenet.crops import depth_to_xyz_map, warp_crops

S = 32
K_FULL = np.array([[300.0, 0, 63.5], [0, 300.0, 47.5], [0, 0, 1]])
OFF = dict(color_p=0.0, blur_p=0.0, depth_noise_p=0.0, depth_dropout_p=0.0, occlusion_p=0.0)


def _crops(n=4):
    depth = torch.full((96, 128), 0.7)
    boxes = np.array([[10.0 + 5 * i, 10.0, 74.0 + 5 * i, 74.0] for i in range(n)])
    xyz = warp_crops(depth_to_xyz_map(depth, K_FULL), boxes, S, "nearest")
    rgb = torch.rand(n, 3, S, S, generator=torch.Generator().manual_seed(0))
    return rgb, xyz, crop_intrinsics(K_FULL, boxes, (S, S))


def test_disabled_or_zero_probability_is_identity():
    rgb, xyz, Kc = _crops()
    for spec in (AugmentSpec(enabled=False), AugmentSpec(**OFF)):
        r, x = augment_crops(rgb, xyz, Kc, spec, np.random.default_rng(0))
        assert torch.equal(r, rgb) and torch.equal(x, xyz)


def test_zero_width_colour_jitter_is_identity_and_jitter_changes_colour():
    rgb, xyz, Kc = _crops()
    spec = AugmentSpec(**{**OFF, "color_p": 1.0, "brightness": 0.0, "contrast": 0.0, "saturation": 0.0, "hue": 0.0})
    r, _ = augment_crops(rgb, xyz, Kc, spec, np.random.default_rng(0))
    torch.testing.assert_close(r, rgb, atol=1e-5, rtol=0)
    r2, x2 = augment_crops(rgb, xyz, Kc, AugmentSpec(**{**OFF, "color_p": 1.0}), np.random.default_rng(0))
    assert (r2 - rgb).abs().mean() > 1e-3 and torch.equal(x2, xyz) and r2.min() >= 0 and r2.max() <= 1


def test_depth_noise_moves_points_along_their_rays():
    rgb, xyz, Kc = _crops()
    spec = AugmentSpec(**{**OFF, "depth_noise_p": 1.0, "depth_noise_sigma": 0.01})
    _, x = augment_crops(rgb, xyz, Kc, spec, np.random.default_rng(1))
    valid = xyz[:, 2] > 0
    ratio = x / torch.where(valid, xyz[:, 2], torch.ones_like(xyz[:, 2]))[:, None]
    ray = xyz / torch.where(valid, xyz[:, 2], torch.ones_like(xyz[:, 2]))[:, None]
    torch.testing.assert_close((ratio / ratio[:, 2:3])[valid[:, None].expand_as(x)],
                               (ray / ray[:, 2:3])[valid[:, None].expand_as(x)], atol=1e-5, rtol=0)
    dz = (x[:, 2] - xyz[:, 2])[valid]
    assert float(dz.std()) == pytest.approx(0.01, rel=0.1)


def test_dropout_fraction_and_occluders_lie_in_front():
    rgb, xyz, Kc = _crops(8)
    spec = AugmentSpec(**{**OFF, "depth_dropout_p": 1.0, "depth_dropout_fraction": (0.3, 0.3)})
    _, x = augment_crops(rgb, xyz, Kc, spec, np.random.default_rng(2))
    assert float((x[:, 2] == 0).float().mean()) == pytest.approx(0.3, abs=0.03)
    spec = AugmentSpec(**{**OFF, "occlusion_p": 1.0, "occlusion_max_patches": 1, "occlusion_size": (0.25, 0.5)})
    r, x = augment_crops(rgb, xyz, Kc, spec, np.random.default_rng(3))
    changed = (x - xyz).abs().sum(1) > 0
    assert changed.any(dim=(1, 2)).all()
    z = x[:, 2][changed]
    assert float(z.max()) <= 0.9 * 0.7 + 1e-6 and float(z.min()) >= 0.6 * 0.7 - 1e-6
    # Occluder points are on the rays of their pixels: they project back where they are.
    for i in range(8):
        v, u = torch.nonzero(changed[i], as_tuple=True)
        p = torch.as_tensor(Kc[i], dtype=torch.float32) @ x[i][:, v, u]
        torch.testing.assert_close(p[0] / p[2], u.float(), atol=1e-3, rtol=0)
        torch.testing.assert_close(p[1] / p[2], v.float(), atol=1e-3, rtol=0)


def test_same_seed_same_augmentation():
    rgb, xyz, Kc = _crops()
    a = augment_crops(rgb, xyz, Kc, AugmentSpec(), np.random.default_rng(7))
    b = augment_crops(rgb, xyz, Kc, AugmentSpec(), np.random.default_rng(7))
    assert all(torch.equal(p, q) for p, q in zip(a, b))


def test_bad_probability_is_rejected():
    with pytest.raises(ValueError, match="blur_p"):
        AugmentSpec(blur_p=1.5)
