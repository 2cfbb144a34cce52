"""One asset of a library: its source mesh normalised and written as ``assets/KEY/``, and its library entry.

:func:`process_asset` is what :mod:`assets.build` runs in a worker process per asset: load the source (a mesh
file, a procedural shape or a BOP model), normalise it (:mod:`assets.normalize`), write the visual and
collision OBJs (and the convex decomposition, :mod:`assets.decompose`) into a hidden folder, and put that
folder in place whole (:func:`dataset.io.replace_dir`).
"""
from __future__ import annotations

import shutil
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from assets.decompose import decompose
from assets.library import stable_split
from assets.normalize import MeshRejected, NormalizeOptions, decimate, load_asset_mesh, normalize_mesh
from assets.sources import SourceAsset
from dataset.io import make_temp_dir, replace_dir
from dataset.models import scale_symmetries

__all__ = ["has_texture_image", "has_vertex_colors", "process_asset"]

NO_SYMMETRIES = {"symmetries_continuous": [], "symmetries_discrete": []}


def _load_source_mesh(asset: SourceAsset) -> tuple[trimesh.Trimesh, dict]:
    """The source mesh and its symmetries in its own units and frame (BOP: mm, from ``models_info.json``)."""
    if asset.procedural is not None:
        from assets.procedural import generate

        obj = generate(*asset.procedural)
        return obj.mesh, obj.symmetries
    mesh = load_asset_mesh(asset.mesh_path)
    if asset.bop is not None:
        info = asset.bop.info
        return mesh, {k: info.get(k) or [] for k in NO_SYMMETRIES}
    return mesh, NO_SYMMETRIES


def _bop_record(asset: SourceAsset, diameter_source: float) -> dict[str, Any]:
    """The library entry's ``bop`` field: obj_id, dataset, true diameter in metres (the model's, BOP models being in
    mm). A ``models_info.json`` diameter far from the model's means the model is not in mm: rejected."""
    listed = float(asset.bop.info.get("diameter") or 0.0)
    if listed > 0 and not 0.95 < diameter_source / listed < 1.05:
        raise MeshRejected(f"{Path(asset.mesh_path).name}: the mesh's diameter is {diameter_source:.6g} units, "
                           f"models_info.json says {listed:.6g} mm: BOP models are in millimetres")
    return {"dataset": asset.bop.dataset, "obj_id": asset.bop.obj_id, "diameter_m": diameter_source / 1000.0,
            "models_info_diameter_mm": listed or None}


def has_texture_image(mesh: trimesh.Trimesh) -> bool:
    """True when the mesh has UVs and a real texture image (trimesh puts a tiny placeholder on bare UVs)."""
    if getattr(mesh.visual, "uv", None) is None:
        return False
    material = getattr(mesh.visual, "material", None)
    image = getattr(material, "image", None)
    if image is None and hasattr(material, "baseColorTexture"):
        image = material.baseColorTexture
    return image is not None and min(image.size) > 4


def has_vertex_colors(mesh: trimesh.Trimesh) -> bool:
    """True when the mesh carries per-vertex colours (BOP models without a texture, e.g. LINEMOD's)."""
    return getattr(mesh.visual, "kind", None) == "vertex"


def _export_obj(mesh: trimesh.Trimesh, directory: Path, stem: str, colors: bool = False) -> tuple[str, str | None]:
    """Write ``stem.obj`` (+ ``stem.mtl`` and ``stem.png`` when textured) in ``directory``; ``colors``: an untextured
    mesh's vertex colours too (``v x y z r g b``, which Blender imports as its ``Color`` attribute)."""
    from trimesh.exchange.obj import export_obj

    textured = has_texture_image(mesh)
    if textured:
        material = mesh.visual.material
        if not isinstance(material, trimesh.visual.material.SimpleMaterial):
            material = material.to_simple()
        mesh = mesh.copy()
        mesh.visual.material = material
        material.name = stem
        text, files = export_obj(mesh, include_texture=True, return_texture=True, mtl_name=f"{stem}.mtl",
                                 include_normals=False)
        texture_name = None
        for name, data in files.items():
            if name.endswith(".mtl"):
                continue
            texture_name = f"{stem}{Path(name).suffix or '.png'}"
            (directory / texture_name).write_bytes(data)
            mtl = files[f"{stem}.mtl"].decode().replace(name, texture_name)
            files[f"{stem}.mtl"] = mtl.encode()
        (directory / f"{stem}.mtl").write_bytes(files[f"{stem}.mtl"])
        (directory / f"{stem}.obj").write_text(text)
        return f"{stem}.obj", texture_name
    has_uv = getattr(mesh.visual, "uv", None) is not None
    keep_colors = colors and not has_uv and has_vertex_colors(mesh)
    plain = mesh.copy()
    if has_uv:  # keep UVs for later texturing, drop the material
        plain.visual = trimesh.visual.TextureVisuals(uv=mesh.visual.uv)
    elif not keep_colors:
        plain.visual = trimesh.visual.ColorVisuals()
    text = export_obj(plain, include_texture=False, include_normals=False, include_color=keep_colors)
    (directory / f"{stem}.obj").write_text(text)
    return f"{stem}.obj", None


