"""Collision shapes of an object, computed without Blender: the few-vertex hull that stands in for a smooth convex
mesh's own (:func:`support_hull`) and the volumes that give an object its mass."""
from __future__ import annotations

import functools

import numpy as np
import trimesh

from geometry.rotations import icosphere_vertices


def support_hull(vertices: np.ndarray, subdivisions: int) -> tuple[np.ndarray, np.ndarray, float] | None:
    """A convex hull of few vertices that, grown by a margin, holds the convex hull of ``vertices`` (V, 3).

    Its vertices are the farthest of ``vertices`` along each direction of an icosphere of ``subdivisions``
    (642 directions at 3): at most that many, where a smooth 20k-face mesh's own hull has thousands, and Bullet's
    cost of a contact grows with the vertices of the hulls it tests (a pile's narrow phase). Being a subset of the
    points, it lies inside their hull; ``reach`` is how far the hull of ``vertices`` reaches beyond it: the most by
    which its support function exceeds the subset's, over the subset hull's facet normals (where a left-out vertex
    stands over a facet). The subset's hull grown by a collision margin of ``reach`` then holds the object up to
    about 0.1 % of its size (what the scene's own collision margin covers): objects rest on it up to ``reach``
    apart, not sunk in.

    Returns (points (P, 3), triangles (T, 3) of their hull, reach in the units of ``vertices``), or None for
    points without a volume (flat: no hull to stand in for).
    """
    from scipy.spatial import ConvexHull, QhullError

    try:
        outline = vertices[ConvexHull(vertices).vertices]  # only hull vertices are ever farthest along a direction
        points = outline[np.unique(np.argmax(outline @ _directions(subdivisions), axis=0))]
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return None
    faces = hull.simplices
    check = np.ascontiguousarray(hull.equations[:, :3].T)
    reach = float(np.max((outline @ check).max(axis=0) - (points @ check).max(axis=0)))
    return points.astype(np.float64), faces.astype(np.int64), max(0.0, reach)


@functools.lru_cache(maxsize=8)
def _directions(subdivisions: int) -> np.ndarray:
    """(3, N) unit directions: an icosphere's vertices."""
    return np.ascontiguousarray(icosphere_vertices(subdivisions).T)


def convex_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume (m^3) of a closed triangle mesh from the divergence theorem (sign-free)."""
    tri = vertices[faces]
    return abs(float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6.0)


def mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume (m^3): enclosed when the mesh is closed (watertight), its convex hull's otherwise."""
    m = trimesh.Trimesh(vertices, faces, process=True)
    return abs(float(m.volume)) if m.is_watertight else float(m.convex_hull.volume)
