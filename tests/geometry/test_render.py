"""Tests for geometry.render: the batched warp mesh renderer, against closed forms."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from geometry.render import DEFAULT_GREY, MeshRenderer, crop_window_K

W, H = 80, 60
K = np.array([[70.0, 0.0, 40.0], [0.0, 70.0, 30.0], [0.0, 0.0, 1.0]])
R_FLIP = np.diag([1.0, -1.0, -1.0])  # object +y -> image up, object +z -> towards the camera
QUAD_V = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
QUAD_F = np.array([[0, 1, 2], [0, 2, 3]])
QUAD_UV = (QUAD_V[:, :2] + 0.1) / 0.2  # (0, 0) bottom-left ... (1, 1) top-right in object xy


def pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def pixel_rays(K_: np.ndarray, w: int, h: int) -> np.ndarray:
    """(h, w, 3) camera-frame rays K^-1 [u, v, 1] through pixel centres."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K_).T


def to_object(xyz: np.ndarray, T: np.ndarray) -> np.ndarray:
    return (xyz - T[:3, 3]) @ T[:3, :3]


@pytest.fixture(scope="module")
def sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=4, radius=0.1)


@pytest.fixture(scope="module")
def cube() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(1.0, 1.0, 1.0))


@pytest.fixture(scope="module")
def renderer(sphere, cube) -> MeshRenderer:
    r = MeshRenderer("cpu")
    r.add_mesh("sphere", sphere.vertices, sphere.faces)
    r.add_mesh("cube", cube.vertices, cube.faces)
    r.add_mesh("quad", QUAD_V, QUAD_F)
    return r


T_CUBE = pose(Rotation.from_rotvec([0.4, -0.6, 0.3]).as_matrix(), [0.05, -0.1, 2.6])
C_OFF = np.array([0.1, -0.08, 0.7])  # projects exactly to pixel (50, 22)


def test_sphere_depth_and_disc_area(renderer):
    r, z = 0.1, 0.5
    out = renderer.render(["sphere"], pose(np.eye(3), [0, 0, z])[None], K, W, H, outputs=("depth", "mask"))
    assert out["depth"].dtype == np.float32 and out["mask"].dtype == bool
    assert out["depth"][0, 30, 40] == pytest.approx(z - r, abs=1e-3 * r)
    rho = K[0, 0] * r / np.sqrt(z * z - r * r)  # image radius of the tangent cone
    assert out["mask"][0].sum() == pytest.approx(np.pi * rho * rho, rel=0.03)
    assert np.all(out["depth"][0][~out["mask"][0]] == 0.0)

    # Off axis: the ray through the centre's projection hits at distance |c| - r.
    off = renderer.render(["sphere"], pose(np.eye(3), C_OFF)[None], K, W, H, outputs=("depth",))
    expected = (np.linalg.norm(C_OFF) - r) * C_OFF[2] / np.linalg.norm(C_OFF)
    assert off["depth"][0, 22, 50] == pytest.approx(expected, abs=1e-3 * r)


