"""Observed-depth pre-processing in torch (DESIGN "depth pre-processing: erosion and bilateral filter").

Both filters take planar depth ``(H, W)`` or ``(B, H, W)`` in metres, 0 = invalid (and, with ``min_depth``,
anything nearer than it), and look at the ``(2 radius + 1)^2`` window around each pixel. They run on
the tensor's device and keep 0 wherever the input was invalid, except the bilateral filter's ``fill``.

The ``foundationpose`` profile repeats the released code's rules: erosion with a 1 mm difference threshold and
depth below 1 mm invalid; a bilateral filter whose neighbours count only when within 1 cm of the mean valid
depth of the window (``mean_gate``), with a range sigma so wide (100 km) that only the spatial weight matters,
and which fills an invalid centre with that weighted mean (``fill``).

:class:`DepthFilterSpec` is the settings of both, as training (``data.depth``) and inference (the
exported folder's ``normalisers.depth``, else the preprocessing profile's) apply them. Its defaults are
the ``fpsynth`` profile's and equal ``configs/data/default.yaml``'s ``depth`` (a test keeps them equal).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import torch
import torch.nn.functional as F


def _shifts(depth: torch.Tensor, radius: int) -> Iterator[tuple[int, int, torch.Tensor]]:
    """(dy, dx, neighbour depth (B, H, W)) for every offset of the window; outside the image reads 0.

    Shifted views of one padded copy: memory stays O(H W) whatever the window size.
    """
    h, w = depth.shape[-2:]
    padded = F.pad(depth, (radius, radius, radius, radius))
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            yield dy, dx, padded[:, radius + dy:radius + dy + h, radius + dx:radius + dx + w]


def _batched(depth: torch.Tensor, name: str) -> tuple[torch.Tensor, bool]:
    if depth.ndim not in (2, 3):
        raise ValueError(f"{name}: depth must be (H, W) or (B, H, W) metres, got shape {tuple(depth.shape)}")
    single = depth.ndim == 2
    d = depth[None] if single else depth
    return d.float(), single


def _invalid(d: torch.Tensor, min_depth: float) -> torch.Tensor:
    return (d <= 0) | (d < min_depth) if min_depth > 0 else d <= 0


def erode_depth(depth: torch.Tensor, radius: int = 2, diff_thresh: float = 0.005,
                ratio_thresh: float = 0.8, min_depth: float = 0.0) -> torch.Tensor:
    """Invalidate unreliable pixels at depth edges and near holes.

    A valid pixel is set to 0 when more than ``ratio_thresh`` of its window is invalid or differs
    from it by more than ``diff_thresh`` metres (the window includes the pixel itself; window
    positions outside the image are not counted). With the default 0.8, pixels on an ordinary depth
    edge (about half the window on each side) stay; isolated specks and 1-2 pixel slivers go.
    Depth below ``min_depth`` (m) counts as invalid and comes out 0.
    """
    d, single = _batched(depth, "erode_depth")
    if radius < 1:
        return depth.clone()
    inside = torch.ones_like(d)
    bad = torch.zeros_like(d)
    total = torch.zeros_like(d)
    for (_, _, nb), (_, _, ins) in zip(_shifts(d, radius), _shifts(inside, radius)):
        bad += ((_invalid(nb, min_depth) | ((nb - d).abs() > diff_thresh)) & (ins > 0)).to(d.dtype)
        total += ins
    frac = bad / total
    out = torch.where((frac > ratio_thresh) | _invalid(d, min_depth), torch.zeros_like(d), d)
    return out[0] if single else out


def bilateral_filter_depth(depth: torch.Tensor, radius: int = 2, sigma_spatial: float = 2.0,
                           sigma_range: float = 0.01, min_depth: float = 0.0, mean_gate: float | None = None,
                           fill: bool = False) -> torch.Tensor:
    """Edge-preserving smoothing: weights ``exp(-|p - q|^2 / 2 s^2) * exp(-(z_q - z_p)^2 / 2 r^2)``.

    ``sigma_spatial`` in pixels, ``sigma_range`` in metres; only valid neighbours inside the image
    contribute (valid: depth > 0 and >= ``min_depth``). With ``mean_gate`` (metres), only the neighbours
    within it of the mean valid depth of the window contribute. An invalid centre stays 0, unless ``fill``:
    then it gets the weighted mean of its contributing neighbours (0 when there are none).
    """
    d, single = _batched(depth, "bilateral_filter_depth")
    if radius < 1:
        return depth.clone()
    if sigma_spatial <= 0 or sigma_range <= 0:
        raise ValueError(f"bilateral_filter_depth: sigmas must be > 0, got spatial={sigma_spatial} px, "
                         f"range={sigma_range} m")
    mean = None
    if mean_gate is not None:
        total, count = torch.zeros_like(d), torch.zeros_like(d)
        for _, _, nb in _shifts(d, radius):
            ok = ~_invalid(nb, min_depth)
            total.add_(nb * ok)
            count.add_(ok)
        mean = total / count.clamp_min(1.0)
    num = torch.zeros_like(d)
    den = torch.zeros_like(d)
    inv_range = 1.0 / (2.0 * sigma_range ** 2)
    for dy, dx, nb in _shifts(d, radius):
        wgt = nb - d
        wgt.square_().mul_(-inv_range).add_(-(dx * dx + dy * dy) / (2.0 * sigma_spatial ** 2)).exp_()
        use = ~_invalid(nb, min_depth)
        if mean is not None:
            use &= (nb - mean).abs() < mean_gate
        wgt.mul_(use)
        num.addcmul_(wgt, nb)
        den.add_(wgt)
    smooth = torch.where(den > 0, num / den.clamp_min(1e-12), torch.zeros_like(d))
    out = smooth if fill else torch.where(_invalid(d, min_depth), torch.zeros_like(d), smooth)
    return out[0] if single else out


@dataclass(frozen=True)
class DepthFilterSpec:
    """Observed-depth pre-processing: erosion then bilateral filter; radii in pixels, thresholds in metres.

    ``min_depth``: depth below it is invalid for both filters; ``bilateral_mean_gate`` and ``bilateral_fill``: the
    released neighbour rule (None / False: ours); see :func:`bilateral_filter_depth`.
    """

    erode: bool = True
    erode_radius: int = 2
    erode_diff_thresh: float = 0.005
    erode_ratio_thresh: float = 0.8
    bilateral: bool = True
    bilateral_radius: int = 2
    bilateral_sigma_spatial: float = 2.0
    bilateral_sigma_range: float = 0.01
    min_depth: float = 0.0
    bilateral_mean_gate: float | None = None
    bilateral_fill: bool = False

    @property
    def margin(self) -> int:
        """Pixels around a region that its filtered values depend on (both filters are local)."""
        return (self.erode_radius if self.erode else 0) + (self.bilateral_radius if self.bilateral else 0)

    def apply(self, depth: torch.Tensor) -> torch.Tensor:
        """Filtered copy of planar depth (H, W) metres."""
        if self.erode:
            depth = erode_depth(depth, self.erode_radius, self.erode_diff_thresh, self.erode_ratio_thresh,
                                self.min_depth)
        if self.bilateral:
            depth = bilateral_filter_depth(depth, self.bilateral_radius, self.bilateral_sigma_spatial,
                                           self.bilateral_sigma_range, self.min_depth, self.bilateral_mean_gate,
                                           self.bilateral_fill)
        return depth
