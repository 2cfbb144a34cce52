"""Hypothesis renders for inference: meshes given by the user (not a dataset's ``models/``), rendered
into crop windows exactly as training renders them.

Training's :class:`training.data.render.HypothesisRenderer` reads meshes from a dataset folder by
obj_id; at inference the mesh comes from the caller, so this wraps the same warp backend
(:func:`training.data.render.make_backend`) and the same normalisation
(:func:`posenet.crops.normalize_xyz`), with meshes registered by their content key.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from inference.inputs import MeshModel
from posenet.crops import XYZ_CLIP, normalize_xyz
from training.data.render import make_backend


class CropRenderer:
    """Renders :class:`inference.inputs.MeshModel` hypotheses into crop windows on ``device``.

    Args:
        device: ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
        ambient: ambient fraction of the headlight shading (training's ``data.render.ambient``).
    """

    def __init__(self, device: str = "cpu", ambient: float = 0.3):
        self.backend = make_backend("warp", str(device))
        self.ambient = float(ambient)

    @property
    def renderer(self):
        """The underlying :class:`geometry.render.MeshRenderer` (meshes keyed by ``MeshModel.key``)."""
        return self.backend.renderer

    @property
    def torch_device(self) -> torch.device:
        """Device of the returned tensors."""
        return self.backend.torch_device

    def add(self, mesh: MeshModel) -> str:
        """Register ``mesh`` once (by its content key); returns the key."""
        if not self.renderer.has_mesh(mesh.key):
            self.renderer.add_mesh(mesh.key, mesh.vertices, mesh.faces, uv=mesh.uv, texture=mesh.texture,
                                   vertex_colors=mesh.vertex_colors if mesh.texture is None else None)
        return mesh.key

    def render_inputs(self, keys: Sequence[str], T: np.ndarray, K_crop: np.ndarray, size: int,
                      radius: torch.Tensor, clip: float = XYZ_CLIP) -> torch.Tensor:
        """Rendered network input (N, 6, size, size): RGB [0, 1] then normalised xyz, 0 off the object.

        ``T`` (N, 4, 4) hypotheses ``T_cam_obj`` (metres), ``K_crop`` (N, 3, 3), ``radius`` (N,) float32
        on the device.
        """
        out = self.backend.render(list(keys), np.asarray(T, dtype=np.float64), np.asarray(K_crop, dtype=np.float64),
                                  int(size), self.ambient)
        t = torch.as_tensor(np.asarray(T)[:, :3, 3], dtype=torch.float32, device=out["xyz"].device)
        xyz = normalize_xyz(out["xyz"], t, radius.to(out["xyz"].device), out["mask"], clip)
        return torch.cat([out["rgb"], xyz], dim=1)

    def render_full(self, keys: Sequence[str], T: np.ndarray, K: np.ndarray, width: int, height: int,
                    outputs: Sequence[str] = ("depth", "mask")) -> dict[str, np.ndarray]:
        """Full-image renders as numpy arrays (for overlays and VSD); see ``MeshRenderer.render``."""
        return self.renderer.render(list(keys), np.asarray(T, dtype=np.float64), K, width, height, outputs=outputs,
                                    ambient=self.ambient)
