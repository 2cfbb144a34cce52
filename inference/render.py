"""Hypothesis renders for inference: meshes given by the user (not a dataset's ``models/``), rendered
into crop windows exactly as training renders them.

The backend is the one the networks were trained with (the exported folder's ``input.render_backend``,
built by :func:`posenet.render.make_backend`); meshes are registered by their content key through a
:class:`posenet.render.MeshSet`, and the network input is made by :func:`posenet.render.render_inputs`,
the function training's ``HypothesisRenderer`` uses too.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from dataset.mesh import MeshModel
from posenet.crops import XYZ_CLIP, XyzRule
from posenet.render import DEFAULT_BACKEND, MeshSet, RenderBackend, make_backend, render_inputs
from posenet.render.shading import Shading


class CropRenderer:
    """Renders :class:`dataset.mesh.MeshModel` hypotheses into crop windows on ``device``.

    Args:
        device: ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
        ambient: ambient fraction of the headlight shading (training's ``data.render.ambient``).
        backend: a name of :data:`posenet.render.BACKENDS` (the networks' ``input.render_backend``).
    """

    def __init__(self, device: str = "cpu", ambient: float = 0.3, backend: str = DEFAULT_BACKEND):
        self.meshes = MeshSet(make_backend(backend, str(device)))
        self.ambient = float(ambient)

    @property
    def backend(self) -> RenderBackend:
        """The render backend (meshes keyed by ``MeshModel.key``); also what ``geometry.metrics.vsd`` renders with."""
        return self.meshes.backend

    @property
    def torch_device(self) -> torch.device:
        """Device of the returned tensors."""
        return self.backend.torch_device

    def add(self, mesh: MeshModel) -> str:
        """Register ``mesh`` once (by its content key); returns the key."""
        return self.meshes.add(mesh.key, mesh)

    def render_inputs(self, keys: Sequence[str], T: np.ndarray, K_crop: np.ndarray, size: int,
                      radius: torch.Tensor, clip: float = XYZ_CLIP, xyz: XyzRule | None = None,
                      shading: Shading | None = None) -> torch.Tensor:
        """Rendered network input (N, 6, size, size): RGB [0, 1] then normalised xyz, 0 off the object.

        ``T`` (N, 4, 4) hypotheses ``T_cam_obj`` (metres), ``K_crop`` (N, 3, 3), ``radius`` (N,) metres; ``xyz`` and
        ``shading`` as :func:`posenet.render.render_inputs` (None: whole-pixel clip at ``clip``, the headlight at
        this renderer's ``ambient``).
        """
        return render_inputs(self.backend, keys, T, K_crop, size, radius, self.ambient, clip, shading, xyz)[0]

    def render_full(self, keys: Sequence[str], T: np.ndarray, K: np.ndarray, width: int, height: int,
                    outputs: Sequence[str] = ("depth", "mask")) -> dict[str, np.ndarray]:
        """Full-image renders as numpy arrays (for overlays and VSD); see ``RenderBackend.render``."""
        return self.backend.render(list(keys), np.asarray(T, dtype=np.float64), K, width, height, outputs=outputs,
                                   ambient=self.ambient)
