"""Model-free objects: a mesh reconstructed from posed RGB-D reference views, usable wherever a mesh is accepted.

    from inference import ModelFreeObject, PoseEstimator
    obj = ModelFreeObject.build("refs/")             # or ModelFreeObject.load("recon/")
    obj.save("recon/")
    est.register(rgb, depth, K, mask, obj)           # a ModelFreeObject is a mesh to every API that takes one

The reconstruction (``posenet.modelfree``: the neural object field, marching cubes, colours from the views) lives
in the references' frame (module docstring of ``posenet.modelfree.references``), so a pose estimated with it is the
pose of that frame. A saved folder::

    DIR/
      model.ply                 the mesh in metres with vertex colours (``load_mesh`` / ``register`` read it)
      model.json                diameter and extents (metres), the frame, the views used, the field's settings,
                                losses and timings
      field.safetensors         the trained field's weights (``config`` in model.json rebuilds it)
      models/models_info.json   the same mesh as a BOP model (millimetres), for the dataset layer's readers
      models/obj_{id:06d}.ply   (training's ``ObjectModels``, ``BopDataset``-style model folders)
      preview.png               reference views (top) beside the reconstruction from the same cameras (bottom)

Every file is written atomically; a folder is complete when ``model.json`` (written last) exists.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dataset.io import atomic_path, write_json
from dataset.layout import MODELS, model_file_name
from dataset.mesh import MeshModel, load_mesh, mesh_model
from dataset.models import models_info_entry, write_models_info
from dataset.ply import write_ply_model
from geometry.errors import InputError
from posenet.modelfree.reconstruct import Reconstruction, reconstruct
from posenet.modelfree.references import References, read_references
from posenet.modelfree.train import FieldSettings

__all__ = ["FORMAT", "INFO_FILE", "MODEL_FILE", "ModelFreeObject"]

FORMAT = "fpsynth-modelfree/1"
MODEL_FILE = "model.ply"
INFO_FILE = "model.json"
FIELD_FILE = "field.safetensors"
PREVIEW_FILE = "preview.png"


@dataclass
class ModelFreeObject:
    """A reconstructed object: its :class:`MeshModel` (metres, reference frame) and the record of how it was made.

    Attributes:
        mesh: the mesh, vertex-coloured.
        info: ``model.json``'s content (module docstring).
        reconstruction: the full result (field, history) when built in this process; None when loaded.
        references: the views it was built from (for the preview); None when loaded.
    """

    mesh: MeshModel
    info: dict[str, Any]
    reconstruction: Reconstruction | None = None
    references: References | None = None

    @property
    def diameter(self) -> float:
        """Largest vertex distance, metres."""
        return self.mesh.diameter

    def to_mesh_model(self) -> MeshModel:
        """The mesh: what ``dataset.mesh.load_mesh`` (and so ``PoseEstimator.register``, the tracker and
        evaluation) takes from any object that has this method."""
        return self.mesh

    # ------------------------------------------------------------------------------------------ build
    @classmethod
    def build(cls, references: References | str | os.PathLike, *, obj_id: int | None = None,
              scene_id: int | None = None, settings: FieldSettings | None = None, voxel: float = 0.002,
              max_views: int = 16, device: str = "cpu", progress=None, log=None) -> "ModelFreeObject":
        """Reconstruct from ``references`` (a :class:`References`, or a folder read by
        ``posenet.modelfree.read_references`` with ``obj_id`` and ``scene_id``). ``voxel``: marching-cubes cell in
        metres; other arguments: ``posenet.modelfree.reconstruct``."""
        refs = references if isinstance(references, References) else read_references(references, obj_id, scene_id)
        if not 0.0002 <= float(voxel) <= 0.05:
            raise InputError(f"ModelFreeObject.build: voxel is the marching-cubes cell in metres, 0.0002 .. 0.05; got "
                             f"{voxel!r} (2 mm is 0.002)")
        return cls.from_reconstruction(reconstruct(refs, settings or FieldSettings(), voxel, max_views, device,
                                                   progress, log), refs)

    @classmethod
    def from_reconstruction(cls, rec: Reconstruction, refs: References) -> "ModelFreeObject":
        """The object of a finished :class:`posenet.modelfree.Reconstruction` of ``refs`` (its views, for the
        preview)."""
        mesh = mesh_model(rec.vertices, rec.faces, vertex_colors=rec.colors, where="reconstruction")
        return cls(mesh, _info(rec, refs, mesh), rec, refs)

    # ------------------------------------------------------------------------------------------ files
    def save(self, folder: str | os.PathLike, obj_id: int = 1) -> Path:
        """Write the folder of the module docstring (``obj_id``: the BOP model's id). Returns the folder."""
        import trimesh

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        m = self.mesh
        with atomic_path(folder / MODEL_FILE) as tmp:
            trimesh.Trimesh(m.vertices, m.faces, vertex_colors=m.vertex_colors, process=False).export(tmp)
        models = folder / MODELS
        models.mkdir(exist_ok=True)
        write_ply_model(models / model_file_name(obj_id), m.vertices, m.faces, vertex_colors=m.vertex_colors)
        write_models_info(models, {int(obj_id): models_info_entry(m.vertices, extras={"source": "modelfree"})})
        info = dict(self.info, bop_obj_id=int(obj_id))
        if self.reconstruction is not None:
            from safetensors.torch import save_file

            state = {k: v.detach().cpu().contiguous() for k, v in self.reconstruction.field.state_dict().items()}
            with atomic_path(folder / FIELD_FILE) as tmp:
                save_file(state, str(tmp))
        if self.references is not None:
            from PIL import Image

            from posenet.modelfree.preview import preview_image

            refs = self.references.subset([self.references.view_ids.index(v) for v in self.info["views"]])
            img = preview_image(refs, m.vertices, m.faces, m.vertex_colors)
            with atomic_path(folder / PREVIEW_FILE) as tmp:
                Image.fromarray(img).save(tmp, format="PNG")
        write_json(folder / INFO_FILE, info)
        self.info = info
        return folder

    @classmethod
    def load(cls, folder: str | os.PathLike) -> "ModelFreeObject":
        """Read a folder written by :meth:`save` (its mesh, metres, and ``model.json``)."""
        folder = Path(folder)
        info_path = folder / INFO_FILE
        if not info_path.is_file():
            raise InputError(f"{folder} is not a model-free object folder: {info_path} not found (write one with "
                             "pipelines/reconstruct.py or ModelFreeObject.save)")
        try:
            info = json.loads(info_path.read_text())
        except json.JSONDecodeError as exc:
            raise InputError(f"{info_path} is not valid JSON: {exc}") from None
        if info.get("format") != FORMAT:
            raise InputError(f"{info_path}: format {info.get('format')!r}, expected {FORMAT!r}")
        return cls(load_mesh(folder / MODEL_FILE), info)


def _info(rec: Reconstruction, refs: References, mesh: MeshModel) -> dict[str, Any]:
    v = mesh.vertices
    return {
        "format": FORMAT, "units": "metres",
        "frame": "the references' frame: the world frame of their cam_R_w2c / cam_t_w2c, or the object's frame "
                 "(scene_gt.json poses) when an obj_id was named",
        "source": refs.source, "views": [int(i) for i in rec.view_ids],
        "diameter_m": float(mesh.diameter), "min_m": [float(x) for x in v.min(0)],
        "extents_m": [float(x) for x in v.max(0) - v.min(0)],
        "vertices": int(len(v)), "faces": int(len(mesh.faces)), "voxel_m": float(rec.voxel),
        "seen_fraction": float(rec.seen.mean()), "normaliser": rec.normaliser.to_json(),
        "field": rec.field.args, "settings": rec.settings.to_json(),
        "final_losses": rec.history[-1] if rec.history else {}, "timings_s": rec.timings,
    }
