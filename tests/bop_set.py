"""A BOP dataset's objects made by the tests: meshes in mm with ``models_info.json`` and symmetries.

Three objects whose obj_ids are not 1..3 (BOP subsets such as LM-O keep their parent's ids):

* 3: an asymmetric L-shaped block, vertex-coloured, its origin off its bounding-box centre (the frame must be kept);
* 7: a cylinder, continuous symmetry about z (with an offset of 0), a face mesh of 64 sections;
* 12: a box of unequal sides, two discrete symmetries (180 deg about z and about x).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from dataset.models import models_info_entry, write_models_info
from dataset.ply import write_ply_model

OBJ_IDS = (3, 7, 12)


def bop_meshes() -> dict[int, trimesh.Trimesh]:
    """The three objects in metres, in their BOP frames."""
    a = trimesh.creation.box((0.08, 0.05, 0.03))
    b = trimesh.creation.box((0.03, 0.03, 0.04))
    b.apply_translation((0.025, 0.01, 0.03))
    ell = trimesh.util.concatenate([a, b])
    ell.apply_translation((0.004, -0.006, 0.002))  # BOP frames need not be centred on the box
    lo, hi = ell.bounds
    ell.visual.vertex_colors = np.concatenate(
        [((ell.vertices - lo) / (hi - lo) * 200 + 30).astype(np.uint8), np.full((len(ell.vertices), 1), 255, np.uint8)], 1)
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.09, sections=64)
    box = trimesh.creation.box((0.1, 0.06, 0.04))
    return {3: ell, 7: cyl, 12: box}


def bop_symmetries() -> dict[int, dict | None]:
    """BOP symmetries in metres (models_info_entry writes them in mm)."""
    rz, rx = np.diag([-1.0, -1.0, 1.0, 1.0]), np.diag([1.0, -1.0, -1.0, 1.0])
    return {3: None, 7: {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]},
            12: {"symmetries_discrete": [rz.ravel(), rx.ravel()]}}


def write_bop_objects(root: str | Path, models: str = "models") -> Path:
    """``root/{models}/obj_{id:06d}.ply`` (binary, mm, the L-block with vertex colours) and ``models_info.json``."""
    root = Path(root)
    folder = root / models
    folder.mkdir(parents=True, exist_ok=True)
    entries = {}
    for obj_id, mesh in bop_meshes().items():
        colors = np.asarray(mesh.visual.vertex_colors)[:, :3] if mesh.visual.kind == "vertex" else None
        write_ply_model(folder / f"obj_{obj_id:06d}.ply", mesh.vertices, mesh.faces, vertex_colors=colors)
        entries[obj_id] = models_info_entry(mesh.vertices, bop_symmetries()[obj_id])
    write_models_info(folder, entries)
    return root