def process_asset(asset: SourceAsset, lib_root: str, opts: NormalizeOptions, key: str,
                  val_fraction: float, split_seed: int, hull_cache: str | None = None) -> dict[str, Any]:
    """Normalize one asset and write ``assets/KEY/``; returns its library entry. Runs in a worker process.

    ``hull_cache``: the folder of cached convex decompositions (:mod:`assets.decompose`; None = no cache)."""
    t0 = time.perf_counter()
    mesh, symmetries = _load_source_mesh(asset)
    reference = asset.bop is not None  # a dataset's own model: frame, parts and look kept
    raw_center = mesh.bounds.mean(axis=0) if len(mesh.vertices) and not reference else np.zeros(3)
    norm = normalize_mesh(mesh, replace(opts, fuse_parts=opts.fuse_parts or asset.fuse_parts,
                                        keep_model=opts.keep_model or reference))
    bop = _bop_record(asset, 1.0 / norm.scale_to_unit) if reference else None
    final = Path(lib_root) / "assets" / key
    tmp = make_temp_dir(final.parent, prefix=f".{key}.")
    try:
        visual, texture = _export_obj(norm.visual, tmp, "visual", colors=reference)
        collision, _ = _export_obj(norm.collision, tmp, "collision")
        convex_parts = None
        decomposition = {"method": "convex_hull", "fallback": None, "hulls": 1, "vertices": None, "seconds": 0.0,
                         "cached": False}  # a convex shape collides as its own hull
        if not norm.convex:
            # V-HACD's time grows with the input; a coarse copy is plenty for hulls
            coarse = decimate(norm.collision, opts.decomposition_faces, keep_uv=False)
            decomposition = decompose(coarse, tmp / "convex_parts.obj", opts.hull_budget,
                                      Path(hull_cache) if hull_cache else None)
            convex_parts = "convex_parts.obj"
        replace_dir(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    rel = f"assets/{key}/"
    entry = {
        "key": key, "category": asset.category, "source": asset.source, "source_id": asset.source_id,
        "license": asset.license,
        "files": {"visual": rel + visual, "texture": rel + texture if texture else None,
                  "collision": rel + collision, "convex_parts": rel + convex_parts if convex_parts else None},
        "diameter": norm.diameter, "scale_to_unit": norm.scale_to_unit, "extents": norm.extents,
        "bounding_radius": float(np.linalg.norm(np.asarray(norm.visual.vertices), axis=1).max()),
        "watertight": norm.watertight, "convex": norm.convex, "n_convex_parts": decomposition["hulls"],
        "decomposition": decomposition,
        "n_faces": int(len(norm.visual.faces)), "n_faces_collision": int(len(norm.collision.faces)),
        "split": "train" if reference else stable_split(key, val_fraction, split_seed),
        "symmetries": scale_symmetries(symmetries, norm.scale_to_unit, -raw_center),
        "variant_of": None, "notes": norm.notes, "seconds": round(time.perf_counter() - t0, 2),
    }
    if bop is not None:  # a BOP dataset's object: its obj_id, true size, dataset tag, and vertex colours
        entry.update(bop=bop, vertex_colors=has_vertex_colors(norm.visual) and texture is None,
                     box_center=[float(c) for c in norm.visual.bounds.mean(axis=0)])
    return entry
