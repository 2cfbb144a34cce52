"""Planar depth of meshes by Embree ray casting on the CPU: the labels' renderer where ``embreex`` is installed.

Scene generation renders every object alone over its silhouette window (``datagen.labels``): millions of rays
per view, on the CPU of a scene worker. Embree's kernels (Intel's ray tracer, through ``embreex``) cast them
in about half the time of warp's CPU kernel (docs/performance.md), with the same
answers. The rays are those of :class:`geometry.render.MeshRenderer` (:mod:`geometry.pixel_rays`: OpenCV
camera, pixel (u, v) centred at (u, v), ``T_cam_obj`` orthonormal, depth 0 where the ray misses), and the scene
is built in Embree's robust mode (watertight: no ray slips between two triangles that share an edge).

:class:`EmbreeDepth` has the part of ``MeshRenderer``'s interface the labels use (``add_mesh``, ``has_mesh``,
``render`` with ``outputs=("depth",)``); :func:`label_renderer` picks it when ``embreex`` imports and falls back
to warp's renderer otherwise.
"""
from __future__ import annotations

from typing import Hashable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from geometry.pixel_rays import _check_intrinsics, _check_poses, ray_frames

_MISS = np.float32(1.0e6)  # metres: the ray's far limit; what is left there is a miss (MeshRenderer's _MAX_T)


class EmbreeDepth:
    """Meshes registered once (a robust Embree scene each, on one shared device), then depth renders of them."""

    def __init__(self) -> None:
        from embreex import rtcore

        self._device = rtcore.EmbreeDevice()
        self._scenes: dict[Hashable, object] = {}

    def has_mesh(self, key: Hashable) -> bool:
        return key in self._scenes

    def add_mesh(self, key: Hashable, vertices: ArrayLike, faces: ArrayLike) -> None:
        """Register the triangle mesh ``vertices`` (V, 3) metres, ``faces`` (F, 3) under ``key``."""
        from embreex.mesh_construction import TriangleMesh
        from embreex.rtcore_scene import EmbreeScene

        v = np.ascontiguousarray(vertices, dtype=np.float32)
        f = np.ascontiguousarray(faces, dtype=np.int32)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or not len(f):
            raise ValueError(f"add_mesh({key!r}): vertices must be (V, 3) and faces (F>=1, 3), "
                             f"got {v.shape}, {f.shape}")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"add_mesh({key!r}): face indices must lie in [0, {len(v) - 1}]")
        scene = EmbreeScene(self._device, robust=True)
        TriangleMesh(scene, v, f)
        self._scenes[key] = scene

    def render(self, keys: Sequence[Hashable], poses: ArrayLike, K: ArrayLike, width: int, height: int,
               outputs: Sequence[str] = ("depth",)) -> dict[str, np.ndarray]:
        """``{"depth": (N, height, width) float32}``: planar depth of mesh ``keys[i]`` at ``poses[i]``
        (T_cam_obj, (N, 4, 4)) seen with intrinsics ``K`` ((3, 3) or (N, 3, 3)); 0 where the ray misses."""
        if tuple(outputs) != ("depth",):
            raise ValueError(f"EmbreeDepth renders depth only, not {tuple(outputs)}")
        missing = [k for k in keys if k not in self._scenes]
        if missing:
            raise KeyError(f"render: no mesh registered under {missing[0]!r}")
        T = _check_poses(poses, len(keys))
        Ks = _check_intrinsics(K, len(keys))
        dir_obj, _, origin = ray_frames(T, Ks)
        out = np.zeros((len(keys), height, width), np.float32)
        for i, key in enumerate(keys):
            # in float32, as MeshRenderer's kernel computes it: (x - cx, y - cy, 1) times R^T K_lin^-1
            A = dir_obj[i].astype(np.float32)
            x = (np.arange(width, dtype=np.float32) - np.float32(Ks[i, 0, 2]))[None, :, None]
            y = (np.arange(height, dtype=np.float32) - np.float32(Ks[i, 1, 2]))[:, None, None]
            dirs = (x * A[:, 0] + y * A[:, 1] + A[:, 2]).reshape(-1, 3)
            origins = np.empty_like(dirs)
            origins[:] = origin[i].astype(np.float32)
            depth = self._scenes[key].run(origins, dirs, dists=float(_MISS), query="DISTANCE")
            depth[depth >= _MISS] = 0.0
            out[i] = depth.reshape(height, width)
        return {"depth": out}


def label_renderer():
    """The labels' depth renderer: :class:`EmbreeDepth` when ``embreex`` is installed (the ``datagen`` extra),
    else warp's :class:`geometry.render.MeshRenderer` on the CPU (the same rays, about twice the time)."""
    try:
        return EmbreeDepth()
    except ImportError:
        from geometry.render import MeshRenderer

        return MeshRenderer("cpu")
