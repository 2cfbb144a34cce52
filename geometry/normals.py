"""Smooth vertex normals of a triangle mesh: the one formula behind the renderer's ``normal`` output, the BOP
PLY writer's ``nx ny nz``, the USD export and the model-free mesh."""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["vertex_normals"]


def vertex_normals(vertices: ArrayLike, faces: ArrayLike) -> np.ndarray:
    """(V, 3) float64 unit normals: area-weighted sum of the incident faces' normals (counter-clockwise = outward).

    ``vertices`` (V, 3), any unit; ``faces`` (F, 3) vertex indices. A vertex touched by no face (or only
    degenerate ones) gets (0, 0, 0).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 * area
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], face_n)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
