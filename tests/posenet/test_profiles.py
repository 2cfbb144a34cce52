"""The preprocessing profiles (posenet.profiles), piece by piece against closed forms: the foundationpose profile's
crop window, xyz zeroing, depth-filter rules and render shading, next to ours (fpsynth)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from posenet.crops import WindowRule, XyzRule, crop_boxes, normalize_xyz
from posenet.depth import DepthFilterSpec, bilateral_filter_depth, erode_depth
from posenet.profiles import PROFILES
from posenet.render import make_backend, render_inputs
from posenet.render.shading import Shading

FP = PROFILES["foundationpose"]


def test_foundationpose_profile_holds_the_released_settings():
    assert (FP.n_views, FP.n_inplane, FP.iterations, FP.track_iterations) == (42, 6, 5, 2)
    assert (FP.refine_crop_ratio, FP.rank_crop_ratio, FP.recenter_mesh) == (1.2, 1.1, True)
    assert FP.xyz_rule("refiner") == XyzRule(2.0, True, 0.001) and FP.xyz_rule("ranker") == XyzRule(2.0, True, 0.1)
    assert FP.depth.erode_diff_thresh == 0.001 and FP.depth.bilateral_mean_gate == 0.01
    assert PROFILES["fpsynth"].xyz_rule("ranker") == XyzRule()  # ours: whole pixels, no near limit


def test_crop_window_max_focal_and_integer_edges():
    K = np.array([[500.0, 0.0, 320.0], [0.0, 450.0, 240.0], [0.0, 0.0, 1.0]])
    t, d, ratio = np.array([[0.0312, -0.0207, 0.6]]), 0.1, 1.2
    u, v = 500 * 0.0312 / 0.6 + 320, 450 * -0.0207 / 0.6 + 240  # 346.0, 224.475
    half_fp, half_ours = ratio * d / 2 * 500 / 0.6, ratio * d / 2 * 475 / 0.6  # 50.0 and 47.5 px
    ours = crop_boxes(t, K, d, ratio)[0]
    np.testing.assert_allclose(ours, [u - half_ours, v - half_ours, u + half_ours, v + half_ours], atol=1e-9)
    released = crop_boxes(t, K, d, ratio, WindowRule("max", integer_edges=True))[0]
    np.testing.assert_array_equal(released, np.round([u - half_fp, v - half_fp, u + half_fp, v + half_fp]))
    assert released.tolist() == [296.0, 174.0, 396.0, 274.0]
    with pytest.raises(ValueError, match="focal"):
        WindowRule("median")


def test_xyz_zeroing_per_component_and_near_limit():
    # 4 pixels, camera-frame points (m); hypothesis at (0, 0, 0.5), radius 0.1 -> normalised = (p - t) / 0.1.
    pts = torch.tensor([[0.05, 0.0, 0.5], [0.25, 0.05, 0.5], [0.0, 0.0, 0.05], [0.0, 0.0, 0.0]]).T.reshape(1, 3, 2, 2)
    t, r = torch.tensor([[0.0, 0.0, 0.5]]), torch.tensor([0.1])
    ours = normalize_xyz(pts, t, r)  # whole pixel zeroed when any |component| >= 2
    theirs = XyzRule(2.0, per_component=True, min_depth=0.1).apply(pts, t, r)
    flat = lambda x: x.reshape(3, 4).T  # noqa: E731  (pixel, component)
    torch.testing.assert_close(flat(ours)[0], torch.tensor([0.5, 0.0, 0.0]))
    torch.testing.assert_close(flat(ours)[1], torch.zeros(3))  # x = 2.5 radii: the whole pixel goes
    torch.testing.assert_close(flat(theirs)[1], torch.tensor([0.0, 0.5, 0.0]))  # only x goes
    torch.testing.assert_close(flat(ours)[2], torch.tensor([0.0, 0.0, 0.0]))  # z = -4.5 radii: beyond the clip
    torch.testing.assert_close(flat(theirs)[2], torch.zeros(3))  # 5 cm from the camera: nearer than 0.1 m
    near = XyzRule(10.0, per_component=True, min_depth=0.1).apply(pts, t, r)
    assert flat(near)[2].abs().sum() == 0 and flat(normalize_xyz(pts, t, r, clip=10.0))[2, 2] == pytest.approx(-4.5)
    assert flat(theirs)[3].abs().sum() == 0  # no point at all


def test_erosion_threshold_and_near_limit():
    # A speck 1.5 mm in front of a flat surface: ours (5 mm) keeps it; the released 1 mm rule drops it (24 of its
    # 25 window pixels differ by more than 1 mm, over the 0.8 ratio) and keeps the flat surface.
    d = torch.full((9, 9), 0.6)
    d[4, 4] = 0.6015
    assert erode_depth(d, 2, 0.005)[4, 4] == pytest.approx(0.6015)
    assert erode_depth(d, 2, 0.001)[4, 4] == 0.0
    assert erode_depth(d, 2, 0.001)[0, 0] == pytest.approx(0.6)
    # Depth under the released 1 mm near limit counts as invalid: out as 0, and as a bad neighbour.
    tiny = torch.full((5, 5), 0.0005)
    tiny[:, :2] = 0.6
    assert erode_depth(tiny, 1, 0.005)[2, 3] == pytest.approx(0.0005)
    assert erode_depth(tiny, 1, 0.005, min_depth=0.001)[2, 3] == 0.0


def test_bilateral_neighbour_rules():
    # 3 x 3 window (radius 1). Centre 0.600, an outlier 0.650 at a corner, the rest 0.601 (6 px) and a hole.
    d = torch.tensor([[0.650, 0.601, 0.601], [0.601, 0.600, 0.601], [0.000, 0.601, 0.601]])
    sd, big = 1.0, 1.0e5
    w = lambda dy, dx: math.exp(-(dy * dy + dx * dx) / (2 * sd * sd))  # noqa: E731
    # Released: valid-mean of the window = (0.65 + 0.6 + 6 * 0.601) / 8 = 0.606875; neighbours within 1 cm of it:
    # all but 0.650, spatial weights only (range sigma 100 km).
    num = w(0, 0) * 0.600 + sum(w(dy, dx) * 0.601 for dy, dx in [(-1, 0), (-1, 1), (0, -1), (0, 1), (1, 0), (1, 1)])
    den = w(0, 0) + sum(w(dy, dx) for dy, dx in [(-1, 0), (-1, 1), (0, -1), (0, 1), (1, 0), (1, 1)])
    got = bilateral_filter_depth(d, 1, sd, big, min_depth=0.001, mean_gate=0.01, fill=True)
    assert float(got[1, 1]) == pytest.approx(num / den, abs=1e-7)
    # Ours: every valid neighbour, the range term keeps the outlier out (sigma 1 cm: weight e^-50).
    ours = bilateral_filter_depth(d, 1, sd, 0.01)
    assert 0.600 < float(ours[1, 1]) < 0.601
    # The hole: ours keeps it 0; the released rule fills it from its valid neighbours within 1 cm of their mean.
    assert float(ours[2, 0]) == 0.0
    hole_nb = [(0.601, w(-1, 0)), (0.600, w(-1, 1)), (0.601, w(0, 1))]  # (1,0), (1,1), (2,1) of the hole
    mean = sum(v for v, _ in hole_nb) / 3
    assert all(abs(v - mean) < 0.01 for v, _ in hole_nb)
    want = sum(v * wt for v, wt in hole_nb) / sum(wt for _, wt in hole_nb)
    assert float(got[2, 0]) == pytest.approx(want, abs=1e-7)
    # The spec applies both filters with these rules.
    assert FP.depth.apply(d).shape == d.shape and DepthFilterSpec().apply(d)[2, 0] == 0.0


def test_camera_light_shading_of_a_tilted_quad():
    """clip(albedo * (0.8 + 0.5 * cos(tilt)), 0, 1) with the quad's smooth normal at angle ``tilt`` to the view axis;
    ours: albedo * (0.3 + 0.7 * n . l), l towards the camera centre."""
    from dataset.mesh import mesh_model

    quad = mesh_model([[-0.1, -0.1, 0], [0.1, -0.1, 0], [0.1, 0.1, 0], [-0.1, 0.1, 0]], [[0, 1, 2], [0, 2, 3]],
                      vertex_colors=np.tile([100, 150, 200], (4, 1)).astype(np.uint8))
    backend = make_backend("warp", "cpu")
    backend.add_mesh("q", quad)
    K = np.array([[100.0, 0, 15.5], [0, 100.0, 15.5], [0, 0, 1]])[None]
    albedo = np.array([100, 150, 200]) / 255

    def render(tilt_deg: float, shading: Shading | None):
        c, s_ = math.cos(math.radians(tilt_deg)), math.sin(math.radians(tilt_deg))
        T = np.eye(4)  # quad normal (object +z) towards the camera (-z), tilted about the camera x axis
        T[:3, :3] = np.array([[1, 0, 0], [0, c, -s_], [0, s_, c]]) @ np.diag([1.0, -1.0, -1.0])
        T[2, 3] = 1.0  # 20 x 20 px facing the camera, inside the 32 x 32 crop
        rgb, mask = render_inputs(backend, ["q"], T[None], K, 32, [0.1], 0.3, 2.0, shading=shading)
        m = mask[0, 0]
        assert m.sum() > 50 and float(rgb[0, :3][:, ~m].abs().max()) == 0.0
        return rgb[0, :3][:, m].T.numpy()

    tilted = render(50.0, FP.shading)
    want = np.clip(albedo * (0.8 + 0.5 * math.cos(math.radians(50.0))), 0, 1)
    np.testing.assert_allclose(tilted, np.broadcast_to(want, tilted.shape), atol=1e-5)
    facing = render(0.0, FP.shading)
    np.testing.assert_allclose(facing, np.broadcast_to(np.clip(albedo * 1.3, 0, 1), facing.shape), atol=1e-5)
    assert facing[:, 2].min() == 1.0  # 200/255 * 1.3 > 1: clipped
    ours = render(50.0, None)  # headlight: darker, and it varies with the ray across the quad
    assert np.all(ours.max(0) < tilted.min(0)) and np.ptp(ours[:, 2]) > 1e-3
    with pytest.raises(ValueError, match="camera_light"):
        Shading("spot")
