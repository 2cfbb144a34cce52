"""The ``warp`` render backend: :class:`geometry.render.MeshRenderer` (warp ray casting, CPU or CUDA).

One kernel launch per render call, whatever the mix of meshes, textures and intrinsics in the batch.
Meshes keep their texture (with UVs) or else their vertex colours, else render grey.
"""
from __future__ import annotations

from typing import Any, Hashable, Sequence

import numpy as np
import torch


class WarpBackend:
    """:class:`geometry.render.MeshRenderer` behind the :class:`posenet.render.RenderBackend` protocol.

    Args:
        device: ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
    """

    name = "warp"

    def __init__(self, device: str):
        import warp as wp

        from geometry.render import MeshRenderer

        wp.config.quiet = True
        self.renderer = MeshRenderer(device)
        self.torch_device = torch.device(wp.device_to_torch(self.renderer.device))

    def add_mesh(self, key: Hashable, mesh: Any) -> None:
        texture = getattr(mesh, "texture", None)
        self.renderer.add_mesh(key, mesh.vertices, mesh.faces,
                               uv=getattr(mesh, "uv", None) if texture is not None else None, texture=texture,
                               vertex_colors=getattr(mesh, "vertex_colors", None) if texture is None else None)

    def has_mesh(self, key: Hashable) -> bool:
        return self.renderer.has_mesh(key)

    def remove_mesh(self, key: Hashable) -> None:
        self.renderer.remove_mesh(key)

    def render_crops(self, keys: Sequence[Hashable], T_cam_obj: np.ndarray, K: np.ndarray, size: int,
                     ambient: float, normals: bool = False) -> dict[str, torch.Tensor]:
        maps = ("rgb", "xyz") + (("normal",) if normals else ())
        out = self.renderer.render(keys, T_cam_obj, K, size, size, outputs=maps + ("mask",), ambient=ambient,
                                   as_torch=True)
        return {**{k: out[k].permute(0, 3, 1, 2).clone() for k in maps}, "mask": out["mask"][:, None].clone()}

    def render(self, keys: Sequence[Hashable], T_cam_obj: np.ndarray, K: np.ndarray, width: int, height: int,
               outputs: Sequence[str] = ("depth", "mask"), ambient: float = 0.3) -> dict[str, np.ndarray]:
        return self.renderer.render(list(keys), np.asarray(T_cam_obj, dtype=np.float64), K, width, height,
                                    outputs=outputs, ambient=ambient)
