"""Hypothesis rendering inside crop windows: RGB, xyz and mask at ``size x size``, meshes registered per obj_id.

Every hypothesis is rendered straight into its crop window by passing the crop's intrinsics
``K_crop`` (see :mod:`posenet.crops`) to a render backend, so nothing outside the window is traced and
the render aligns pixel for pixel with the observed crop of the same window.

The backend is chosen by name (``data.render.backend``) from the registry of :mod:`posenet.render`
(``warp``: :class:`geometry.render.MeshRenderer`, on ``"cpu"`` or CUDA); meshes are read from the
dataset's ``models/`` on first use and kept in a :class:`posenet.render.MeshSet` (least recently used
out first when ``max_meshes`` binds). The backend is created lazily in the process that first renders,
so a :class:`HypothesisRenderer` can be pickled into DataLoader workers (each worker builds its own).
"""
from __future__ import annotations

import os
from typing import Any, Sequence

import numpy as np
import torch

from posenet.crops import XYZ_CLIP, XyzRule
from posenet.render import BACKENDS, MeshSet, RenderBackend, as_float64, make_backend, render_inputs
from posenet.render.shading import Shading
from training.data.meshes import ObjectModels


class HypothesisRenderer:
    """Renders pose hypotheses of a dataset's objects into their crop windows.

    Args:
        models_dir: the dataset's ``models/`` folder.
        device: ``"cpu"``, ``"cuda"`` or ``"cuda:N"`` (where the renders and returned tensors live).
        backend: a name of :data:`posenet.render.BACKENDS` (``"warp"``).
        size: crop side in pixels (160 in the paper).
        ambient: ambient fraction of the headlight shading, [0, 1].
        max_meshes: most meshes kept registered at once (least recently used are dropped); None: all.
        clip: normalised-xyz limit (:func:`posenet.crops.normalize_xyz`).
        shading: how renders are shaded (the profile's, :class:`posenet.render.shading.Shading`); None: the headlight
            at ``ambient``.
        xyz: the normalised-xyz rule of the rendered inputs (the profile's for the loader's network,
            :class:`posenet.crops.XyzRule`); None: whole-pixel zeroing at ``clip``.
    """

    def __init__(self, models_dir: str | os.PathLike, device: str = "cpu", backend: str = "warp", size: int = 160,
                 ambient: float = 0.3, max_meshes: int | None = None, clip: float = XYZ_CLIP,
                 shading: Shading | None = None, xyz: XyzRule | None = None):
        if backend not in BACKENDS:
            raise ValueError(f"HypothesisRenderer: data.render.backend must be one of {sorted(BACKENDS)}, "
                             f"got {backend!r}")
        self.models = ObjectModels(models_dir)
        self.device, self.backend_name, self.size = str(device), backend, int(size)
        self.ambient, self.max_meshes, self.clip = float(ambient), max_meshes, float(clip)
        self.shading = shading or Shading("headlight", self.ambient)
        self.xyz = xyz or XyzRule(self.clip)
        self._meshes: MeshSet | None = None

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_meshes"] = None  # device objects are per process
        return state

    @property
    def meshes(self) -> MeshSet:
        """The process-local registered meshes (created, with the backend, on first use)."""
        if self._meshes is None:
            backend = make_backend(self.backend_name, self.device)
            self._meshes = MeshSet(backend, lambda obj_id: self.models.load(int(obj_id)), self.max_meshes)
        return self._meshes

    @property
    def backend(self) -> RenderBackend:
        """The process-local render backend (its ``torch_device`` is where the renders live)."""
        return self.meshes.backend

    def render(self, obj_ids: Sequence[int], T_cam_obj: Any, K_crop: Any) -> dict[str, torch.Tensor]:
        """Raw renders of N hypotheses: ``rgb`` (N, 3, S, S) float32 [0, 1], ``xyz`` (N, 3, S, S) float32
        camera-frame metres, ``mask`` (N, 1, S, S) bool; all 0 off the object.

        ``T_cam_obj`` (N, 4, 4) metres and ``K_crop`` (N, 3, 3) as arrays or tensors (any device).
        """
        keys = self.meshes.ensure(int(i) for i in obj_ids)
        return self.backend.render_crops(keys, as_float64(T_cam_obj), as_float64(K_crop), self.size, self.ambient)

    def render_inputs(self, obj_ids: Sequence[int], T_hyp: Any, K_crop: Any, radius: Any,
                      xyz: XyzRule | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """A network's rendered input (N, 6, S, S) float32 (RGB, normalised xyz) and its mask (N, 1, S, S); ``xyz``
        overrides this renderer's xyz rule (another network's)."""
        keys = self.meshes.ensure(int(i) for i in obj_ids)
        return render_inputs(self.backend, keys, T_hyp, K_crop, self.size, radius, self.ambient, self.clip,
                             self.shading, xyz or self.xyz)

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
