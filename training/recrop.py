"""Re-cropping: network inputs for arbitrary poses, cut out of wider observed crops (e2e training, validation).

The loader reads observed crops ``context`` times wider than the network's window (crop side
``context * S`` px, crop ratio ``context * ratio``, :func:`wide_data_config`), with the xyz map left
unclipped; :class:`PairBuilder` cuts the S x S window of any pose out of that wide crop (an exact
pinhole re-crop: ``uv_new = K_new K_wide^-1 uv_wide``, :func:`recrop_observed`), re-centres and clips the
xyz map on the new translation, and renders the pose in the same window. Only parts of a new window
outside the wide crop read as 0, so iterated refinement sees what a crop of the full image would show.
Windows are :func:`posenet.crops.crop_windows`, as everywhere else.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import kornia
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor

from geometry.errors import ConfigError
from posenet.crops import XYZ_CLIP, WindowRule, XyzRule, crop_windows, inverse_K
from training.data.render import HypothesisRenderer

UNCLIPPED_XYZ = 1.0e4
"""``data.target.xyz_clip`` of wide loaders: keep every observed point, :class:`PairBuilder` clips after re-centring."""
MIN_WINDOW_DEPTH = 0.01
"""Windows of poses with t_z below this (m; a diverged refinement) are centred at this depth instead."""


def recrop_observed(observed: Tensor, K_src: Tensor, t_src: Tensor, K_dst: Tensor, t_dst: Tensor, radius: Tensor,
                    size: int, clip: float = XYZ_CLIP, rule: XyzRule | None = None) -> Tensor:
    """Observed network input (N, 6, size, size) of new windows, cut out of wider observed crops.

    Args:
        observed: (N, 6, Sw, Sw) RGB [0, 1] and xyz normalised on ``t_src`` (``(xyz - t_src) / radius``,
            0 where invalid; unclipped, see ``UNCLIPPED_XYZ``).
        K_src, K_dst: (N, 3, 3) intrinsics of the source crops and of the new windows (same camera).
        t_src, t_dst: (N, 3) translations (m) the source and the new xyz maps are centred on.
        radius: (N,) object radii, m.
        size: side of the new windows, px.
        clip: normalised xyz components with abs >= clip zero their pixel (after re-centring).
        rule: the whole xyz rule instead (:class:`posenet.crops.XyzRule`: per-component zeroing, near limit).
    """
    dev = observed.device
    K_src64, K_dst64 = K_src.detach().double().cpu().numpy(), K_dst.detach().double().cpu().numpy()
    M = torch.as_tensor(K_dst64 @ inverse_K(K_src64), dtype=torch.float32, device=dev)[:, :2]  # src px -> dst px
    rgb, xyz_n = observed[:, :3].float(), observed[:, 3:].float()
    valid = (xyz_n != 0).any(dim=1, keepdim=True)
    xyz_cam = torch.where(valid, xyz_n * radius[:, None, None, None] + t_src[:, :, None, None], torch.zeros_like(xyz_n))
    warp = kornia.geometry.transform.warp_affine
    rgb_w = warp(rgb, M, (size, size), mode="bilinear", padding_mode="zeros", align_corners=True)
    geo = warp(torch.cat([xyz_cam, valid.float()], 1), M, (size, size), mode="nearest", padding_mode="zeros",
               align_corners=True)
    xyz_w = (rule or XyzRule(float(clip))).apply(geo[:, :3], t_dst.float(), radius.float(), geo[:, 3:] > 0.5)
    return torch.cat([rgb_w, xyz_w], dim=1)


class PairBuilder:
    """(rendered, observed) network inputs for arbitrary poses, re-cut from a wide batch (module docstring).

    Args:
        renderer: renders hypotheses into windows (its device is where the outputs live).
        size: network input side S, px.
        clip: normalised-xyz clip of the network inputs (data.target.xyz_clip of the training data, 2).
        xyz: the xyz rule of each network role (``{"refiner": XyzRule, "ranker": XyzRule}``, the profile's); None:
            whole-pixel zeroing at ``clip`` for both.
        window: how window boxes are drawn (the profile's :class:`posenet.crops.WindowRule`).
    """

    def __init__(self, renderer: HypothesisRenderer, size: int, clip: float = XYZ_CLIP,
                 xyz: Mapping[str, XyzRule] | None = None, window: WindowRule = WindowRule()):
        self.renderer, self.size, self.clip = renderer, int(size), float(clip)
        self.xyz = dict(xyz or {role: XyzRule(self.clip) for role in ("refiner", "ranker")})
        self.window = window

    def __call__(self, src: Mapping[str, Any], T: Tensor, crop_ratio: float,
                 role: str = "refiner") -> dict[str, Tensor]:
        """Inputs of the ``role`` network (``"refiner"`` or ``"ranker"``) for poses T (N, 4, 4) from a flat wide
        batch ``src`` (N items with observed, K_crop, T_hyp, K, radius, obj_id).

        Returns ``rendered``, ``observed`` (N, 6, S, S), ``render_mask`` (N, 1, S, S) bool, ``K_crop`` (N, 3, 3).
        """
        T = T.detach().float()
        radius = src["radius"].float()
        rule = self.xyz[role]
        K_new = _window_intrinsics(T[:, :3, 3], src["K"], radius, crop_ratio, self.size, self.window)
        observed = recrop_observed(src["observed"], src["K_crop"], src["T_hyp"][:, :3, 3].float(), K_new,
                                   T[:, :3, 3], radius, self.size, rule=rule)
        rendered, mask = self.renderer.render_inputs(src["obj_id"].tolist(), T, K_new, radius, xyz=rule)
        dev = observed.device
        return {"rendered": rendered.to(dev), "observed": observed, "render_mask": mask.to(dev), "K_crop": K_new}


def _window_intrinsics(t: Tensor, K: Tensor, radius: Tensor, crop_ratio: float, size: int,
                       window: WindowRule = WindowRule()) -> Tensor:
    """(N, 3, 3) float32 intrinsics of the ``size``-px windows (:func:`posenet.crops.crop_windows`) of translations
    t (N, 3) m (t_z at least :data:`MIN_WINDOW_DEPTH`), full-image K (N, 3, 3), radii (N,) m."""
    t_np = t.detach().double().cpu().numpy().copy()
    t_np[:, 2] = t_np[:, 2].clip(min=MIN_WINDOW_DEPTH)
    _, K_crop = crop_windows(t_np, K.detach().double().cpu().numpy(), 2.0 * radius.detach().double().cpu().numpy(),
                             crop_ratio, size, window)
    return torch.as_tensor(K_crop, dtype=torch.float32, device=t.device)


def wide_data_config(data: DictConfig, context: float, size: int) -> DictConfig:
    """Copy of a data config whose observed crops are ``context`` times wider (for :class:`PairBuilder`).

    Crop side ``round(context * size)`` px and crop ratios x ``context`` keep the pixel density of the
    network's windows; the xyz map is not clipped (``UNCLIPPED_XYZ``).
    """
    if context < 1.0:
        raise ConfigError(f"context must be >= 1 (observed crops at least as wide as the network's window), "
                          f"got {context}")
    cfg = OmegaConf.create(OmegaConf.to_container(data, resolve=True))
    cfg.crop_size = int(round(context * size))
    cfg.refine.crop_ratio = float(data.refine.crop_ratio) * context
    cfg.rank.crop_ratio = float(data.rank.crop_ratio) * context
    cfg.target.xyz_clip = UNCLIPPED_XYZ
    return cfg
