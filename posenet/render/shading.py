"""How a hypothesis render is shaded into the network's RGB input: the one place shading models are defined.

Two models (``Shading.model``), one per preprocessing profile (``posenet.profiles``):

* ``headlight`` (profile ``fpsynth``): ``albedo * (ambient + (1 - ambient) * max(0, n . l))``, ``n`` the flat face
  normal turned towards the camera and ``l`` the direction to a light at the camera centre; the render backend
  shades this itself (``RenderBackend.render_crops(..., ambient)``).
* ``camera_light`` (profile ``foundationpose``, the released renders): smooth vertex normals, a directional light
  along the camera's viewing axis, brighter than albedo and clipped::

      rgb = clip(albedo * (ambient + diffuse * clip(-n_z, 0, 1)), 0, 1)      ambient 0.8, diffuse 0.5

  with ``n`` the camera-frame vertex normals interpolated over the triangle (the released code interpolates the
  per-vertex ``clip(-n_z, 0, 1)``; the two agree except on triangles whose vertex normals point both towards and
  away from the camera). Here the backend renders the albedo (``ambient = 1``) and the normals (``normals=True``),
  and :meth:`Shading.shade` combines them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

ShadingModel = Literal["headlight", "camera_light"]


@dataclass(frozen=True)
class Shading:
    """A shading model and its weights (module docstring); ``ambient`` and ``diffuse`` are fractions of the albedo."""

    model: ShadingModel = "headlight"
    ambient: float = 0.3
    diffuse: float = 0.0

    def __post_init__(self) -> None:
        if self.model not in ("headlight", "camera_light"):
            raise ValueError(f"Shading.model must be 'headlight' or 'camera_light', got {self.model!r}")
        if not 0.0 <= self.ambient <= (1.0 if self.model == "headlight" else 10.0) or self.diffuse < 0:
            raise ValueError(f"Shading: ambient must lie in [0, 1] for headlight ([0, 10] otherwise) and diffuse "
                             f">= 0, got {self}")

    @property
    def needs_normals(self) -> bool:
        """Whether the backend must render normals (and the albedo, ``ambient = 1``) for :meth:`shade`."""
        return self.model != "headlight"

    @property
    def backend_ambient(self) -> float:
        """The ``ambient`` to pass to ``RenderBackend.render_crops``: the headlight's, or 1 (the plain albedo)."""
        return self.ambient if self.model == "headlight" else 1.0

    def shade(self, out: dict[str, torch.Tensor]) -> torch.Tensor:
        """The shaded RGB (N, 3, S, S) in [0, 1] from a backend's ``render_crops`` output (module docstring)."""
        if self.model == "headlight":
            return out["rgb"]
        light = (-out["normal"][:, 2:3]).clamp(0.0, 1.0)
        rgb = (out["rgb"] * (self.ambient + self.diffuse * light)).clamp(0.0, 1.0)
        return rgb * out["mask"]
