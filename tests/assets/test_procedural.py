"""Tests for assets.procedural: validity, size, UVs, determinism and symmetries."""
from __future__ import annotations

import functools
import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from assets.procedural import CATEGORIES, builtin_catalogue, generate

SEEDS = (0, 5)
SYM_TOL = 5e-4   # m; a rotation is a symmetry when every vertex lands this close to the surface
REQUIRED = {"can", "box", "bottle", "bowl", "mug", "cup", "plate", "jar", "ball", "tube", "block",
            "vase", "wine_glass", "bucket", "tray", "donut", "book", "spray_can"}


@functools.lru_cache(maxsize=None)
def _obj(category: str, seed: int):
    return generate(category, seed)


@functools.lru_cache(maxsize=None)
def _geometry(category: str, seed: int) -> trimesh.Trimesh:
    """The object's surface with UV seams merged away (position only); its rays trimesh's exact ones (with embreex
    installed trimesh takes Embree's, which reports one hit where ``multiple_hits`` should find two)."""
    m = _obj(category, seed).mesh
    return trimesh.Trimesh(m.vertices, m.faces, process=True, use_embree=False)


def _max_surface_distance(geom: trimesh.Trimesh, rotation: np.ndarray) -> float:
    """Largest distance (m) from the rotated vertices to the unrotated surface (exact)."""
    _, dist, _ = trimesh.proximity.closest_point(geom, geom.vertices @ rotation.T)
    return float(dist.max())


@functools.lru_cache(maxsize=None)
def _surface_tree(category: str, seed: int) -> cKDTree:
    """KD-tree over a dense surface sample plus the vertices of the object's geometry."""
    geom = _geometry(category, seed)
    samples, _ = trimesh.sample.sample_surface(geom, 30000, seed=0)
    return cKDTree(np.vstack([samples, geom.vertices]))


def _far_distance(category: str, seed: int, rotation: np.ndarray, k: int = 64) -> float:
    """A lower bound on ``_max_surface_distance``, cheap for rotations that are far from symmetries.

    The k rotated vertices farthest from a dense surface sample get exact distances; exact closest
    points for every vertex are slow when most of them are far from the surface.
    """
    geom = _geometry(category, seed)
    rotated = geom.vertices @ rotation.T
    coarse, _ = _surface_tree(category, seed).query(rotated)
    worst = rotated[np.argsort(coarse)[::-1][:k]]
    best = 0.0
    for chunk in np.array_split(worst, 8):   # stop early: far vertices make closest_point slow
        _, dist, _ = trimesh.proximity.closest_point(geom, chunk)
        best = max(best, float(dist.max()))
        if best > SYM_TOL:
            break
    return best


def _discrete(category: str, seed: int) -> list[np.ndarray]:
    return [np.asarray(t, float).reshape(4, 4)
            for t in _obj(category, seed).symmetries["symmetries_discrete"]]


def _cube_rotations() -> list[np.ndarray]:
    """The 23 non-identity rotations of a cube, from scipy's octahedral group (not the code under test)."""
    return [r for r in np.round(Rotation.create_group("O").as_matrix()) if not np.allclose(r, np.eye(3))]


def test_categories_cover_the_required_set():
    assert len(CATEGORIES) >= 16
    assert len(set(CATEGORIES)) == len(CATEGORIES)
    assert REQUIRED <= set(CATEGORIES)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("category", CATEGORIES)
