"""Where the object is: its normalised cube from the fused masked depth, and what the views say about free space.

* :func:`normaliser`: fuse every view's masked depth in the reference frame, drop outliers (points far from their
  neighbours, and points that other views see as empty), and map the remaining points' bounding box, with a
  margin, into [-1, 1]^3 (FoundationPose normalises the object into [-1, 1]).
* :func:`carve`: per point, what the views say: *empty* when a view sees it outside the object's mask or in front
  of the observed surface (by more than the truncation), *inside* when every view that sees it finds it behind
  the observed surface and no view calls it empty. The field learns these signs where the rays alone say
  nothing (the unobserved interior), and the mesh is kept inside the carved hull.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from posenet.modelfree.references import References

__all__ = ["EMPTY", "INSIDE", "Normaliser", "UNKNOWN", "carve", "device_views", "fused_points", "normaliser"]

EMPTY, UNKNOWN, INSIDE = -1, 0, 1


@dataclass(frozen=True)
class Normaliser:
    """x_norm = (x_ref - centre) / scale; ``centre`` (3,) metres in the reference frame, ``scale`` metres per
    normalised unit (the cube [-1, 1]^3 spans 2 * scale metres)."""

    centre: np.ndarray
    scale: float

    def to_norm(self, x_ref: np.ndarray) -> np.ndarray:
        return (np.asarray(x_ref, dtype=np.float64) - self.centre) / self.scale

    def to_ref(self, x_norm: np.ndarray) -> np.ndarray:
        return np.asarray(x_norm, dtype=np.float64) * self.scale + self.centre

    def to_json(self) -> dict:
        return {"centre_m": [float(c) for c in self.centre], "scale_m": float(self.scale)}

    @classmethod
    def from_json(cls, d: dict) -> "Normaliser":
        return cls(np.asarray(d["centre_m"], dtype=np.float64), float(d["scale_m"]))


def fused_points(refs: References, max_points: int = 200_000, k: int = 8, rng: np.random.Generator | None = None
                 ) -> np.ndarray:
    """(P, 3) reference-frame points (metres) of every view's masked depth, masks eroded by one pixel (edge pixels
    mix object and background), without outliers: points whose mean distance to their ``k`` nearest neighbours
    exceeds the median by more than 5 (scaled) median absolute deviations, and points that another view sees in
    empty space (:func:`carve`)."""
    from scipy.ndimage import binary_erosion
    from scipy.spatial import cKDTree

    rng = rng or np.random.default_rng(0)
    eroded = replace(refs, mask=np.stack([binary_erosion(m, iterations=1) for m in refs.mask]))
    per_view = max(1, max_points // len(refs))
    pts = np.concatenate([eroded.points(n, per_view, rng) for n in range(len(refs))])
    if len(pts) < 20:
        pts = np.concatenate([refs.points(n, per_view, rng) for n in range(len(refs))])
    d, _ = cKDTree(pts).query(pts, k=min(k + 1, len(pts)))
    mean_d = d[:, 1:].mean(1)
    med = np.median(mean_d)
    mad = np.median(np.abs(mean_d - med)) + 1e-12
    pts = pts[mean_d <= med + 5 * 1.4826 * mad]
    extent = float(np.linalg.norm(np.percentile(pts, 99, 0) - np.percentile(pts, 1, 0)))
    unit = Normaliser(np.zeros(3), 1.0)
    state = carve(device_views(refs, torch.device("cpu"), dilate=2), torch.as_tensor(pts), unit,
                  truncation=max(0.005, 0.02 * extent)).numpy()
    keep = state != EMPTY
    return pts[keep] if keep.sum() >= 0.5 * len(pts) else pts


def normaliser(points: np.ndarray, margin: float = 1.25) -> Normaliser:
    """The cube around ``points`` (P, 3) metres: centre at their bounding-box centre, half-side ``margin`` times
    the largest half-extent (so the object fills about 1 / margin of the cube)."""
    lo, hi = points.min(0), points.max(0)
    half = 0.5 * float((hi - lo).max())
    if not half > 0:
        raise ValueError("the fused reference points have no extent")
    return Normaliser(0.5 * (lo + hi), margin * half)


def carve(views: dict, x_norm: torch.Tensor, norm: Normaliser, truncation: float, min_behind: int = 2
          ) -> torch.Tensor:
    """(P,) int8 per point x_norm (P, 3) of the normalised cube: -1 empty, 1 inside, 0 unknown.

    ``views``: :func:`device_views` of the references (on the points' device). A view calls a point empty when it
    projects into its image outside the object's mask (dilated as ``device_views`` says) and not onto an occluder
    pixel (another object, ``References.occluder``) more than ``truncation`` in front of it, or in front of the
    observed depth by more than ``truncation`` metres; behind when it projects inside the mask eroded by one
    pixel, onto valid depth, more than ``truncation`` behind it. Inside: no view calls it empty and at least
    ``min_behind`` views see it behind. Memory: N views x P points (call it in chunks of about 1e5 points).
    """
    refs_t = views
    x = x_norm.double() * norm.scale + torch.as_tensor(norm.centre, device=x_norm.device)
    T = refs_t["T_cam_ref"]
    p = torch.einsum("nij,pj->npi", T[:, :3, :3], x) + T[:, None, :3, 3]  # (N, P, 3)
    z = p[..., 2]
    front = z > 1e-6
    zs = torch.where(front, z, torch.ones_like(z))
    K = refs_t["K"]
    u = torch.round(K[:, None, 0, 0] * p[..., 0] / zs + K[:, None, 0, 1] * p[..., 1] / zs + K[:, None, 0, 2]).long()
    v = torch.round(K[:, None, 1, 1] * p[..., 1] / zs + K[:, None, 1, 2]).long()
    h, w = refs_t["depth"].shape[1:]
    seen = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    uu, vv = torch.where(seen, u, 0), torch.where(seen, v, 0)
    n_idx = torch.arange(len(T), device=x.device)[:, None].expand_as(uu)
    d = refs_t["depth"][n_idx, vv, uu].double()
    outer = refs_t["outer"][n_idx, vv, uu]
    inner = refs_t["inner"][n_idx, vv, uu]
    valid = seen & (d > 0)
    hidden = valid & refs_t["occluder"][n_idx, vv, uu] & (z > d + truncation)  # behind another object
    empty = (seen & ~outer & ~hidden) | (valid & outer & (z < d - truncation))
    behind = (valid & inner & (z > d + truncation)).sum(0)
    empty = empty.any(0)
    state = torch.zeros(len(x), dtype=torch.int8, device=x.device)
    state[(behind >= min_behind) & ~empty] = INSIDE
    state[empty] = EMPTY
    return state


def device_views(refs: References, device: torch.device, dilate: int = 1) -> dict:
    """The arrays :func:`carve` reads, on ``device``: poses, intrinsics, depth, the masks dilated by ``dilate``
    pixels (``outer``) and eroded by one (``inner``), the occluder pixels (``occluder``)."""
    from scipy.ndimage import binary_dilation, binary_erosion

    outer = np.stack([binary_dilation(m, iterations=dilate) if dilate > 0 else m for m in refs.mask])
    inner = np.stack([binary_erosion(m, iterations=1) for m in refs.mask])
    return {"T_cam_ref": torch.as_tensor(refs.T_cam_ref, device=device),
            "K": torch.as_tensor(refs.K, device=device),
            "depth": torch.as_tensor(refs.depth, device=device),
            "outer": torch.as_tensor(outer, device=device), "inner": torch.as_tensor(inner, device=device),
            "occluder": torch.as_tensor(refs.occluders(), device=device)}
