"""Hypothesis rendering inside crop windows: RGB, xyz and mask at ``size x size``, meshes cached per obj_id.

Every hypothesis is rendered straight into its crop window by passing the crop's intrinsics
``K_crop`` (see :mod:`posenet.crops`) to the project's renderer, so nothing outside the
window is traced and the render aligns pixel for pixel with the observed crop of the same window.

Backends (``backend=``):

* ``"warp"`` (default): :class:`geometry.render.MeshRenderer`, on ``"cpu"`` or CUDA (``"cuda"``,
  ``"cuda:0"``); one kernel launch per batch.
* ``"nvdiffrast"``: not provided in this version; selecting it raises ``ImportError`` when the
  package is missing and ``NotImplementedError`` otherwise (the warp backend runs on CUDA).

The renderer objects are created lazily in the process that first renders, so a
:class:`HypothesisRenderer` can be pickled into DataLoader workers (each worker builds its own).
"""
from __future__ import annotations

import os
from typing import Any, Sequence

import numpy as np
import torch

from posenet.crops import XYZ_CLIP, normalize_xyz
from training.data.meshes import MeshCache, ObjectModels

BACKENDS = ("warp", "nvdiffrast")


class WarpBackend:
    """:class:`geometry.render.MeshRenderer` behind the backend interface."""

    def __init__(self, device: str):
        import warp as wp

        from geometry.render import MeshRenderer

        wp.config.quiet = True
        self.renderer = MeshRenderer(device)
        self.torch_device = torch.device(wp.device_to_torch(self.renderer.device))

    def render(self, keys: Sequence[int], T_cam_obj: np.ndarray, K: np.ndarray, size: int,
               ambient: float) -> dict[str, torch.Tensor]:
        out = self.renderer.render(keys, T_cam_obj, K, size, size, outputs=("rgb", "xyz", "mask"), ambient=ambient,
                                   as_torch=True)
        return {"rgb": out["rgb"].permute(0, 3, 1, 2).clone(), "xyz": out["xyz"].permute(0, 3, 1, 2).clone(),
                "mask": out["mask"][:, None].clone()}


def make_backend(name: str, device: str) -> Any:
    """A render backend by name (see the module docstring)."""
    if name == "warp":
        return WarpBackend(device)
    if name == "nvdiffrast":
        try:
            import nvdiffrast.torch  # noqa: F401
        except ImportError as exc:
            raise ImportError("data.render.backend='nvdiffrast' needs the nvdiffrast package (pip install "
                              "nvdiffrast, CUDA only); use backend='warp', which also runs on CUDA") from exc
        raise NotImplementedError("data.render.backend='nvdiffrast' is not implemented yet; use backend='warp'")
    raise ValueError(f"data.render.backend must be one of {BACKENDS}, got {name!r}")


class HypothesisRenderer:
    """Renders pose hypotheses of a dataset's objects into their crop windows.

    Args:
        models_dir: the dataset's ``models/`` folder.
        device: ``"cpu"``, ``"cuda"`` or ``"cuda:N"`` (where the renders and returned tensors live).
        backend: ``"warp"`` (see :data:`BACKENDS`).
        size: crop side in pixels (160 in the paper).
        ambient: ambient fraction of the headlight shading, [0, 1].
        max_meshes: most meshes kept registered at once (least recently used are dropped); None: all.
        clip: normalised-xyz limit (:func:`posenet.crops.normalize_xyz`).
    """

    def __init__(self, models_dir: str | os.PathLike, device: str = "cpu", backend: str = "warp", size: int = 160,
                 ambient: float = 0.3, max_meshes: int | None = None, clip: float = XYZ_CLIP):
        if backend not in BACKENDS:
            raise ValueError(f"HypothesisRenderer: backend must be one of {BACKENDS}, got {backend!r}")
        self.models = ObjectModels(models_dir)
        self.device, self.backend_name, self.size = str(device), backend, int(size)
        self.ambient, self.max_meshes, self.clip = float(ambient), max_meshes, float(clip)
        self._backend: Any = None
        self._cache: MeshCache | None = None

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_backend"] = state["_cache"] = None  # device objects are per process
        return state

    @property
    def cache(self) -> MeshCache:
        """The process-local mesh cache (created, with the backend, on first use)."""
        if self._cache is None:
            self._backend = make_backend(self.backend_name, self.device)
            self._cache = MeshCache(self.models, self._backend.renderer, self.max_meshes)
        return self._cache

    @property
    def torch_device(self) -> torch.device:
        """Torch device of the returned tensors."""
        _ = self.cache
        return self._backend.torch_device

    def render(self, obj_ids: Sequence[int], T_cam_obj: Any, K_crop: Any) -> dict[str, torch.Tensor]:
        """Raw renders of N hypotheses: ``rgb`` (N, 3, S, S) float32 [0, 1], ``xyz`` (N, 3, S, S) float32
        camera-frame metres, ``mask`` (N, 1, S, S) bool; all 0 off the object.

        ``T_cam_obj`` (N, 4, 4) metres and ``K_crop`` (N, 3, 3) as arrays or tensors (any device).
        """
        keys = self.cache.ensure(obj_ids)
        T = _numpy64(T_cam_obj)
        K = _numpy64(K_crop)
        return self._backend.render(keys, T, K, self.size, self.ambient)

    def render_inputs(self, obj_ids: Sequence[int], T_hyp: Any, K_crop: Any,
                      radius: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """The refiner's rendered input (N, 6, S, S) float32 (RGB, normalised xyz) and its mask (N, 1, S, S)."""
        out = self.render(obj_ids, T_hyp, K_crop)
        dev = out["xyz"].device
        t = torch.as_tensor(_numpy64(T_hyp)[:, :3, 3], dtype=torch.float32, device=dev)
        r = torch.as_tensor(np.asarray(_numpy64(radius)).reshape(-1), dtype=torch.float32, device=dev)
        xyz = normalize_xyz(out["xyz"], t, r, out["mask"], self.clip)
        return torch.cat([out["rgb"], xyz], dim=1), out["mask"]

    def __call__(self, batch: dict[str, Any]) -> dict[str, Any]:
        """Add ``rendered`` and ``render_mask`` to a collated batch (see :mod:`training.data.batch`).

        Works on refiner batches (``T_hyp`` (B, 4, 4)) and ranker batches (``T_hyp`` (B, K, 4, 4)):
        the outputs get the same leading dims, (B, 6, S, S) or (B, K, 6, S, S).
        """
        T = batch["T_hyp"]
        lead = tuple(T.shape[:-2])
        n = int(np.prod(lead))
        obj = torch.as_tensor(batch["obj_id"]).reshape(lead[0], *([1] * (len(lead) - 1))).expand(lead)
        radius = torch.as_tensor(batch["radius"]).reshape(lead[0], *([1] * (len(lead) - 1))).expand(lead)
        rendered, mask = self.render_inputs(obj.reshape(n).tolist(), T.reshape(n, 4, 4),
                                            batch["K_crop"].reshape(n, 3, 3), radius.reshape(n))
        s = self.size
        out = dict(batch)
        out["rendered"] = rendered.reshape(*lead, 6, s, s)
        out["render_mask"] = mask.reshape(*lead, 1, s, s)
        return out


def _numpy64(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)
