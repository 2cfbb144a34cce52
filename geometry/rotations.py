"""Rotation sampling: icosphere / Fibonacci viewpoints x in-plane angles, farthest-point
selection and symmetry-aware de-duplication of rotations.

Rotations are ``R_cam_obj`` (3, 3): they map object-frame directions into the OpenCV
camera frame (x right, y down, z forward). Angles in radians.

Object symmetries are given as a list of 3x3 rotations ``S`` of the object frame
(BOP's discrete symmetries, rotation part only); ``R @ S`` looks the same as ``R``.
The symmetric distance between two rotations is ``min_S angle(S^T R1^T R2)``; the
identity is always included.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from geometry.camera import look_at
from geometry.se3 import geodesic_distance, rotation_about_axis

_GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


def icosphere_vertices(subdivisions: int) -> np.ndarray:
    """Unit vertices (N, 3) of an icosahedron whose faces are split in four ``subdivisions`` times.

    N = 10 * 4**subdivisions + 2: 12, 42, 162, 642, ... The order is deterministic:
    the 12 icosahedron vertices first, then edge midpoints in creation order.
    """
    if subdivisions < 0:
        raise ValueError(f"icosphere_vertices: subdivisions must be >= 0, got {subdivisions}")
    verts, faces = _icosahedron()
    verts = list(verts)
    for _ in range(subdivisions):
        midpoint: dict[tuple[int, int], int] = {}

        def mid(a: int, b: int) -> int:
            key = (min(a, b), max(a, b))
            if key not in midpoint:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                midpoint[key] = len(verts) - 1
            return midpoint[key]

        new_faces = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new_faces += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new_faces
    return np.array(verts)


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` near-uniform unit vectors (n, 3) on a Fibonacci spiral (z from near +1 to near -1)."""
    if n < 1:
        raise ValueError(f"fibonacci_sphere: n must be >= 1, got {n}")
    i = np.arange(n, dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * _GOLDEN_ANGLE
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def view_directions(n_views: int) -> np.ndarray:
    """``n_views`` unit directions (n_views, 3): an icosphere when n_views = 10 * 4**k + 2, else Fibonacci."""
    if n_views < 1:
        raise ValueError(f"view_directions: n_views must be >= 1, got {n_views}")
    k, count = 0, 12
    while count < n_views:
        k, count = k + 1, 10 * 4 ** (k + 1) + 2
    return icosphere_vertices(k) if count == n_views else fibonacci_sphere(n_views)


def viewpoint_rotations(n_views: int = 42, n_inplane: int = 12) -> np.ndarray:
    """Rotations ``R_cam_obj`` (n_views * n_inplane, 3, 3) covering SO(3), view-major.

    For view i, the camera sits at ``c = r * d_i`` in the object frame (``d_i`` from
    ``view_directions``, any distance r > 0) and looks at the object origin, aimed
    as ``geometry.camera.look_at(c, 0, up=+z_obj)`` does. Entry ``i * n_inplane + k``
    then rolls the camera by ``theta_k = 2 pi k / n_inplane`` about its own z axis:
    ``R_cam_obj = Rz(theta_k)^T @ R_obj_cam_aim^T``, i.e. ``look_at(..., roll=theta_k)``.

    Hence row 2 of every ``R_cam_obj`` (the camera z axis in the object frame) is
    ``-d_i``, and with ``T_cam_obj = [R_cam_obj | (0, 0, r)]`` the object origin is
    at distance r on the optical axis (it projects to the principal point).
    """
    if n_inplane < 1:
        raise ValueError(f"viewpoint_rotations: n_inplane must be >= 1, got {n_inplane}")
    dirs = view_directions(n_views)
    aim = np.stack([look_at(d, np.zeros(3))[:3, :3] for d in dirs])  # R_obj_cam
    theta = 2.0 * np.pi * np.arange(n_inplane) / n_inplane
    roll = rotation_about_axis(np.array([0.0, 0.0, 1.0]), theta)  # (n_inplane, 3, 3)
    R_obj_cam = aim[:, None] @ roll[None]
    return np.swapaxes(R_obj_cam, -1, -2).reshape(-1, 3, 3)


def symmetric_distance(R1: ArrayLike, R2: ArrayLike, symmetries: Sequence[ArrayLike] | None = None) -> np.ndarray:
    """Geodesic distance (rad) up to object symmetry: ``min_S angle(S^T R1^T R2)``; batch dims broadcast."""
    R1 = np.asarray(R1, dtype=np.float64)
    R2 = np.asarray(R2, dtype=np.float64)
    S = symmetry_stack(symmetries)
    # (R1 S)^T R2 = S^T R1^T R2; put the symmetry axis last in the result.
    d = geodesic_distance(R1[..., None, :, :] @ S, R2[..., None, :, :])
    return d.min(axis=-1)


def farthest_rotation_selection(
    rotations: ArrayLike,
    n: int,
    start: int = 0,
    symmetries: Sequence[ArrayLike] | None = None,
) -> np.ndarray:
    """Indices (n,) chosen from ``rotations`` (N, 3, 3) by greedy farthest-point sampling.

    Starts at index ``start``; each next pick maximises its minimum (symmetric)
    geodesic distance to the picks so far; ties go to the lowest index. Indices are
    distinct; once every remaining rotation duplicates a pick, the rest are taken
    in index order.
    """
    R = _as_rotations(rotations, "farthest_rotation_selection")
    N = len(R)
    if not 0 <= n <= N:
        raise ValueError(f"farthest_rotation_selection: n must be in [0, {N}] (number of rotations), got {n}")
    if not 0 <= start < N:
        raise ValueError(f"farthest_rotation_selection: start must be in [0, {N}), got {start}")
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    picks = [start]
    min_d = symmetric_distance(R[start], R, symmetries)
    min_d[start] = -np.inf
    while len(picks) < n:
        nxt = int(np.argmax(min_d))
        picks.append(nxt)
        min_d = np.minimum(min_d, symmetric_distance(R[nxt], R, symmetries))
        min_d[nxt] = -np.inf
    return np.array(picks, dtype=np.int64)


def cluster_rotations(
    rotations: ArrayLike,
    threshold_rad: float,
    symmetries: Sequence[ArrayLike] | None = None,
) -> np.ndarray:
    """Indices (sorted) of a subset of ``rotations`` (N, 3, 3) with no two closer than ``threshold_rad``.

    Greedy in input order: a rotation is kept unless its symmetric geodesic distance
    to an earlier kept one is below the threshold. Sort the input by score first to
    keep the best of each cluster.
    """
    R = _as_rotations(rotations, "cluster_rotations")
    if threshold_rad < 0:
        raise ValueError(f"cluster_rotations: threshold_rad must be >= 0, got {threshold_rad}")
    remaining = np.ones(len(R), dtype=bool)
    kept = []
    while np.any(remaining):
        i = int(np.argmax(remaining))  # first remaining index
        kept.append(i)
        remaining &= symmetric_distance(R[i], R, symmetries) >= threshold_rad
        remaining[i] = False
    return np.array(kept, dtype=np.int64)


def symmetry_stack(symmetries: Sequence[ArrayLike] | ArrayLike | None, size: int = 3, name: str = "symmetries",
                   add_identity: bool = True) -> np.ndarray:
    """A set of symmetries as an (S, size, size) stack: rotations (``size`` 3) or object-frame rigid transforms in
    metres (``size`` 4, BOP's). None or an empty list is the identity alone; one matrix is a set of one.

    ``add_identity``: put the identity first when the set lacks it (a symmetry set holds it; the BOP metrics
    take the set as given, since :func:`geometry.metrics.symmetry_transforms` already starts with it).
    """
    eye = np.eye(size)[None]
    if symmetries is None or len(symmetries) == 0:
        return eye
    S = np.asarray(symmetries, dtype=np.float64)
    if S.ndim == 2:
        S = S[None]
    if S.ndim != 3 or S.shape[1:] != (size, size):
        what = ("3x3 rotations (use the rotation part of BOP's 4x4)" if size == 3
                else f"{size}x{size} transforms in metres")
        raise ValueError(f"{name} must be a list of {what}, got shape {np.shape(symmetries)}")
    if not add_identity:
        return S
    has_identity = np.any(np.all(np.abs(S - np.eye(size)) < 1e-9, axis=(1, 2)))
    return S if has_identity else np.concatenate([eye, S])


def _as_rotations(rotations: ArrayLike, name: str) -> np.ndarray:
    R = np.asarray(rotations, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(f"{name}: rotations must have shape (N, 3, 3), got {R.shape}")
    return R


def _icosahedron() -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """Unit icosahedron: 12 vertices (cyclic permutations of (0, +-1, +-phi)) and 20 outward faces."""
    p = (1.0 + np.sqrt(5.0)) / 2.0
    v = np.array([
        [-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0],
        [0, -1, p], [0, 1, p], [0, -1, -p], [0, 1, -p],
        [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1],
    ], dtype=np.float64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    faces = [
        (0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11),
        (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8),
        (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9),
        (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1),
    ]
    return v, faces
