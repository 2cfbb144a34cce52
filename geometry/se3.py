"""Rotations and rigid transforms: SO(3) exp/log, 4x4 poses, random rotations.

Conventions (see DESIGN.md): angles in radians, lengths in metres, float64.
A pose ``T_a_b`` is a 4x4 homogeneous matrix that maps points expressed in frame
``b`` into frame ``a``: ``p_a = R @ p_b + t``. A rotation vector ``w`` (shape
``(..., 3)``) is axis times angle; its matrix is ``exp([w]x)``. Every function
accepts leading batch dimensions ``...`` and broadcasts them like numpy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from geometry._checks import check_last

# Below this angle (rad) the Rodrigues coefficients use Taylor series: the
# closed forms lose digits to cancellation there.
_SMALL_ANGLE = 1e-4


def skew(v: ArrayLike) -> np.ndarray:
    """Cross-product matrix: ``skew(v) @ x == np.cross(v, x)``; (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=np.float64)
    check_last(v, (3,), "skew: v")
    out = np.zeros(v.shape + (3,), dtype=np.float64)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    out[..., 0, 1], out[..., 0, 2] = -z, y
    out[..., 1, 0], out[..., 1, 2] = z, -x
    out[..., 2, 0], out[..., 2, 1] = -y, x
    return out


def so3_exp(rotvec: ArrayLike) -> np.ndarray:
    """Rotation matrices from rotation vectors (Rodrigues); (..., 3) rad -> (..., 3, 3).

    Stable at and near zero angle (Taylor coefficients below 1e-4 rad).
    """
    w = np.asarray(rotvec, dtype=np.float64)
    check_last(w, (3,), "so3_exp: rotvec")
    theta = np.linalg.norm(w, axis=-1)
    small = theta < _SMALL_ANGLE
    t = np.where(small, 1.0, theta)  # safe divisor; small angles use the series
    t2 = theta * theta
    a = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - np.cos(t)) / (t * t))
    k = skew(w)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_log(R: ArrayLike) -> np.ndarray:
    """Rotation vectors from rotation matrices; (..., 3, 3) -> (..., 3), angle in [0, pi].

    Stable near 0 (series) and near pi (axis from the symmetric part). At exactly
    pi the sign of the axis is arbitrary, as both signs give the same rotation.
    """
    R = np.asarray(R, dtype=np.float64)
    check_last(R, (3, 3), "so3_log: R")
    # R = cos I + sin [a]x + (1 - cos) a a^T; w = sin(theta) * a.
    w = 0.5 * np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    s = np.linalg.norm(w, axis=-1)
    c = np.clip(0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    theta = np.arctan2(s, c)

    # Angles up to pi/2: axis = w / sin(theta), written as w * theta / sin(theta).
    small = theta < _SMALL_ANGLE
    s_safe = np.where(s > 0.0, s, 1.0)
    scale = np.where(small, 1.0 + theta * theta / 6.0, theta / s_safe)
    out = w * scale[..., None]

    # Angles beyond pi/2: sin(theta) is ill-conditioned near pi, so take the axis
    # from (R + R^T)/2 - cos I = (1 - cos) a a^T and its sign from w.
    large = c < 0.0
    if np.any(large):
        sym = 0.5 * (R + np.swapaxes(R, -1, -2)) - c[..., None, None] * np.eye(3)
        aat = sym / np.where(large, 1.0 - c, 1.0)[..., None, None]
        k = np.argmax(np.diagonal(aat, axis1=-2, axis2=-1), axis=-1)
        col = np.take_along_axis(aat, k[..., None, None], axis=-1)[..., 0]
        diag = np.take_along_axis(np.diagonal(aat, axis1=-2, axis2=-1), k[..., None], axis=-1)
        axis = col / np.sqrt(np.maximum(diag, 1e-300))
        norm = np.linalg.norm(axis, axis=-1, keepdims=True)
        axis = axis / np.where(norm > 0.0, norm, 1.0)
        sign = np.where(np.sum(axis * w, axis=-1) < 0.0, -1.0, 1.0)
        out = np.where(large[..., None], axis * (sign * theta)[..., None], out)
    return out


def geodesic_distance(R1: ArrayLike, R2: ArrayLike) -> np.ndarray:
    """Angle (rad, in [0, pi]) of the rotation ``R1^T @ R2``; batch dims broadcast.

    Uses atan2 of the antisymmetric and trace parts, so it is accurate near 0 and
    near pi (arccos of the trace alone loses half the digits near 0).
    """
    R1 = np.asarray(R1, dtype=np.float64)
    R2 = np.asarray(R2, dtype=np.float64)
    check_last(R1, (3, 3), "geodesic_distance: R1")
    check_last(R2, (3, 3), "geodesic_distance: R2")
    M = np.swapaxes(R1, -1, -2) @ R2
    w = np.stack(
        [M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]],
        axis=-1,
    )
    s = 0.5 * np.linalg.norm(w, axis=-1)
    c = 0.5 * (np.trace(M, axis1=-2, axis2=-1) - 1.0)
    return np.arctan2(s, c)


