"""A dataset's ``models/`` for training: per-``obj_id`` sizes, symmetries and meshes (registered into renderers by
:class:`posenet.render.MeshSet`).

Everything is read by the dataset layer, in metres: ``models_info.json`` entries by
:func:`dataset.models.model_info` (the object radius used everywhere in training is ``diameter / 2``),
symmetries by :func:`dataset.models.symmetry_rotations`, and meshes by :func:`dataset.mesh.load_bop_model`
as :class:`dataset.mesh.MeshModel` (per-vertex UVs in the OBJ convention, v = 0 at the texture's bottom row,
with the texture PNG named in the PLY).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from dataset.layout import MODELS_INFO
from dataset.mesh import MeshModel, load_bop_model
from dataset.models import HYPOTHESIS_SYMMETRY_STEPS, ModelInfo, model_info, read_models_info, symmetry_rotations


class ObjectModels:
    """Read-only view of ``models_dir``: sizes and symmetries per obj_id, meshes on demand (not cached here)."""

    def __init__(self, models_dir: str | os.PathLike):
        self.dir = Path(models_dir)
        if not (self.dir / MODELS_INFO).is_file():
            raise FileNotFoundError(f"{self.dir / MODELS_INFO} not found: is this a dataset's models/ folder "
                                    "(written by pipelines/generate.py)?")
        self.info: dict[int, dict[str, Any]] = read_models_info(self.dir)
        """The entries as stored (BOP, mm); :meth:`model_info` reads one as metres."""

    def __contains__(self, obj_id: int) -> bool:
        return int(obj_id) in self.info

    def entry(self, obj_id: int) -> dict[str, Any]:
        """The object's ``models_info.json`` entry as stored (BOP, mm)."""
        try:
            return self.info[int(obj_id)]
        except KeyError:
            raise KeyError(f"obj_id {obj_id} is not in {self.dir / MODELS_INFO}") from None

    def model_info(self, obj_id: int) -> ModelInfo:
        """The object's entry in metres."""
        return model_info(self.entry(obj_id))

    def diameter(self, obj_id: int) -> float:
        """Largest vertex distance, metres."""
        return self.model_info(obj_id).diameter

    def radius(self, obj_id: int) -> float:
        """Half the diameter, metres: the length unit of normalized xyz maps and of refiner ``dt``."""
        return 0.5 * self.diameter(obj_id)

    def radii(self, obj_ids: Iterable[int]) -> np.ndarray:
        """(N,) float64 radii, metres."""
        return np.array([self.radius(i) for i in obj_ids], dtype=np.float64)

    def symmetries(self, obj_id: int, continuous_steps: int = HYPOTHESIS_SYMMETRY_STEPS) -> np.ndarray:
        """Object-frame symmetry rotations (S, 3, 3), identity included: :func:`dataset.models.symmetry_rotations`
        of the object's entry (a continuous symmetry sampled every ``360 / continuous_steps`` degrees; the
        default is the density of the hypotheses' rotation errors)."""
        return symmetry_rotations(self.entry(obj_id), continuous_steps)

    def load(self, obj_id: int) -> MeshModel:
        """Read the model's PLY (and texture) from disk; its diameter is the ``models_info.json`` one."""
        return load_bop_model(self.dir, int(obj_id), check_scale=False, diameter=self.diameter(obj_id))
