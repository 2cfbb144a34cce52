"""The labels' Embree renderer casts MeshRenderer's rays: the same silhouettes and depths, in crops as in full
images, and warp's renderer takes over where embreex is not installed."""
from __future__ import annotations

import sys

import numpy as np
import pytest
import trimesh

from geometry.embree_depth import EmbreeDepth, label_renderer
from geometry.render import MeshRenderer

pytest.importorskip("embreex")

W, H = 96, 72
K = np.array([[90.0, 0.0, 47.5], [0.0, 90.0, 35.5], [0.0, 0.0, 1.0]])
MESHES = {
    "sphere": trimesh.creation.icosphere(3, radius=0.08),
    "box": trimesh.creation.box(extents=(0.2, 0.05, 0.1)),
    "torus": trimesh.creation.torus(0.08, 0.025),
}


@pytest.fixture(scope="module")
def renderers() -> tuple[EmbreeDepth, MeshRenderer]:
    e, w = EmbreeDepth(), MeshRenderer("cpu")
    for key, m in MESHES.items():
        e.add_mesh(key, m.vertices, m.faces)
        w.add_mesh(key, m.vertices, m.faces)
    return e, w


def _poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        T[i, :3, :3] = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
        T[i, :3, 3] = rng.uniform([-0.15, -0.1, 0.05], [0.15, 0.1, 0.6])  # some across the border or very near
    return T


@pytest.mark.parametrize("key", sorted(MESHES))
def test_the_same_silhouettes_and_depths_as_meshrenderer(renderers, key):
    e, w = renderers
    poses = _poses(12, seed=len(key))
    a = e.render([key] * len(poses), poses, K, W, H)["depth"]
    b = w.render([key] * len(poses), poses, K, W, H, outputs=("depth",))["depth"]
    assert a.dtype == np.float32 and a.shape == (len(poses), H, W)
    assert (b > 0).sum() > 2000  # the objects are really in view
    assert np.array_equal(a > 0, b > 0)
    hit = b > 0
    np.testing.assert_allclose(a[hit], b[hit], rtol=1e-5)


def test_a_crop_is_the_slice_of_the_full_image(renderers):
    """A window render (the principal point shifted by whole pixels) gives the full image's pixels."""
    e, _ = renderers
    T = _poses(1, seed=7)
    full = e.render(["torus"], T, K, W, H)["depth"][0]
    Kc = K.copy()
    Kc[0, 2] -= 30
    Kc[1, 2] -= 10
    crop = e.render(["torus"], T, Kc, 40, 50)["depth"][0]
    assert np.array_equal(crop, full[10:60, 30:70])


def test_bad_calls_say_what_is_wrong(renderers):
    e, _ = renderers
    with pytest.raises(KeyError, match="no mesh registered under 'cone'"):
        e.render(["cone"], np.eye(4)[None], K, W, H)
    with pytest.raises(ValueError, match="depth only"):
        e.render(["box"], np.eye(4)[None], K, W, H, outputs=("depth", "rgb"))
    with pytest.raises(ValueError, match=r"face indices must lie in \[0, 2\]"):
        e.add_mesh("bad", np.eye(3), [[0, 1, 3]])


def test_without_embreex_the_labels_use_warp(monkeypatch):
    assert isinstance(label_renderer(), EmbreeDepth)
    monkeypatch.setitem(sys.modules, "embreex", None)  # import embreex now raises ImportError
    assert isinstance(label_renderer(), MeshRenderer)
