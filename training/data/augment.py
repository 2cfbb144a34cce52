"""Sim-to-real augmentation of observed crops: colour jitter, blur, depth noise and dropout, occluders.

Applied to a batch of observed crops before xyz normalisation: ``rgb`` (N, 3, S, S) float in
[0, 1] and ``xyz`` (N, 3, S, S) camera-frame metres (0 = invalid). Every random choice is drawn
from the numpy ``Generator`` passed in; kornia/torch only apply the drawn parameters, so a seed
reproduces an augmentation exactly. Each augmentation is applied to a crop with its own
probability ``p`` (independently per crop and per augmentation), in this order:

1. colour jitter: brightness ``x + U(-b, b)``, contrast ``(x - mean) * U(1-c, 1+c) + mean``,
   saturation ``gray + U(1-s, 1+s) * (x - gray)`` (Rec. 601 gray), hue: the YIQ chroma plane
   rotated by U(-h, h) turns (1 turn = 360 deg); clamped to [0, 1];
2. Gaussian blur of RGB, sigma ~ U(sigma_min, sigma_max) pixels;
3. depth noise: each valid pixel's planar depth gets + N(0, sigma^2) metres, moving the point
   along its ray (xyz scaled by z' / z);
4. depth dropout: a fraction ~ U(lo, hi) of pixels becomes invalid (xyz = 0);
5. occlusion patches: 1 .. max_patches rectangles (sides ~ U(lo, hi) x S each) painted in a random
   colour, with the occluder's points on a fronto-parallel plane at U(0.6, 0.9) x the crop's
   median valid depth (in front of the object), xyz = z_occ * K_crop^-1 [u, v, 1].
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import kornia
import numpy as np
import torch

from posenet.crops import inverse_K


@dataclass(frozen=True)
class AugmentSpec:
    """Probabilities and ranges; see the module docstring. ``enabled=False`` returns crops unchanged."""

    enabled: bool = True
    color_p: float = 0.8
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.03
    blur_p: float = 0.3
    blur_sigma: tuple[float, float] = (0.3, 1.5)
    depth_noise_p: float = 0.5
    depth_noise_sigma: float = 0.002
    depth_dropout_p: float = 0.3
    depth_dropout_fraction: tuple[float, float] = (0.0, 0.1)
    occlusion_p: float = 0.3
    occlusion_max_patches: int = 2
    occlusion_size: tuple[float, float] = (0.1, 0.4)

    def __post_init__(self) -> None:
        for name in ("color_p", "blur_p", "depth_noise_p", "depth_dropout_p", "occlusion_p"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"AugmentSpec.{name} is a probability and must lie in [0, 1], got {p}")
        for name in ("blur_sigma", "depth_dropout_fraction", "occlusion_size"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi:
                raise ValueError(f"AugmentSpec.{name} must be a range [lo, hi] with 0 <= lo <= hi, got {(lo, hi)}")
            object.__setattr__(self, name, (float(lo), float(hi)))
        if self.occlusion_max_patches < 1:
            raise ValueError(f"AugmentSpec.occlusion_max_patches must be >= 1, got {self.occlusion_max_patches}")

    @classmethod
    def from_config(cls, cfg) -> "AugmentSpec":
        """From the ``data.augment`` config node (its keys are this class's fields)."""
        from omegaconf import OmegaConf

        plain = OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else dict(cfg)
        unknown = set(plain) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"data.augment: unknown keys {sorted(unknown)}; "
                             f"allowed: {sorted(cls.__dataclass_fields__)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in plain.items()})


def augment_crops(rgb: torch.Tensor, xyz: torch.Tensor, K_crop: np.ndarray, spec: AugmentSpec,
                  rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Augmented copies of ``rgb`` (N, 3, S, S) [0, 1] and ``xyz`` (N, 3, S, S) m; ``K_crop`` (N, 3, 3)."""
    if not spec.enabled or len(rgb) == 0:
        return rgb, xyz
    rgb, xyz = rgb.clone(), xyz.clone()
    n = len(rgb)
    rgb = _color_jitter(rgb, spec, rng.random(n) < spec.color_p, rng)
    rgb = _blur(rgb, spec, rng.random(n) < spec.blur_p, rng)
    xyz = _depth_noise(xyz, spec, rng.random(n) < spec.depth_noise_p, rng)
    xyz = _depth_dropout(xyz, spec, rng.random(n) < spec.depth_dropout_p, rng)
    return _occlude(rgb, xyz, K_crop, spec, rng.random(n) < spec.occlusion_p, rng)


_GRAY = (0.299, 0.587, 0.114)  # Rec. 601 luma
_RGB_TO_YIQ = np.array([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])


def _hue_matrices(turns: np.ndarray) -> np.ndarray:
    """(M, 3, 3) RGB -> RGB matrices rotating the chroma (I, Q) plane of YIQ by ``turns`` * 360 deg."""
    c, s = np.cos(2.0 * np.pi * turns), np.sin(2.0 * np.pi * turns)
    rot = np.zeros((len(turns), 3, 3))
    rot[:, 0, 0] = 1.0
    rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = c, -s, s, c
    return np.linalg.inv(_RGB_TO_YIQ) @ rot @ _RGB_TO_YIQ


def _color_jitter(rgb: torch.Tensor, spec: AugmentSpec, on: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
    """Brightness ``x + b``, contrast ``(x - mean) c + mean``, saturation ``gray + s (x - gray)``, hue (YIQ)."""
    idx = np.flatnonzero(on)
    if idx.size == 0:
        return rgb
    m = idx.size

    def draw(half_width: float, centre: float) -> torch.Tensor:
        v = centre + rng.uniform(-half_width, half_width, m)
        return torch.as_tensor(v, dtype=rgb.dtype).reshape(m, 1, 1, 1)

    b, c, s = draw(spec.brightness, 0.0), draw(spec.contrast, 1.0).clamp_min(0), draw(spec.saturation, 1.0).clamp_min(0)
    hue = torch.as_tensor(_hue_matrices(rng.uniform(-spec.hue, spec.hue, m)), dtype=rgb.dtype)
    w = torch.as_tensor(_GRAY, dtype=rgb.dtype).reshape(1, 3, 1, 1)
    sel = torch.as_tensor(idx)
    x = rgb[sel] + b
    mean = (x * w).sum(1, keepdim=True).mean(dim=(2, 3), keepdim=True)
    x = (x - mean) * c + mean
    gray = (x * w).sum(1, keepdim=True)
    x = gray + s * (x - gray)
    x = torch.einsum("nij,njhw->nihw", hue, x)
    rgb[sel] = x.clamp(0.0, 1.0)
    return rgb


def _blur(rgb: torch.Tensor, spec: AugmentSpec, on: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
    idx = np.flatnonzero(on)
    if idx.size == 0 or spec.blur_sigma[1] <= 0:
        return rgb
    sigma = np.maximum(rng.uniform(*spec.blur_sigma, idx.size), 1e-3)
    k = 2 * math.ceil(3.0 * float(sigma.max())) + 1
    s = torch.as_tensor(np.stack([sigma, sigma], 1), dtype=rgb.dtype)
    sel = torch.as_tensor(idx)
    rgb[sel] = kornia.filters.gaussian_blur2d(rgb[sel], (k, k), s, border_type="replicate")
    return rgb


def _depth_noise(xyz: torch.Tensor, spec: AugmentSpec, on: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
    for i in np.flatnonzero(on):
        z = xyz[i, 2]
        noise = torch.as_tensor(rng.normal(0.0, spec.depth_noise_sigma, z.shape), dtype=xyz.dtype)
        valid = z > 0
        z_new = (z + noise).clamp_min(1e-4)
        scale = torch.where(valid, z_new / torch.where(valid, z, torch.ones_like(z)), torch.zeros_like(z))
        xyz[i] = xyz[i] * scale
    return xyz


def _depth_dropout(xyz: torch.Tensor, spec: AugmentSpec, on: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
    s = xyz.shape[-2:]
    for i in np.flatnonzero(on):
        drop = torch.as_tensor(rng.random(s) < rng.uniform(*spec.depth_dropout_fraction))
        xyz[i, :, drop] = 0.0
    return xyz


def _occlude(rgb: torch.Tensor, xyz: torch.Tensor, K_crop: np.ndarray, spec: AugmentSpec, on: np.ndarray,
             rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    h, w = rgb.shape[-2:]
    for i in np.flatnonzero(on):
        valid_z = xyz[i, 2][xyz[i, 2] > 0]
        z_occ = float(valid_z.median()) * rng.uniform(0.6, 0.9) if valid_z.numel() else 0.0
        Kinv = inverse_K(K_crop[i])
        for _ in range(int(rng.integers(1, spec.occlusion_max_patches + 1))):
            ph = max(1, int(round(rng.uniform(*spec.occlusion_size) * h)))
            pw = max(1, int(round(rng.uniform(*spec.occlusion_size) * w)))
            y0 = int(rng.integers(0, h - ph + 1))
            x0 = int(rng.integers(0, w - pw + 1))
            rgb[i, :, y0:y0 + ph, x0:x0 + pw] = torch.as_tensor(rng.random(3), dtype=rgb.dtype)[:, None, None]
            v, u = np.mgrid[y0:y0 + ph, x0:x0 + pw].astype(np.float64)
            rays = np.einsum("ij,jhw->ihw", Kinv, np.stack([u, v, np.ones_like(u)]))
            xyz[i, :, y0:y0 + ph, x0:x0 + pw] = torch.as_tensor(rays * z_occ, dtype=xyz.dtype)
    return rgb, xyz
