"""UV coordinates for texturing: keep the asset's own UVs when usable, otherwise unwrap with xatlas.

Units and frames are untouched: vertices stay in the normalized asset's object frame (unit diameter).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class UVMesh:
    """A triangle mesh with one UV per vertex (vertices are split along UV seams).

    vertices (N, 3) float64, faces (F, 3) int64, uv (N, 2) float64 (OBJ convention: v up), normals (N, 3) unit
    vertex normals, uv_source "asset" | "xatlas".
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    normals: np.ndarray
    uv_source: str


def uv_area(uv: np.ndarray, faces: np.ndarray) -> float:
    """Total area of the faces in UV space (UV units squared)."""
    a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    return float(0.5 * np.abs(cross).sum())


def mesh_uv(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """The mesh's per-vertex UVs, or None when it has none."""
    uv = getattr(mesh.visual, "uv", None)
    if uv is None:
        return None
    uv = np.asarray(uv, dtype=np.float64)
    if uv.shape != (len(mesh.vertices), 2) or not np.all(np.isfinite(uv)):
        return None
    return uv


def ensure_uv(mesh: trimesh.Trimesh, min_uv_area: float = 1e-6) -> UVMesh:
    """``mesh`` with UVs: its own when their UV-space area exceeds ``min_uv_area``, else an xatlas atlas."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    normals = np.asarray(mesh.vertex_normals, dtype=np.float64)
    uv = mesh_uv(mesh)
    if uv is not None and uv_area(uv, faces) > min_uv_area:
        return UVMesh(vertices, faces, uv, normals, "asset")
    import xatlas
    vmap, new_faces, new_uv = xatlas.parametrize(vertices.astype(np.float32), faces.astype(np.uint32))
    vmap = np.asarray(vmap, dtype=np.int64)
    # normals come from the unsplit mesh so shading stays smooth across the new UV seams
    return UVMesh(vertices[vmap], np.asarray(new_faces, dtype=np.int64), np.asarray(new_uv, dtype=np.float64),
                  normals[vmap], "xatlas")
