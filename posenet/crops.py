"""Pose-conditioned crop windows, crops of the observed image, and normalised xyz maps.

Window (FoundationPose's pose-conditioned crop): for a hypothesis translation ``t`` (camera frame,
metres, ``t_z > 0``), an object diameter ``d`` (metres) and a crop ratio ``rho`` (1.2 refine,
1.1 rank), the window is the square box centred on the projection ``(u, v) = project(K, t)``
with side ``s = rho * d * f / t_z`` pixels, ``f = (fx + fy) / 2``::

    box = (u - s/2, v - s/2, u + s/2, v + s/2)        continuous full-image coordinates

:class:`WindowRule` chooses the variant: ours (``focal="mean"``, the box as computed) or the released
FoundationPose code's (``focal="max"``: ``f = max(fx, fy)``, and ``integer_edges``: each edge rounded to the
nearest integer, half to even, as ``torch.round``), which the ``foundationpose`` profile uses. Either way the box
is then resampled in this project's pixel convention below (renders and crops aligned pixel for pixel).

in the pixel-area convention of :mod:`geometry.camera` (pixel (u, v) covers
[u - 0.5, u + 0.5]^2). It is resampled to ``size x size`` pixels: the crop's intrinsics are
``K_crop = crop_intrinsics(K, box, (size, size))``, and the image crop warps with
``crop_affine(box)`` through kornia (``align_corners=True``: pixel centres at integers on both
sides), so a render with ``K_crop`` and the image crop align pixel for pixel. The hypothesis
centre lands at crop pixel ``((size - 1) / 2, (size - 1) / 2)``. Parts of the window outside the
image read as 0. :func:`crop_windows` gives both, the windows and their intrinsics, for any pose
hypotheses: it is what training (examples, re-cropping) and inference use, and the crop intrinsics
formula itself lives once, in :func:`geometry.camera.crop_intrinsics`.

Normalised xyz (DESIGN "refiner input"): ``(xyz - t_hyp) / radius`` per pixel, with the whole
pixel set to 0 where the point is invalid (depth 0 / no render hit) or any of its three
components has ``abs >= clip`` (2 by default). :class:`XyzRule` holds the variant: the released code
zeroes each component with ``abs >= clip`` on its own (``per_component``) and treats points nearer than
``min_depth`` (camera z, metres: refiner 0.001, scorer 0.1) as invalid.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import kornia
import numpy as np
import torch
from numpy.typing import ArrayLike

from geometry.camera import crop_affine, crop_intrinsics

XYZ_CLIP: float = 2.0
"""Normalised xyz components with abs >= this zero their pixel."""


@dataclass(frozen=True)
class WindowRule:
    """How the window's box is drawn (module docstring): the focal length that sizes it and integer edges."""

    focal: Literal["mean", "max"] = "mean"
    integer_edges: bool = False

    def __post_init__(self) -> None:
        if self.focal not in ("mean", "max"):
            raise ValueError(f"WindowRule.focal must be 'mean' ((fx + fy) / 2) or 'max', got {self.focal!r}")


@dataclass(frozen=True)
class XyzRule:
    """Which normalised xyz values are zeroed (:func:`normalize_xyz`).

    Attributes:
        clip: components with ``abs >= clip`` (object radii) are zeroed.
        per_component: zero only those components (the released rule); False: the whole pixel (ours).
        min_depth: points with camera-frame z below this (metres) are invalid, as are missing ones (z = 0).
    """

    clip: float = XYZ_CLIP
    per_component: bool = False
    min_depth: float = 0.0

    def __post_init__(self) -> None:
        if not self.clip > 0 or self.min_depth < 0:
            raise ValueError(f"XyzRule: need clip > 0 and min_depth >= 0 (m), got {self}")

    def apply(self, xyz: torch.Tensor, t_hyp: torch.Tensor, radius: torch.Tensor,
              valid: torch.Tensor | None = None) -> torch.Tensor:
        """:func:`normalize_xyz` with this rule."""
        return normalize_xyz(xyz, t_hyp, radius, valid, self.clip, self.per_component, self.min_depth)


def crop_boxes(t_cam: ArrayLike, K: ArrayLike, diameter: ArrayLike, crop_ratio: float,
               rule: WindowRule = WindowRule()) -> np.ndarray:
    """Square windows (N, 4) ``(x0, y0, x1, y1)`` for translations (N, 3) m, K (3, 3) or (N, 3, 3), diameters (N,) m;
    ``rule`` as :class:`WindowRule` (module docstring)."""
    t = np.asarray(t_cam, dtype=np.float64).reshape(-1, 3)
    Ks = np.broadcast_to(np.asarray(K, dtype=np.float64), (len(t), 3, 3))
    d = np.broadcast_to(np.asarray(diameter, dtype=np.float64), (len(t),))
    if np.any(t[:, 2] <= 0):
        raise ValueError(f"crop_boxes: hypothesis translations need t_z > 0 m (in front of the camera), "
                         f"got min t_z {t[:, 2].min():.4g}")
    if np.any(d <= 0) or crop_ratio <= 0:
        raise ValueError(f"crop_boxes: diameters (m) and crop_ratio must be > 0, got min {d.min()} and {crop_ratio}")
    uv = np.einsum("nij,nj->ni", Ks, t)
    uv = uv[:, :2] / uv[:, 2:]
    f = 0.5 * (Ks[:, 0, 0] + Ks[:, 1, 1]) if rule.focal == "mean" else np.maximum(Ks[:, 0, 0], Ks[:, 1, 1])
    half = 0.5 * crop_ratio * d * f / t[:, 2]
    boxes = np.stack([uv[:, 0] - half, uv[:, 1] - half, uv[:, 0] + half, uv[:, 1] + half], axis=1)
    if rule.integer_edges:
        boxes = np.round(boxes)
        boxes[:, 2:] = np.maximum(boxes[:, 2:], boxes[:, :2] + 1.0)  # a window is at least one pixel wide
    return boxes


