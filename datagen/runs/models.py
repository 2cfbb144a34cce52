"""The BOP models of a dataset (``models/``): written once per obj_id as scenes start using it.

A model is the asset's mesh at the obj_id's size (metres in memory, mm in the PLY, ``dataset.models``), with
its texture when it has one (else its own vertex colours, a BOP model's, or the colour Blender paints it), its
``models_info.json`` entry (diameter, box, symmetries, our extras) and, when usd-core is installed, its ``.usda``
twin that the scenes' ``scene.usda`` files reference.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import trimesh

from assets.asset_folder import has_vertex_colors
from assets.library import Library
from assets.normalize import NormalizeOptions
from datagen.catalogue import entries_by_obj_id
from datagen.runs.manifest import read_catalogue
from datagen.scene_sampling import asset_color, display_color
from datagen.scene_spec import CatalogueEntry
from dataset.io import read_json
from dataset.layout import MODELS_INFO, DatasetLayout, model_file_name
from dataset.models import models_info_entry, read_models_info, scale_symmetries, write_models_info
from dataset.ply import write_ply_model
from dataset.usd import model_usd_name, usd_available, write_model_usd

class ModelWriter:
    """Writes BOP models (mm) for obj_ids as scenes start using them, and keeps models_info.json current.

    ``publish(paths)``: called with the files each :meth:`ensure` wrote (a dataset URL's uploads); the models
    ``models_info.json`` already lists are then taken as complete where they were published (their files are not
    in ``out``). ``fetch(asset_keys)``: called before the assets' files are read (a library URL's cache).
    """

    def __init__(self, out: Path, lib: Library, catalogue: list[CatalogueEntry], usd: bool | None = None,
                 publish: Callable[[list[Path]], None] | None = None,
                 fetch: Callable[[list[str]], None] | None = None):
        layout = DatasetLayout(out)
        self.dir = layout.models
        self.dir.mkdir(parents=True, exist_ok=True)
        self.lib = lib
        self.by_id = entries_by_obj_id(catalogue)
        self.info = read_models_info(self.dir) if layout.models_info.exists() else {}
        self.usd = usd_available() if usd is None else usd
        self.publish, self.fetch = publish, fetch
        self._usd_done: set[int] = set(self.info) if publish is not None else set()

    def ensure(self, obj_ids: Iterable[int]) -> None:
        """Write the models of ``obj_ids`` that are not written yet (and their USD twins)."""
        obj_ids = list(obj_ids)
        new = [i for i in obj_ids if i not in self.info]
        if new and self.fetch is not None:
            self.fetch(sorted({self.by_id[i].asset_key for i in new}))
        written: list[Path] = []
        for obj_id in new:
            e = self.by_id[obj_id]
            entry = self.lib.assets[e.asset_key]
            mesh = self._model_mesh(e.asset_key, entry)
            v = np.asarray(mesh.vertices) * e.diameter
            uv = getattr(mesh.visual, "uv", None)
            tex_src = self.lib.path(e.asset_key, "texture")
            tex_name = None
            if tex_src is not None and tex_src.exists() and uv is not None:
                tex_name = model_file_name(obj_id).replace(".ply", tex_src.suffix)
                shutil.copyfile(tex_src, self.dir / tex_name)
                written.append(self.dir / tex_name)
            if tex_name:
                colors = None
            elif has_vertex_colors(mesh):
                colors = np.asarray(mesh.visual.vertex_colors)[:, :3]
            else:
                colors = np.tile(display_color(asset_color(e.asset_key)), (len(v), 1))
            write_ply_model(self.dir / model_file_name(obj_id), v, np.asarray(mesh.faces),
                            uv=np.asarray(uv) if tex_name else None, texture_png_name=tex_name, vertex_colors=colors)
            written.append(self.dir / model_file_name(obj_id))
            sym = scale_symmetries(entry.get("symmetries") or {}, e.diameter, np.zeros(3))
            extras = {"asset_key": e.asset_key, "category": e.category, "variant": e.asset_key != e.original_key,
                      "source": entry.get("source")}
            if entry.get("bop"):
                extras["bop_dataset"] = entry["bop"]["dataset"]
            self.info[obj_id] = models_info_entry(v, sym, extras)
        if self.usd:
            written += self._ensure_usd(obj_ids)
        if new:
            write_models_info(self.dir, self.info)
            written.append(self.dir / MODELS_INFO)  # last: what it lists is there
        if written and self.publish is not None:
            self.publish(written)

    def _model_mesh(self, key: str, entry: dict) -> trimesh.Trimesh:
        """The mesh a model PLY is written from: the asset's decimated copy (``collision``, at most the
        normalization's face budget), unless the asset has a texture that only its visual mesh carries UVs
        for. Texture variants share the original's untextured copy, so without this their models would
        render grey while Blender renders them textured, and the training renders of hypotheses would not
        look like the observed objects. Visual meshes above the face budget keep the untextured copy.
        A BOP dataset's object (``bop``) is its own model, whole, with its texture or vertex colours."""
        if entry.get("bop"):
            return trimesh.load(self.lib.path(key, "visual"), force="mesh", process=False)
        mesh = trimesh.load(self.lib.path(key, "collision"), force="mesh", process=False)
        tex, visual = self.lib.path(key, "texture"), self.lib.path(key, "visual")
        if (getattr(mesh.visual, "uv", None) is None and tex is not None and tex.exists() and visual is not None
                and int(entry.get("n_faces", 0)) <= NormalizeOptions().face_budget):
            textured = trimesh.load(visual, force="mesh", process=False)
            if getattr(textured.visual, "uv", None) is not None:
                return textured
        return mesh

    def _ensure_usd(self, obj_ids: Iterable[int]) -> list[Path]:
        """``obj_XXXXXX.usda`` beside each PLY (the mesh that ``scene.usda`` files reference); the files written."""
        written = []
        for obj_id in obj_ids:
            if obj_id in self._usd_done:
                continue
            if not (self.dir / model_usd_name(obj_id)).exists():
                write_model_usd(self.dir / model_file_name(obj_id), self.dir / model_usd_name(obj_id))
                written.append(self.dir / model_usd_name(obj_id))
            self._usd_done.add(obj_id)
        return written


def rewrite_models(out: str | os.PathLike) -> list[int]:
    """Write the BOP models of dataset ``out`` again from its library (the ``library`` of ``dataset.json``):
    every obj_id in ``models/models_info.json`` gets its PLY, texture, info entry and USD rewritten.

    For datasets made before texture variants' models carried their textures; scenes, shards and
    labels are untouched (they never depend on the model files). Returns the rewritten obj_ids.
    """
    layout = DatasetLayout(out)
    manifest = read_json(layout.manifest, "dataset manifest")
    lib = Library.open(manifest["library"])
    writer = ModelWriter(layout.root, lib, read_catalogue(layout.root))
    obj_ids = sorted(int(k) for k in writer.info)
    unknown = [i for i in obj_ids if i not in writer.by_id]
    if unknown:
        raise ValueError(f"{layout.models_info} lists obj_ids {unknown[:5]} missing from {layout.objects.name}")
    writer.info = {}
    if writer.usd:
        for obj_id in obj_ids:
            (writer.dir / model_usd_name(obj_id)).unlink(missing_ok=True)
    writer.ensure(obj_ids)
    return obj_ids