def test_cube_mask_is_hull_of_projected_corners(renderer, cube):
    mask = renderer.render(["cube"], T_CUBE[None], K, W, H, outputs=("mask",))["mask"][0]
    corners = cube.vertices @ T_CUBE[:3, :3].T + T_CUBE[:3, 3]
    uv = corners[:, :2] / corners[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    hull = ConvexHull(uv)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    pts = np.stack([u.ravel(), v.ravel()], axis=1)
    inside = np.all(pts @ hull.equations[:, :2].T + hull.equations[:, 2] <= 0.0, axis=1).reshape(H, W)
    assert inside.sum() > 500
    iou = (mask & inside).sum() / (mask | inside).sum()
    assert iou > 0.98


@pytest.mark.parametrize("name, T", [("sphere", pose(np.eye(3), C_OFF)), ("cube", T_CUBE)])
def test_xyz_is_backprojected_depth_on_the_surface(renderer, sphere, cube, name, T):
    out = renderer.render([name], T[None], K, W, H, outputs=("depth", "mask", "xyz"))
    depth, mask, xyz = out["depth"][0], out["mask"][0], out["xyz"][0]
    assert xyz.shape == (H, W, 3) and xyz.dtype == np.float32
    np.testing.assert_allclose(xyz, depth[..., None] * pixel_rays(K, W, H), rtol=1e-6, atol=1e-7)
    assert np.all(xyz[~mask] == 0.0) and np.all(depth[mask] > 0.0)
    mesh = sphere if name == "sphere" else cube
    _, dist, _ = trimesh.proximity.closest_point(mesh, to_object(xyz[mask].astype(np.float64), T))
    assert dist.max() < 1e-4


def test_scale_one_crop_equals_slice_of_full_render(renderer):
    keys, T = ["cube", "sphere"], np.stack([T_CUBE, pose(np.eye(3), C_OFF)])
    full = renderer.render(keys, T, K, W, H)
    c0, r0, cw, ch = 17, 9, 40, 30
    K_crop = crop_window_K(K, [c0 - 0.5, r0 - 0.5, c0 + cw - 0.5, r0 + ch - 0.5], cw, ch)
    crop = renderer.render(keys, T, K_crop[0], cw, ch)
    sl = (slice(None), slice(r0, r0 + ch), slice(c0, c0 + cw))
    assert crop["mask"].any(axis=(1, 2)).all()
    np.testing.assert_array_equal(crop["mask"], full["mask"][sl])
    np.testing.assert_allclose(crop["depth"], full["depth"][sl], atol=1e-5)
    np.testing.assert_allclose(crop["xyz"], full["xyz"][sl], atol=1e-5)
    np.testing.assert_allclose(crop["rgb"], full["rgb"][sl], atol=1e-5)


def test_downscaled_crop_centred_on_object_centre(renderer):
    r, w = 0.1, 21
    T = pose(np.eye(3), C_OFF)
    box = [50 - w, 22 - w, 50 + w, 22 + w]  # 42 px box around the projection (50, 22), out 21 px: 2x down
    K_crop = crop_window_K(K, box, w, w)[0]
    proj = K_crop @ C_OFF
    np.testing.assert_allclose(proj[:2] / proj[2], [(w - 1) / 2, (w - 1) / 2], atol=1e-9)

    crop = renderer.render(["sphere"], T[None], K_crop, w, w, outputs=("depth", "mask", "xyz"))
    expected = (np.linalg.norm(C_OFF) - r) * C_OFF[2] / np.linalg.norm(C_OFF)
    assert crop["depth"][0, 10, 10] == pytest.approx(expected, abs=1e-3 * r)
    hit_dir = crop["xyz"][0, 10, 10] / np.linalg.norm(crop["xyz"][0, 10, 10])
    np.testing.assert_allclose(hit_dir, C_OFF / np.linalg.norm(C_OFF), atol=1e-6)

    # Crop pixel (i, j) is centred on full pixel (2 + 2i, 30 + 2j): the same rays.
    full = renderer.render(["sphere"], T[None], K, W, H, outputs=("depth", "mask"))
    np.testing.assert_array_equal(crop["mask"][0], full["mask"][0, 2:43:2, 30:71:2])
    np.testing.assert_allclose(crop["depth"][0], full["depth"][0, 2:43:2, 30:71:2], atol=1e-5)


def test_crop_window_K_formula():
    K_crop = crop_window_K(np.stack([K, 2 * K]), np.array([[10.0, 20.0, 50.0, 40.0], [0.0, 0.0, 80.0, 60.0]]), 8, 4)
    assert K_crop.shape == (2, 3, 3)
    # Output pixel centres (j, i) map back to x0 + (j + 0.5) * (x1 - x0) / w.
    j, i = 3.0, 2.0
    back = np.linalg.solve(K_crop[0] @ np.linalg.inv(K), [j, i, 1.0])
    np.testing.assert_allclose(back[:2], [10 + (j + 0.5) * 40 / 8, 20 + (i + 0.5) * 20 / 4])
    with pytest.raises(ValueError, match="x1 > x0"):
        crop_window_K(K, [5, 0, 5, 10], 8, 8)


def test_crop_window_K_agrees_with_camera_crop_intrinsics():
    camera = pytest.importorskip("geometry.camera")
    boxes = np.array([[10.3, 20.1, 170.7, 180.2], [-5.0, 0.0, 640.0, 480.0]])
    np.testing.assert_allclose(crop_window_K(K, boxes, 160, 120), camera.crop_intrinsics(K, boxes, (160, 120)))


def test_texture_quadrants_and_bilinear(renderer):
    T = pose(R_FLIP, [0, 0, 0.5])
    colours = np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], np.uint8)  # top row: red, green
    tex = np.kron(colours, np.ones((8, 8, 1), np.uint8))  # 16x16, four solid 8x8 blocks
    renderer.add_mesh("quad_tex", QUAD_V, QUAD_F, uv=QUAD_UV, texture=tex)
    rgb = renderer.render(["quad_tex"], T[None], K, W, H, outputs=("rgb",), ambient=1.0)["rgb"][0]
    # Quadrant centres (object x, y = +-0.05) land 7 px from the image centre.
    np.testing.assert_allclose(rgb[23, 33], [1, 0, 0], atol=1e-6)  # top-left
    np.testing.assert_allclose(rgb[23, 47], [0, 1, 0], atol=1e-6)  # top-right
    np.testing.assert_allclose(rgb[37, 33], [0, 0, 1], atol=1e-6)  # bottom-left
    np.testing.assert_allclose(rgb[37, 47], [1, 1, 1], atol=1e-6)  # bottom-right

    # Bilinear on a non-square 3x2 texture, checked at every hit pixel against a numpy lookup.
    small = np.random.default_rng(0).integers(0, 256, (3, 2, 3), dtype=np.uint8)
    renderer.add_mesh("quad_tex", QUAD_V, QUAD_F, uv=QUAD_UV, texture=small)  # replaces the 16x16 one
    out = renderer.render(["quad_tex"], T[None], K, W, H, outputs=("rgb", "mask", "xyz"), ambient=1.0)
    mask = out["mask"][0]
    p = to_object(out["xyz"][0][mask].astype(np.float64), T)
    u, v = (p[:, 0] + 0.1) / 0.2, (p[:, 1] + 0.1) / 0.2
    expected = bilinear(small.astype(np.float64) / 255.0, u, v)
    np.testing.assert_allclose(out["rgb"][0][mask], expected, atol=2e-5)
    np.testing.assert_allclose(out["rgb"][0, 30, 40], small.reshape(-1, 3)[[2, 3]].mean(0) / 255.0, atol=2e-3)

    # Per-corner (F, 3, 2) UVs give the same image as per-vertex (V, 2) UVs.
    renderer.add_mesh("quad_corner_uv", QUAD_V, QUAD_F, uv=QUAD_UV[QUAD_F], texture=small)
    corner = renderer.render(["quad_corner_uv"], T[None], K, W, H, outputs=("rgb",), ambient=1.0)["rgb"]
    np.testing.assert_array_equal(corner[0], out["rgb"][0])