def crop_windows(t_cam: ArrayLike, K: ArrayLike, diameter: ArrayLike, crop_ratio: float,
                 size: int, rule: WindowRule = WindowRule()) -> tuple[np.ndarray, np.ndarray]:
    """Pose-conditioned windows and their intrinsics: ``(boxes (N, 4), K_crop (N, 3, 3))`` float64.

    ``t_cam`` (N, 3) hypothesis translations (m, ``t_z > 0``), ``K`` (3, 3) or (N, 3, 3) full-image
    intrinsics, ``diameter`` (N,) or a scalar (m), ``crop_ratio`` as :func:`crop_boxes`, ``size`` the crop
    side in pixels, ``rule`` as :class:`WindowRule`; ``K_crop = crop_intrinsics(K, box, (size, size))``.
    """
    boxes = crop_boxes(t_cam, K, diameter, crop_ratio, rule)
    Ks = np.broadcast_to(np.asarray(K, dtype=np.float64), (len(boxes), 3, 3))
    return boxes, crop_intrinsics(Ks, boxes, (int(size), int(size)))


def warp_crops(image: torch.Tensor, boxes: ArrayLike, size: int, mode: str = "bilinear") -> torch.Tensor:
    """Crop one image (C, H, W) into N windows: -> (N, C, size, size), same dtype (float) and device.

    ``mode`` is ``"bilinear"`` (RGB) or ``"nearest"`` (xyz, masks: no mixing across depth edges).
    The source is expanded, not copied, N times.
    """
    if image.ndim != 3:
        raise ValueError(f"warp_crops: image must be (C, H, W), got shape {tuple(image.shape)}")
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    M = torch.as_tensor(crop_affine(b, (size, size))[:, :2], dtype=image.dtype, device=image.device)
    src = image[None].expand(len(b), -1, -1, -1)
    return kornia.geometry.transform.warp_affine(src, M, (size, size), mode=mode, padding_mode="zeros",
                                                 align_corners=True)


def depth_to_xyz_map(depth: torch.Tensor, K: ArrayLike) -> torch.Tensor:
    """Camera-frame points (3, H, W) float32 from planar depth (H, W) metres; 0 where depth <= 0."""
    if depth.ndim != 2:
        raise ValueError(f"depth_to_xyz_map: depth must be (H, W) metres, got shape {tuple(depth.shape)}")
    h, w = depth.shape
    Kinv = torch.as_tensor(inverse_K(K), dtype=torch.float32, device=depth.device)
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float32, device=depth.device),
                          torch.arange(w, dtype=torch.float32, device=depth.device), indexing="ij")
    pix = torch.stack([u, v, torch.ones_like(u)], 0).reshape(3, -1)
    z = torch.where(depth > 0, depth, torch.zeros_like(depth)).float()
    return (Kinv @ pix).reshape(3, h, w) * z[None]


def inverse_K(K: ArrayLike) -> np.ndarray:
    """Closed-form inverse of upper-triangular intrinsics (..., 3, 3) (no LAPACK call per crop)."""
    K = np.asarray(K, dtype=np.float64)
    fx, s, cx, fy, cy = K[..., 0, 0], K[..., 0, 1], K[..., 0, 2], K[..., 1, 1], K[..., 1, 2]
    inv = np.zeros(K.shape)
    inv[..., 0, 0] = 1.0 / fx
    inv[..., 0, 1] = -s / (fx * fy)
    inv[..., 0, 2] = (s * cy - cx * fy) / (fx * fy)
    inv[..., 1, 1] = 1.0 / fy
    inv[..., 1, 2] = -cy / fy
    inv[..., 2, 2] = 1.0
    return inv


def normalize_xyz(xyz: torch.Tensor, t_hyp: torch.Tensor, radius: torch.Tensor, valid: torch.Tensor | None = None,
                  clip: float = XYZ_CLIP, per_component: bool = False, min_depth: float = 0.0) -> torch.Tensor:
    """``(xyz - t_hyp) / radius`` (N, 3, S, S) for camera-frame points (N, 3, S, S) m, t (N, 3) m, radius (N,) m.

    ``valid`` (N, 1, S, S) bool marks real points (default: camera-frame z > 0); points with z below
    ``min_depth`` (m) are invalid too. Invalid pixels are 0 in all three channels; components with
    ``abs >= clip`` zero their whole pixel, or only themselves with ``per_component`` (:class:`XyzRule`).
    """
    if valid is None:
        valid = xyz[:, 2:3] > 0
    if min_depth > 0:
        valid = valid & (xyz[:, 2:3] >= min_depth)
    out = (xyz - t_hyp[:, :, None, None]) / radius[:, None, None, None]
    inside = out.abs() < clip
    keep = valid & (inside if per_component else inside.all(dim=1, keepdim=True))
    return torch.where(keep, out, torch.zeros_like(out))
