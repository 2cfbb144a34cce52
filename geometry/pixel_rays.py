"""The rays of a render, host side and without warp: one through each pixel centre, checked poses and intrinsics.

Shared by the warp renderer (:mod:`geometry.render`) and the labels' Embree renderer (:mod:`geometry.embree_depth`),
so both cast the same rays: pixel (u, v) maps to the object-frame direction ``R^T K_lin^-1 (u - cx, v - cy, 1)``
(camera-frame z = 1, so a hit's ray parameter is its planar depth) from the camera centre ``-R^T t``.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

_ORTHONORMAL_TOL = 1e-3


def ray_frames(T: np.ndarray, Ks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(dir_obj (N, 3, 3) = R^T K_lin^-1, K_lin^-1 (N, 3, 3), origin (N, 3) = -R^T t) of checked poses ``T``
    (N, 4, 4) and intrinsics ``Ks`` (N, 3, 3), float64: (u - cx, v - cy, 1) times them gives a pixel's ray."""
    R = T[:, :3, :3]
    Rt = np.swapaxes(R, 1, 2)
    fx, s, fy = Ks[:, 0, 0], Ks[:, 0, 1], Ks[:, 1, 1]
    # Inverse of the linear part: (u - cx, v - cy, 1) -> (X/Z, Y/Z, 1).
    k_lin_inv = np.zeros_like(Ks)
    k_lin_inv[:, 0, 0] = 1.0 / fx
    k_lin_inv[:, 0, 1] = -s / (fx * fy)
    k_lin_inv[:, 1, 1] = 1.0 / fy
    k_lin_inv[:, 2, 2] = 1.0
    return Rt @ k_lin_inv, k_lin_inv, -np.einsum("nij,nj->ni", Rt, T[:, :3, 3])


def _check_poses(T_cam_obj: ArrayLike, n: int) -> np.ndarray:
    T = np.asarray(T_cam_obj, dtype=np.float64)
    if T.shape != (n, 4, 4):
        raise ValueError(f"render: T_cam_obj must be ({n}, 4, 4) for {n} keys, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("render: T_cam_obj contains NaN or inf")
    R = T[:, :3, :3]
    err = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2)) if n else np.zeros(0)
    bad = np.flatnonzero(err > _ORTHONORMAL_TOL)
    if bad.size:
        raise ValueError(
            f"render: T_cam_obj[{bad[0]}] rotation is not orthonormal (max |R^T R - I| = {err[bad[0]]:.2e}); "
            "scale belongs in the mesh vertices, not the pose"
        )
    return T


def _check_intrinsics(K: ArrayLike, n: int) -> np.ndarray:
    Ks = np.asarray(K, dtype=np.float64)
    if Ks.shape == (3, 3):
        Ks = np.broadcast_to(Ks, (n, 3, 3))
    elif Ks.shape != (n, 3, 3):
        raise ValueError(f"render: K must be (3, 3) or ({n}, 3, 3), got shape {Ks.shape}")
    if n and (
        np.any(Ks[:, 1, 0] != 0.0) or np.any(Ks[:, 2, :2] != 0.0) or np.any(Ks[:, 2, 2] != 1.0)
    ):
        raise ValueError("render: K must be upper triangular with K[2] == (0, 0, 1)")
    if n and (np.any(Ks[:, 0, 0] <= 0.0) or np.any(Ks[:, 1, 1] <= 0.0)):
        raise ValueError("render: K needs positive focal lengths fx = K[0, 0] and fy = K[1, 1]")
    return Ks