def make_T(R: ArrayLike, t: ArrayLike) -> np.ndarray:
    """4x4 pose from rotation (..., 3, 3) and translation (..., 3) in metres -> (..., 4, 4)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    check_last(R, (3, 3), "make_T: R")
    check_last(t, (3,), "make_T: t")
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(batch + (4, 4), dtype=np.float64)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_T(T: ArrayLike) -> np.ndarray:
    """Inverse of rigid poses (..., 4, 4): ``T_b_a`` from ``T_a_b`` using R^T (no general inverse)."""
    T = np.asarray(T, dtype=np.float64)
    check_last(T, (4, 4), "invert_T: T")
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_T(Rt, -(Rt @ T[..., :3, 3, None])[..., 0])


def rigid_problem(T: ArrayLike, tol: float = 1e-5) -> str | None:
    """Why ``T`` is not a rigid 4x4 transform (shape, orthonormal rotation with det +1, last row 0 0 0 1),
    or None when it is one; ``tol`` bounds the entries of ``R R^T - I``. Scale is never folded into R."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        return f"must be a (4, 4) matrix, got shape {T.shape}"
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=tol) or np.linalg.det(R) < 0:
        return "rotation is not orthonormal with det +1 (scale must not be folded into R)"
    if not np.allclose(T[3], [0, 0, 0, 1]):
        return f"last row must be [0, 0, 0, 1], got {T[3].tolist()}"
    return None


def transform_points(T: ArrayLike, pts: ArrayLike) -> np.ndarray:
    """Apply poses (..., 4, 4) to points (..., N, 3) in metres -> (..., N, 3).

    ``T_a_b`` with points in frame b gives points in frame a. Batch dims of ``T``
    broadcast against the dims of ``pts`` before ``N``; a single point (3,) also works.
    """
    T = np.asarray(T, dtype=np.float64)
    pts = np.asarray(pts, dtype=np.float64)
    check_last(T, (4, 4), "transform_points: T")
    check_last(pts, (3,), "transform_points: pts")
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    if pts.ndim == 1:
        return (R @ pts) + t
    return pts @ np.swapaxes(R, -1, -2) + t[..., None, :]


def rotation_about_axis(axis: ArrayLike, angle: ArrayLike) -> np.ndarray:
    """Rotation by ``angle`` rad (...) about ``axis`` (..., 3), right-hand rule -> (..., 3, 3).

    The axis need not be unit length but must be non-zero.
    """
    axis = np.asarray(axis, dtype=np.float64)
    check_last(axis, (3,), "rotation_about_axis: axis")
    norm = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("rotation_about_axis: axis must be non-zero (got a zero-length axis)")
    angle = np.asarray(angle, dtype=np.float64)
    return so3_exp(axis / norm * angle[..., None])


def random_rotation(rng: np.random.Generator, size: int | tuple[int, ...] | None = None) -> np.ndarray:
    """Rotations drawn uniformly (Haar measure) on SO(3): (3, 3), or ``size + (3, 3)``.

    A normalised 4-D Gaussian is a uniform unit quaternion, hence a uniform rotation.
    """
    q = rng.standard_normal(_shape(size) + (4,))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return _quat_wxyz_to_matrix(q)


def random_unit_vectors(rng: np.random.Generator, size: int | tuple[int, ...] | None = None) -> np.ndarray:
    """Directions drawn uniformly on the unit sphere: (3,), or ``size + (3,)``."""
    v = rng.standard_normal(_shape(size) + (3,))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def perturb_rotation(R: ArrayLike, max_angle: float, rng: np.random.Generator) -> np.ndarray:
    """Left-multiply rotations (..., 3, 3) by a random rotation: ``exp(angle * axis) @ R``.

    The axis is uniform on the sphere and the angle uniform in [0, max_angle] rad,
    drawn independently per batch element. Left multiplication perturbs in the
    frame the rotation maps into (the camera frame for ``R_cam_obj``), as the
    refiner's pose update does.
    """
    R = np.asarray(R, dtype=np.float64)
    check_last(R, (3, 3), "perturb_rotation: R")
    if max_angle < 0:
        raise ValueError(f"perturb_rotation: max_angle must be >= 0 rad, got {max_angle}")
    batch = R.shape[:-2]
    axis = random_unit_vectors(rng, batch)
    angle = rng.uniform(0.0, max_angle, size=batch)
    return so3_exp(axis * np.asarray(angle)[..., None]) @ R


def orthonormalize(R: ArrayLike) -> np.ndarray:
    """Nearest rotation (Frobenius norm, det +1) to each matrix (..., 3, 3), via SVD."""
    R = np.asarray(R, dtype=np.float64)
    check_last(R, (3, 3), "orthonormalize: R")
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0.0, 1.0, d)
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def _quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) as (w, x, y, z) -> rotation matrices (..., 3, 3)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def quat_wxyz_to_matrix(q: ArrayLike) -> np.ndarray:
    """Unit quaternions (..., 4) as (w, x, y, z), Blender's order -> rotation matrices (..., 3, 3)."""
    return _quat_wxyz_to_matrix(np.asarray(q, dtype=np.float64))


def _shape(size: int | tuple[int, ...] | None) -> tuple[int, ...]:
    """Batch shape from a numpy-style ``size`` argument (None means a single sample)."""
    if size is None:
        return ()
    return tuple(int(s) for s in np.atleast_1d(size))