def test_mesh_is_a_valid_closed_solid(category, seed):
    obj = _obj(category, seed)
    g = _geometry(category, seed)
    assert obj.category == category and obj.seed == seed
    assert obj.name == f"{category}_{seed:04d}"
    assert len(g.split(only_watertight=False)) == 1
    assert g.is_watertight and g.is_winding_consistent
    assert g.volume > 0
    tri = g.vertices[g.faces]
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    heights = 2.0 * g.area_faces / longest
    assert heights.min() > 1e-7, f"sliver of height {heights.min():.2e} m"
    assert 200 <= len(obj.mesh.faces) <= 20000


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("category", CATEGORIES)
def test_frame_size_and_uvs(category, seed):
    mesh = _obj(category, seed).mesh
    np.testing.assert_allclose(mesh.bounds.mean(axis=0), 0.0, atol=1e-9)
    assert 0.03 <= mesh.extents.max() <= 0.40
    assert isinstance(mesh.visual, trimesh.visual.TextureVisuals)
    uv = np.asarray(mesh.visual.uv)
    assert uv.shape == (len(mesh.vertices), 2)
    assert np.isfinite(uv).all() and uv.min() >= 0.0 and uv.max() <= 1.0
    assert np.ptp(uv[:, 0]) > 0.5 and np.ptp(uv[:, 1]) > 0.5   # the atlas is actually used


def test_params_and_symmetries_are_json():
    for category in CATEGORIES:
        obj = _obj(category, 0)
        assert json.loads(json.dumps(obj.params)) == obj.params
        assert all(isinstance(v, (int, float)) for v in obj.params.values())
        json.dumps(obj.symmetries)


def test_revolve_uv_convention_on_the_ball():
    """u = azimuth / 2pi (seam column at u = 1), v = arc length along the profile = polar angle / pi."""
    obj = _obj("ball", 0)
    v, uv = obj.mesh.vertices, obj.mesh.visual.uv
    r = obj.params["radius"]
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), r, atol=1e-12)
    np.testing.assert_allclose(uv[:, 1], (np.arcsin(np.clip(v[:, 2] / r, -1, 1)) + np.pi / 2) / np.pi,
                               atol=1e-9)
    off_pole = np.hypot(v[:, 0], v[:, 1]) > 1e-9
    azimuth = np.mod(np.arctan2(v[off_pole, 1], v[off_pole, 0]), 2 * np.pi) / (2 * np.pi)
    u = uv[off_pole, 0]
    seam = np.isclose(u, 1.0)
    np.testing.assert_allclose(azimuth[~seam], u[~seam], atol=1e-9)
    assert seam.any() and np.allclose(azimuth[seam] % 1.0, 0.0, atol=1e-9)


@pytest.mark.parametrize("category", ["mug", "block", "tube", "vase"])
def test_generation_is_deterministic(category):
    a, b = generate(category, 3), generate(category, 3)
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
    np.testing.assert_array_equal(a.mesh.visual.uv, b.mesh.visual.uv)
    assert a.params == b.params and a.symmetries == b.symmetries


@pytest.mark.parametrize("category", CATEGORIES)
def test_different_seeds_give_different_shapes(category):
    a, b = _obj(category, SEEDS[0]), _obj(category, SEEDS[1])
    assert a.params != b.params
    assert not np.allclose(np.sort(a.mesh.extents), np.sort(b.mesh.extents), atol=1e-4)


def test_unknown_category_lists_the_valid_ones():
    with pytest.raises(ValueError) as info:
        generate("teapot", 0)
    assert "teapot" in str(info.value)
    assert all(c in str(info.value) for c in CATEGORIES)


def test_builtin_catalogue():
    cat = builtin_catalogue()
    assert len(cat) == 13 * len(CATEGORIES) >= 200
    assert len(set(cat)) == len(cat) and cat == builtin_catalogue()
    assert {c for c, _ in cat} == set(CATEGORIES)
    assert builtin_catalogue(2) == [(c, s) for c in CATEGORIES for s in (0, 1)]
    with pytest.raises(ValueError):
        builtin_catalogue(-1)


