"""Render backends (parametrised over the registry, so a new backend is checked by adding its registry line),
the one place meshes are registered (MeshSet), and the network input made from a render."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import trimesh

from geometry.camera import project
from posenet.crops import crop_windows
from posenet.render import BACKENDS, MeshSet, RenderBackend, make_backend, render_inputs

K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
HALF = 0.05  # half side of the test cube, metres


def _cube():
    m = trimesh.creation.box((2 * HALF,) * 3)
    return SimpleNamespace(vertices=m.vertices, faces=m.faces, uv=None, texture=None,
                           vertex_colors=np.full((len(m.vertices), 3), 200, np.uint8))


def _backend(name: str) -> RenderBackend:
    try:
        return make_backend(name, "cpu")
    except ImportError as exc:  # an optional package the backend needs
        pytest.skip(f"render backend {name!r} unavailable: {exc}")


@pytest.mark.parametrize("name", sorted(BACKENDS))
def test_backend_renders_a_cube_where_K_projects_it(name):
    be = _backend(name)
    assert isinstance(be, RenderBackend) and be.name == name
    be.add_mesh("cube", _cube())
    assert be.has_mesh("cube")
    T = np.eye(4)
    T[:3, 3] = [0.02, -0.01, 0.6]
    boxes, Kc = crop_windows(T[None, :3, 3], K, [2 * math.sqrt(3) * HALF], 1.2, 48)
    out = be.render_crops(["cube"], T[None], Kc, 48, 0.3)
    assert out["rgb"].shape == (1, 3, 48, 48) and out["xyz"].shape == (1, 3, 48, 48) and out["mask"].shape == (1, 1, 48, 48)
    assert out["mask"].dtype == torch.bool and out["rgb"].dtype == out["xyz"].dtype == torch.float32
    mask, xyz = out["mask"][0, 0].cpu().numpy(), out["xyz"][0].cpu().numpy()
    assert mask[24, 24] and not mask[0, 0]  # the window's centre sees the cube, its corner does not
    assert (out["rgb"][0].cpu().numpy()[:, ~mask] == 0).all() and (xyz[:, ~mask] == 0).all()
    # Visible points are on the front face (z = t_z - HALF) and project back onto their own crop pixel.
    pts = xyz[:, mask].T
    np.testing.assert_allclose(pts[:, 2], 0.6 - HALF, atol=1e-5)
    v, u = np.nonzero(mask)
    np.testing.assert_allclose(project(Kc[0], pts), np.stack([u, v], 1), atol=1e-3)
    # Full images agree with the crop: the same face at the same depth.
    full = be.render(["cube"], T[None], K, 640, 480, outputs=("depth", "mask"))
    assert full["mask"].shape == (1, 480, 640) and full["mask"].sum() > mask.sum()
    uv = np.round(project(K, T[:3, 3])).astype(int)
    assert full["depth"][0, uv[1], uv[0]] == pytest.approx(0.6 - HALF, abs=1e-5)
    be.remove_mesh("cube")
    assert not be.has_mesh("cube")


def test_unknown_backend_names_the_registered_ones():
    with pytest.raises(ValueError, match=r"render backend must be one of \['warp'"):
        make_backend("opengl", "cpu")


class _Recorder:
    """A backend stand-in that records mesh registrations."""

    name, torch_device = "recorder", torch.device("cpu")

    def __init__(self):
        self.meshes, self.added = {}, []

    def add_mesh(self, key, mesh):
        self.meshes[key] = mesh
        self.added.append(key)

    def has_mesh(self, key):
        return key in self.meshes

    def remove_mesh(self, key):
        del self.meshes[key]


def test_mesh_set_registers_once_loads_missing_and_evicts_least_recently_used():
    be = _Recorder()
    loads = []
    ms = MeshSet(be, load=lambda k: loads.append(k) or f"mesh{k}", max_meshes=2)
    assert ms.ensure([1, 2, 1]) == [1, 2, 1] and loads == [1, 2] and ms.loads == 2
    ms.ensure([1])  # 1 is now the most recently used
    ms.ensure([3])
    assert set(be.meshes) == {1, 3} and loads == [1, 2, 3]
    with pytest.raises(ValueError, match="max_meshes"):
        ms.ensure([1, 2, 3])
    given = MeshSet(_Recorder())
    assert given.add("k", "m") == "k" and given.add("k", "other") == "k" and given.backend.added == ["k"]
    with pytest.raises(KeyError, match="not registered"):
        given.ensure(["unknown"])


def test_render_inputs_normalise_xyz_on_the_hypothesis():
    class Flat(_Recorder):
        def render_crops(self, keys, T, K, size, ambient):
            n = len(keys)
            xyz = torch.zeros(n, 3, size, size)
            xyz[:, :, 1:3, 1:3] = torch.as_tensor(T[:, :3, 3], dtype=torch.float32)[:, :, None, None] + 0.01
            mask = (xyz != 0).any(1, keepdim=True)
            return {"rgb": mask.float().expand(n, 3, size, size).clone(), "xyz": xyz, "mask": mask}

    T = np.tile(np.eye(4), (2, 1, 1))
    T[:, :3, 3] = [[0.0, 0.0, 0.5], [0.1, 0.0, 0.7]]
    inp, mask = render_inputs(Flat(), ["a", "b"], T, np.tile(K, (2, 1, 1)), 4, np.array([0.05, 0.1]), 0.3, 2.0)
    assert inp.shape == (2, 6, 4, 4) and mask.shape == (2, 1, 4, 4)
    torch.testing.assert_close(inp[0, 3:, 1, 1], torch.full((3,), 0.2))  # 1 cm / 5 cm radius
    torch.testing.assert_close(inp[1, 3:, 1, 1], torch.full((3,), 0.1))
    assert (inp[:, 3:, 0, 0] == 0).all()
