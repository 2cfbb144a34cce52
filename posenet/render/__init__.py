"""Render backends: what draws pose hypotheses into crop windows, behind one small protocol, chosen by name.

Training (``training.data.render``, ``data.render.backend``) and inference (``inference.render``, the
exported folder's ``input.render_backend``) both build their renderer with :func:`make_backend` and
register meshes through :class:`MeshSet`, the one place a mesh meets a renderer.

A backend (:class:`RenderBackend`) keeps meshes under hashable keys and renders N items, item i being
mesh ``keys[i]`` at ``T_cam_obj[i]`` (metres, OpenCV camera) seen through ``K[i]``:

* :meth:`~RenderBackend.render_crops`: ``size x size`` crop windows (``K`` = the crops' intrinsics,
  :func:`posenet.crops.crop_windows`), as torch tensors on :attr:`~RenderBackend.torch_device`:
  ``rgb`` (N, 3, S, S) float32 in [0, 1], ``xyz`` (N, 3, S, S) float32 camera-frame metres, ``mask``
  (N, 1, S, S) bool; all 0 off the object. Shading: ambient fraction ``ambient`` plus a headlight (with
  ``ambient = 1`` the plain albedo). With ``normals=True`` also ``normal`` (N, 3, S, S): camera-frame smooth
  vertex normals interpolated over the triangle (not re-normalised), which shading models of their own need
  (:mod:`posenet.render.shading`); a backend without them raises NotImplementedError.
* :meth:`~RenderBackend.render`: full images as numpy arrays (``outputs`` of ``depth``, ``mask``, ``rgb``,
  ``xyz``, (N, H, W[, 3])), for VSD and overlays; the signature of :meth:`geometry.render.MeshRenderer.render`.
* ``add_mesh(key, mesh)`` takes any mesh with ``vertices`` (V, 3) metres, ``faces`` (F, 3) and optional
  ``uv``, ``texture`` (H, W, 3) uint8 and ``vertex_colors``.

Registry: :data:`BACKENDS` maps a name to ``"module:Class"``, imported on first use, so optional
packages load only for the backend that needs them. Adding a backend (say nvdiffrast) is one new file
``posenet/render/nvdiffrast.py`` with a class that implements the protocol (constructor
``(device: str)``; import ``nvdiffrast`` inside it and raise an ImportError that names the package when
missing) and one line here, ``"nvdiffrast": "posenet.render.nvdiffrast:NvdiffrastBackend"``. Then
``data.render.backend=nvdiffrast`` trains with it, exports record it, inference rebuilds it from the
export, and ``tests/posenet/test_render.py`` (parametrised over :data:`BACKENDS`) checks it against the
same analytic renders as warp.
"""
from __future__ import annotations

import importlib
from collections import OrderedDict
from typing import Any, Callable, Hashable, Iterable, Protocol, Sequence, runtime_checkable

import numpy as np
import torch

from posenet.crops import XyzRule
from posenet.render.shading import Shading

BACKENDS: dict[str, str] = {
    "warp": "posenet.render.warp:WarpBackend",
}
"""Backend name -> ``"module:Class"`` (imported by :func:`make_backend`)."""

DEFAULT_BACKEND = "warp"


@runtime_checkable
class RenderBackend(Protocol):
    """What a render backend provides (module docstring)."""

    name: str
    torch_device: torch.device

    def add_mesh(self, key: Hashable, mesh: Any) -> None: ...

    def has_mesh(self, key: Hashable) -> bool: ...

    def remove_mesh(self, key: Hashable) -> None: ...

    def render_crops(self, keys: Sequence[Hashable], T_cam_obj: np.ndarray, K: np.ndarray, size: int,
                     ambient: float, normals: bool = False) -> dict[str, torch.Tensor]: ...

    def render(self, keys: Sequence[Hashable], T_cam_obj: np.ndarray, K: np.ndarray, width: int, height: int,
               outputs: Sequence[str] = ..., ambient: float = ...) -> dict[str, np.ndarray]: ...


def make_backend(name: str, device: str) -> RenderBackend:
    """The backend registered as ``name`` (:data:`BACKENDS`) on ``device`` (``"cpu"``, ``"cuda"``, ``"cuda:N"``)."""
    if name not in BACKENDS:
        raise ValueError(f"render backend must be one of {sorted(BACKENDS)}, got {name!r}")
    module, cls = BACKENDS[name].split(":")
    return getattr(importlib.import_module(module), cls)(str(device))