def test_symmetry_entries_follow_bop():
    for category in CATEGORIES:
        sym = _obj(category, 0).symmetries
        assert set(sym) == {"symmetries_continuous", "symmetries_discrete"}
        for c in sym["symmetries_continuous"]:
            assert c == {"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}
        for t in _discrete(category, 0):
            r = t[:3, :3]
            np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(r) == pytest.approx(1.0)
            assert not np.allclose(r, np.eye(3))
            np.testing.assert_array_equal(t[:3, 3], 0.0)
            np.testing.assert_array_equal(t[3], [0, 0, 0, 1])


def test_expected_symmetry_choices():
    def summary(category, seed=0):
        sym = _obj(category, seed).symmetries
        return len(sym["symmetries_continuous"]), len(sym["symmetries_discrete"])

    for category in ("can", "bottle", "bowl", "cup", "plate", "jar", "vase", "wine_glass"):
        assert summary(category) == (1, 0), category
    assert summary("ball") == (1, 1) and summary("donut") == (1, 1)
    assert summary("mug") == (0, 0) and summary("spray_can") == (0, 0)
    assert summary("box") == (0, 3)          # 180 deg about x, y, z
    for category in ("bucket", "tube", "tray", "book"):
        assert summary(category) == (0, 1), category
    for seed in range(13):                   # square-based blocks are 4-fold about z
        obj = _obj("block", seed)
        square = obj.mesh.extents[0] == pytest.approx(obj.mesh.extents[1], abs=1e-9)
        rz90 = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
        has_rz90 = any(np.allclose(t[:3, :3], rz90) for t in _discrete("block", seed))
        assert square == has_rz90, seed


@pytest.mark.parametrize("category", CATEGORIES)
def test_symmetries_hold_and_are_complete(category):
    """Listed rotations map the surface onto itself; no unlisted box rotation does."""
    seed = 0
    g = _geometry(category, seed)
    listed = [t[:3, :3] for t in _discrete(category, seed)]
    continuous = bool(_obj(category, seed).symmetries["symmetries_continuous"])
    for r in listed:
        assert _max_surface_distance(g, r) < SYM_TOL
    if continuous:
        c, s = np.cos(0.37), np.sin(0.37)   # not a multiple of the segment angle
        assert _max_surface_distance(g, np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])) < SYM_TOL
    group = [np.eye(3)] + listed
    for r in _cube_rotations():
        implied = any(np.allclose(r, d) for d in group) or (
            continuous and any(np.isclose((r @ d.T)[2, 2], 1.0) for d in group))
        if category == "ball":
            # A sphere is invariant under every rotation; BOP cannot say so, so only continuous z
            # and the flip about x are listed (see the module docstring).
            assert _max_surface_distance(g, r) < SYM_TOL
        elif not implied:
            assert _far_distance(category, seed, r) > SYM_TOL, f"unlisted symmetry\n{r}"


@pytest.mark.parametrize("category, height_key, fraction", [
    ("cup", "height", 0.7), ("mug", "height", 0.7), ("bowl", "height", 0.7),
    ("bucket", "height", 0.7), ("vase", "height", 0.7), ("tray", "height", 0.5),
    ("wine_glass", None, 0.85),
])
def test_open_containers_have_real_walls(category, height_key, fraction):
    """A ray from the cavity (on the axis) along +y crosses one wall of about the sampled thickness."""
    obj = _obj(category, 0)
    mesh = _geometry(category, 0)
    rim = obj.params[height_key] if height_key else mesh.extents[2]
    origin = np.array([[0.0, 0.0, mesh.bounds[0, 2] + fraction * rim]])
    assert not mesh.contains(origin)[0]
    hits, _, _ = mesh.ray.intersects_location(origin, np.array([[0.0, 1.0, 0.0]]), multiple_hits=True)
    d = np.sort(hits[:, 1])
    assert len(d) == 2, d
    assert 0.9 * obj.params["wall"] <= d[1] - d[0] <= 2.5 * obj.params["wall"]


@pytest.mark.parametrize("category", ["can", "bottle", "jar", "spray_can", "box", "book"])
def test_closed_objects_are_solid(category):
    mesh = _geometry(category, 0)
    assert mesh.contains(np.zeros((1, 3)))[0]
    assert mesh.volume > 0.3 * mesh.convex_hull.volume
