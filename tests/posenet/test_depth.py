"""Depth erosion and bilateral filtering on synthetic depth maps."""
from __future__ import annotations

import numpy as np
import torch

from posenet.depth import bilateral_filter_depth, erode_depth


def _step(h=40, w=60, near=0.5, far=0.9):
    d = torch.full((h, w), far)
    d[:, : w // 2] = near
    return d


def test_erosion_drops_isolated_points_and_keeps_flat_regions():
    d = torch.zeros(30, 30)
    d[5:25, 5:25] = 0.7  # a flat patch
    d[2, 2] = 0.7  # an isolated flying pixel
    out = erode_depth(d, radius=2, diff_thresh=0.001, ratio_thresh=0.8)
    assert out[2, 2] == 0
    torch.testing.assert_close(out[7:23, 7:23], d[7:23, 7:23])  # interior untouched
    assert out[5, 5] > 0  # a corner pixel sees 9/25 valid: 64% bad <= 80%, kept
    assert (out[d == 0] == 0).all()


def test_erosion_threshold_counts_window_fraction():
    d = torch.full((11, 11), 0.5)
    d[5, 5] = 0.6  # differs from all 24 neighbours: 24/25 = 96% bad
    assert erode_depth(d, ratio_thresh=0.8)[5, 5] == 0
    assert erode_depth(d, ratio_thresh=0.97)[5, 5] == 0.6


def test_bilateral_keeps_planes_and_edges_and_reduces_noise():
    flat = torch.full((20, 20), 0.8)
    torch.testing.assert_close(bilateral_filter_depth(flat), flat)
    step = _step()
    out = bilateral_filter_depth(step, sigma_range=0.01)
    torch.testing.assert_close(out, step, atol=1e-6, rtol=0)  # 0.4 m step: no mixing across it
    g = torch.Generator().manual_seed(0)
    noisy = 0.8 + 0.002 * torch.randn(60, 60, generator=g)
    smooth = bilateral_filter_depth(noisy, radius=2, sigma_spatial=2.0, sigma_range=0.01)
    assert smooth[5:-5, 5:-5].std() < 0.4 * noisy[5:-5, 5:-5].std()
    assert abs(float(smooth.mean()) - 0.8) < 1e-3


def test_bilateral_ignores_invalid_neighbours_and_batches():
    d = torch.full((2, 9, 9), 0.6)
    d[:, ::2, ::2] = 0.0
    out = bilateral_filter_depth(d)
    assert (out[d == 0] == 0).all()
    torch.testing.assert_close(out[d > 0], d[d > 0])  # zeros never pull the average down
    np.testing.assert_allclose(out[0].numpy(), bilateral_filter_depth(d[0]).numpy())


def test_erosion_does_not_count_outside_the_image():
    d = torch.full((10, 10), 0.5)
    d[0, 0] = 0.52  # corner pixel: 8 in-image neighbours (of 9 window positions), all 2 cm off
    assert erode_depth(d, radius=2, diff_thresh=0.01, ratio_thresh=0.8)[0, 0] == 0  # 8/9 bad
    assert erode_depth(d, radius=2, diff_thresh=0.01, ratio_thresh=0.9)[0, 0] == 0.52