def bilinear(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Reference lookup: column = u (W - 1), row = (1 - v) (H - 1), clamped."""
    h, w = tex.shape[:2]
    x, y = np.clip(u, 0, 1) * (w - 1), (1 - np.clip(v, 0, 1)) * (h - 1)
    c0, r0 = np.minimum(np.floor(x).astype(int), w - 1), np.minimum(np.floor(y).astype(int), h - 1)
    c1, r1 = np.minimum(c0 + 1, w - 1), np.minimum(r0 + 1, h - 1)
    fx, fy = (x - c0)[:, None], (y - r0)[:, None]
    top = tex[r0, c0] * (1 - fx) + tex[r0, c1] * fx
    bottom = tex[r1, c0] * (1 - fx) + tex[r1, c1] * fx
    return top * (1 - fy) + bottom * fy


def test_vertex_colours_interpolate_barycentrically(renderer):
    tri_v = np.array([[-0.15, -0.1, 0.0], [0.15, -0.1, 0.0], [0.0, 0.15, 0.0]])
    colours = np.eye(3)  # red, green, blue corners
    renderer.add_mesh("tri", tri_v, np.array([[0, 1, 2]]), vertex_colors=colours)
    T = pose(R_FLIP, [0, 0, 0.5])
    out = renderer.render(["tri"], T[None], K, W, H, outputs=("rgb", "mask", "xyz"), ambient=1.0)
    mask = out["mask"][0]
    assert mask.sum() > 300
    p = to_object(out["xyz"][0][mask].astype(np.float64), T)[:, :2]
    # Barycentric coordinates of p in the triangle; colours are the identity, so rgb == weights.
    A = np.vstack([tri_v[:, :2].T, np.ones(3)])
    weights = np.linalg.solve(A, np.vstack([p.T, np.ones(len(p))])).T
    np.testing.assert_allclose(out["rgb"][0][mask], weights, atol=1e-5)

    renderer.add_mesh("tri_u8", tri_v, np.array([[0, 1, 2]]), vertex_colors=(colours * 255).astype(np.uint8))
    u8 = renderer.render(["tri_u8"], T[None], K, W, H, outputs=("rgb",), ambient=1.0)["rgb"]
    np.testing.assert_allclose(u8[0], out["rgb"][0], atol=1e-6)


def test_lambert_shading_closed_forms(renderer):
    front = pose(R_FLIP, [0, 0, 0.5])
    back = pose(np.eye(3), [0, 0, 0.5])  # object normal points away: the back face is seen
    for T in (front, back):
        def rgb(**kw):
            out = renderer.render(["quad"], T[None], K, W, H, outputs=("rgb", "mask"), **kw)
            return out["rgb"][0], out["mask"][0]

        img, mask = rgb(ambient=0.0, light_dir_cam=[0, 0, -1])
        np.testing.assert_allclose(img[mask], DEFAULT_GREY, atol=1e-6)
        img, _ = rgb(ambient=0.0, light_dir_cam=[0, np.sin(np.pi / 3), -np.cos(np.pi / 3)])
        np.testing.assert_allclose(img[mask], 0.5 * DEFAULT_GREY, atol=1e-6)
        img, _ = rgb(ambient=0.25, light_dir_cam=[0, 0, 2])  # light behind the quad: ambient only
        np.testing.assert_allclose(img[mask], 0.25 * DEFAULT_GREY, atol=1e-6)
        # Headlight: n . l = cos(angle between the ray and the optical axis) = 1 / |K^-1 [u, v, 1]|.
        img, _ = rgb(ambient=0.3)
        cos = 1.0 / np.linalg.norm(pixel_rays(K, W, H), axis=-1)
        np.testing.assert_allclose(img[mask], (DEFAULT_GREY * (0.3 + 0.7 * cos[mask]))[:, None].repeat(3, 1), atol=1e-5)
        assert np.all(img[~mask] == 0.0)


def test_normal_output_is_the_interpolated_smooth_vertex_normal(renderer, sphere):
    # A flat quad: every vertex normal is the face normal (object +z), here turned to the camera's -z.
    quad = renderer.render(["quad"], pose(R_FLIP, [0, 0, 0.5])[None], K, W, H, outputs=("normal", "mask"))
    mask = quad["mask"][0]
    np.testing.assert_allclose(quad["normal"][0][mask], np.tile([0.0, 0.0, -1.0], (mask.sum(), 1)), atol=1e-6)
    assert np.all(quad["normal"][0][~mask] == 0.0)
    # A sphere: smooth normals follow the radial direction of the hit point (to the mesh's facet error), not the
    # flat face normal, and rotate with the pose.
    T = pose(Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix(), [0.01, 0.0, 0.5])
    out = renderer.render(["sphere"], T[None], K, W, H, outputs=("normal", "xyz", "mask"))
    m = out["mask"][0]
    radial = out["xyz"][0][m] - T[:3, 3]
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    assert np.abs(out["normal"][0][m] - radial).max() < 1e-2  # flat face normals miss it by up to ~4e-2
    assert set(renderer.render(["sphere"], T[None], K, W, H)) == {"depth", "mask", "xyz", "rgb"}  # not by default


def test_mixed_batch_equals_single_renders(renderer, cube):
    colours = np.random.default_rng(1).random((len(cube.vertices), 3))
    renderer.add_mesh("cube_col", cube.vertices, cube.faces, vertex_colors=colours)
    tex = np.random.default_rng(2).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    renderer.add_mesh("quad_rand", QUAD_V, QUAD_F, uv=QUAD_UV, texture=tex)
    keys = ["sphere", "cube_col", "quad_rand", "sphere"]
    T = np.stack([
        pose(np.eye(3), C_OFF),
        T_CUBE,
        pose(Rotation.from_rotvec([0.3, 0.2, 0.1]).as_matrix() @ R_FLIP, [0.02, 0.01, 0.45]),
        pose(Rotation.from_rotvec([0.0, 0.5, 0.0]).as_matrix(), [-0.1, 0.05, 0.8]),
    ])
    Ks = np.stack([K, K, K * [[1.2], [1.2], [1]], K])
    batch = renderer.render(keys, T, Ks, W, H)
    for i, key in enumerate(keys):
        single = renderer.render([key], T[i : i + 1], Ks[i], W, H)
        assert single["mask"][0].sum() > 50
        for name in ("depth", "mask", "xyz", "rgb"):
            np.testing.assert_array_equal(batch[name][i], single[name][0], err_msg=f"{name} of item {i} ({key})")


def test_as_torch_matches_numpy(renderer):
    torch = pytest.importorskip("torch")
    T = np.stack([T_CUBE, pose(np.eye(3), C_OFF)])
    ref = renderer.render(["cube", "sphere"], T, K, W, H)
    got = renderer.render(["cube", "sphere"], T, K, W, H, as_torch=True)
    assert set(got) == set(ref)
    for name, arr in ref.items():
        assert isinstance(got[name], torch.Tensor) and tuple(got[name].shape) == arr.shape
        np.testing.assert_array_equal(got[name].cpu().numpy(), arr)
    assert got["mask"].dtype == torch.bool and got["depth"].dtype == torch.float32


def test_registry_outputs_and_errors(renderer, sphere):
    r = MeshRenderer()
    assert not r.has_mesh("a")
    r.add_mesh("a", sphere.vertices, sphere.faces)
    T = pose(np.eye(3), [0, 0, 0.5])[None]
    small = r.render(["a"], T, K, W, H, outputs=("mask",))
    assert set(small) == {"mask"} and small["mask"].shape == (1, H, W)
    r.add_mesh("a", sphere.vertices * 0.5, sphere.faces)  # replaces: half the radius
    assert r.render(["a"], T, K, W, H, outputs=("depth",))["depth"][0, 30, 40] == pytest.approx(0.45, abs=1e-4)
    empty = r.render([], np.zeros((0, 4, 4)), K, W, H)
    assert empty["xyz"].shape == (0, H, W, 3)

    with pytest.raises(KeyError, match="'b'"):
        r.render(["b"], T, K, W, H)
    with pytest.raises(ValueError, match="orthonormal"):
        r.render(["a"], pose(2 * np.eye(3), [0, 0, 1])[None], K, W, H)
    with pytest.raises(ValueError, match="outputs"):
        r.render(["a"], T, K, W, H, outputs=("normals",))
    with pytest.raises(ValueError, match="T_cam_obj"):
        r.render(["a", "a"], T, K, W, H)
    with pytest.raises(ValueError, match="face indices"):
        r.add_mesh("bad", sphere.vertices, sphere.faces + len(sphere.vertices))
    with pytest.raises(ValueError, match="without uv"):
        r.add_mesh("bad", QUAD_V, QUAD_F, texture=np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        r.add_mesh("bad", QUAD_V, QUAD_F, vertex_colors=np.full((4, 3), 2.0))
    r.remove_mesh("a")
    assert not r.has_mesh("a")