class MeshSet:
    """The meshes registered in one backend: each key added once, optionally least recently used out first.

    Args:
        backend: where the meshes go.
        load: ``load(key) -> mesh`` for keys asked for by :meth:`ensure` that are not registered yet
            (e.g. a dataset's ``ObjectModels.load``); None: meshes come through :meth:`add` only.
        max_meshes: most meshes kept at once; None: all.
    """

    def __init__(self, backend: RenderBackend, load: Callable[[Any], Any] | None = None,
                 max_meshes: int | None = None):
        if max_meshes is not None and max_meshes < 1:
            raise ValueError(f"MeshSet: max_meshes must be >= 1 or None, got {max_meshes}")
        self.backend, self.load, self.max_meshes = backend, load, max_meshes
        self._lru: OrderedDict[Hashable, None] = OrderedDict()
        self.loads = 0  # meshes loaded through ``load`` so far (for tests and benchmarks)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._lru

    def add(self, key: Hashable, mesh: Any) -> Hashable:
        """Register ``mesh`` under ``key`` unless that key is registered already; returns ``key``."""
        if key in self._lru:
            self._lru.move_to_end(key)
        else:
            self._make_room(1, keep=())
            self.backend.add_mesh(key, mesh)
            self._lru[key] = None
        return key

    def ensure(self, keys: Iterable[Hashable]) -> list[Hashable]:
        """Register the meshes of ``keys`` (loading the missing ones); returns the keys, in order."""
        keys = list(keys)
        wanted = list(dict.fromkeys(keys))
        if self.max_meshes is not None and len(wanted) > self.max_meshes:
            raise ValueError(f"MeshSet: one batch needs {len(wanted)} distinct meshes but max_meshes="
                             f"{self.max_meshes}; raise data.render.max_meshes")
        for key in wanted:
            if key in self._lru:
                self._lru.move_to_end(key)
                continue
            if self.load is None:
                raise KeyError(f"MeshSet: mesh {key!r} is not registered (add it first)")
            self._make_room(1, keep=wanted)
            self.backend.add_mesh(key, self.load(key))
            self.loads += 1
            self._lru[key] = None
        return keys

    def _make_room(self, n: int, keep: Sequence[Hashable]) -> None:
        while self.max_meshes is not None and len(self._lru) + n > self.max_meshes:
            old = next(k for k in self._lru if k not in keep)
            del self._lru[old]
            self.backend.remove_mesh(old)


def render_inputs(backend: RenderBackend, keys: Sequence[Hashable], T_cam_obj: Any, K_crop: Any, size: int,
                  radius: Any, ambient: float, clip: float, shading: Shading | None = None,
                  xyz: XyzRule | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """A network's rendered input (N, 6, S, S) float32 (RGB, normalised xyz) and its mask (N, 1, S, S) bool.

    ``T_cam_obj`` (N, 4, 4) metres, ``K_crop`` (N, 3, 3) and ``radius`` (N,) metres as arrays or tensors
    (any device); xyz is normalised on each hypothesis translation (:func:`posenet.crops.normalize_xyz`).
    The RGB is shaded here: by ``shading`` (:class:`posenet.render.shading.Shading`, the profile's), or with None
    the backend's headlight at ``ambient``; xyz follows ``xyz`` (:class:`posenet.crops.XyzRule`), or with None
    whole-pixel zeroing at ``clip``.
    """
    shading = shading or Shading("headlight", float(ambient))
    rule = xyz or XyzRule(float(clip))
    T = as_float64(T_cam_obj).reshape(-1, 4, 4)
    out = backend.render_crops(list(keys), T, as_float64(K_crop).reshape(-1, 3, 3), int(size),
                               shading.backend_ambient, **({"normals": True} if shading.needs_normals else {}))
    dev = out["xyz"].device
    t = torch.as_tensor(T[:, :3, 3], dtype=torch.float32, device=dev)
    r = torch.as_tensor(as_float64(radius).reshape(-1), dtype=torch.float32, device=dev)
    return torch.cat([shading.shade(out), rule.apply(out["xyz"], t, r, out["mask"])], dim=1), out["mask"]


def as_float64(x: Any) -> np.ndarray:
    """A numpy float64 copy of an array or tensor (any device)."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


__all__ = ["BACKENDS", "DEFAULT_BACKEND", "MeshSet", "RenderBackend", "Shading", "as_float64", "make_backend",
           "render_inputs"]
