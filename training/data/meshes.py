"""A dataset's ``models/``: per-``obj_id`` sizes, symmetries and meshes (registered into renderers by
:class:`posenet.render.MeshSet`).

``models/models_info.json`` (BOP, millimetres) gives each object's diameter; the object radius
used everywhere in training is ``diameter / 2`` in metres. ``models/obj_{obj_id:06d}.ply`` are
read with :func:`dataset.models.read_ply_model` (metres, per-vertex UVs in the OBJ
convention, v = 0 at the texture's bottom row) with the texture PNG named in the PLY beside it.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np
from PIL import Image

from dataset.models import model_file_name, read_models_info, read_ply_model
from geometry.se3 import rotation_about_axis


@dataclass(frozen=True)
class MeshData:
    """One object model, metres: vertices (V, 3), faces (F, 3) int, uv (V, 2) | None, texture (H, W, 3) uint8 | None."""

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None
    texture: np.ndarray | None


class ObjectModels:
    """Read-only view of ``models_dir``: sizes and symmetries per obj_id, meshes on demand (not cached here)."""

    def __init__(self, models_dir: str | os.PathLike):
        self.dir = Path(models_dir)
        if not (self.dir / "models_info.json").is_file():
            raise FileNotFoundError(f"{self.dir}/models_info.json not found: is this a dataset's models/ folder "
                                    "(written by pipelines/generate.py)?")
        self.info: dict[int, dict[str, Any]] = read_models_info(self.dir)

    def __contains__(self, obj_id: int) -> bool:
        return int(obj_id) in self.info

    def _entry(self, obj_id: int) -> dict[str, Any]:
        try:
            return self.info[int(obj_id)]
        except KeyError:
            raise KeyError(f"obj_id {obj_id} is not in {self.dir}/models_info.json") from None

    def diameter(self, obj_id: int) -> float:
        """Largest vertex distance, metres."""
        return float(self._entry(obj_id)["diameter"]) / 1000.0

    def radius(self, obj_id: int) -> float:
        """Half the diameter, metres: the length unit of normalised xyz maps and of refiner ``dt``."""
        return 0.5 * self.diameter(obj_id)

    def radii(self, obj_ids: Iterable[int]) -> np.ndarray:
        """(N,) float64 radii, metres."""
        return np.array([self.radius(i) for i in obj_ids], dtype=np.float64)

    def symmetries(self, obj_id: int, continuous_steps: int = 72) -> np.ndarray:
        """Object-frame symmetry rotations (S, 3, 3), identity included.

        Discrete BOP symmetries give their rotation part; a continuous one about ``axis`` is
        sampled every ``360 / continuous_steps`` degrees, and combined with the discrete ones.
        """
        e = self._entry(obj_id)
        disc = [np.eye(3)] + [np.asarray(s, dtype=np.float64).reshape(4, 4)[:3, :3]
                              for s in e.get("symmetries_discrete") or []]
        conts = [np.eye(3)[None]]
        for s in e.get("symmetries_continuous") or []:
            angles = 2.0 * np.pi * np.arange(continuous_steps) / continuous_steps
            conts.append(rotation_about_axis(np.broadcast_to(np.asarray(s["axis"], float), (continuous_steps, 3)),
                                             angles))
        cont = np.concatenate(conts)
        return np.stack([D @ C for D in disc for C in cont])

    def load(self, obj_id: int) -> MeshData:
        """Read the model's PLY (and texture) from disk."""
        path = self.dir / model_file_name(int(obj_id))
        v, f, uv, tex_name = read_ply_model(path)
        texture = None
        if tex_name is not None and uv is not None:
            tex_path = self.dir / tex_name
            if not tex_path.is_file():
                raise FileNotFoundError(f"{path.name} names texture {tex_name!r}, but {tex_path} does not exist")
            with Image.open(tex_path) as im:
                texture = np.asarray(im.convert("RGB"), dtype=np.uint8)
        return MeshData(v, f.astype(np.int64), uv if texture is not None else None, texture)

