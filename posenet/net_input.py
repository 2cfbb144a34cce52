"""The input contract of an exported network: how its crops were made (``config.json``'s ``input``).

:class:`NetInput` reads it back from a ``config.json`` dict (absent parts mean the preprocessing profile's);
:func:`input_extra` writes it, as the ``extra_config`` of :func:`posenet.export.export`. The folder format itself
is :mod:`posenet.export`'s.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from posenet.crops import XYZ_CLIP, WindowRule, XyzRule
from posenet.depth import DepthFilterSpec
from posenet.export import ExportedModelError
from posenet.models import ARCHITECTURES
from posenet.profiles import DEFAULT_PROFILE, PROFILES
from posenet.render import BACKENDS, DEFAULT_BACKEND
from posenet.render.shading import Shading


@dataclass(frozen=True)
class NetInput:
    """How a network's crops are made (``config.json``'s ``input``, :mod:`posenet.export`).

    Attributes:
        size: crop side S, pixels.
        crop_ratio: window side / projected object diameter (paper: refiner 1.2, ranker 1.1).
        rgb_mean, rgb_std: per-channel RGB normalisation (identity: 0 and 1).
        xyz_clip: normalised-xyz components with abs >= this zero their pixel.
        depth: the depth filters of the training data; None: the profile's.
        render_backend: the render backend that drew the training crops (``posenet.render.BACKENDS``).
        profile: the preprocessing profile (``posenet.profiles.PROFILES``).
        xyz_per_component, xyz_min_depth: the rest of the xyz rule (:attr:`xyz_rule`).
        window: how the crop window is drawn (``posenet.crops.WindowRule``).
        shading: the shading of the hypothesis renders as trained; None (not recorded): the profile's, at the
            caller's ambient.
    """

    size: int
    crop_ratio: float
    rgb_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgb_std: tuple[float, float, float] = (1.0, 1.0, 1.0)
    xyz_clip: float = XYZ_CLIP
    depth: DepthFilterSpec | None = None
    render_backend: str = DEFAULT_BACKEND
    profile: str = DEFAULT_PROFILE
    xyz_per_component: bool = False
    xyz_min_depth: float = 0.0
    window: WindowRule = WindowRule()
    shading: Shading | None = None

    @property
    def xyz_rule(self) -> XyzRule:
        """The normalised-xyz rule of this network's crops (:class:`posenet.crops.XyzRule`)."""
        return XyzRule(self.xyz_clip, self.xyz_per_component, self.xyz_min_depth)

    def __post_init__(self) -> None:
        if self.size < 8 or self.crop_ratio <= 0 or self.xyz_clip <= 0 or min(self.rgb_std) <= 0:
            raise ValueError(f"NetInput: need size >= 8, crop_ratio > 0, xyz_clip > 0, rgb_std > 0; got {self}")
        if self.render_backend not in BACKENDS:
            raise ValueError(f"NetInput: render_backend must be one of {sorted(BACKENDS)}, got {self.render_backend!r}")
        if self.profile not in PROFILES:
            raise ValueError(f"NetInput: profile must be one of {sorted(PROFILES)}, got {self.profile!r}")

    @classmethod
    def from_export_config(cls, cfg: Mapping[str, Any]) -> "NetInput":
        """From a ``config.json`` dict (:func:`read_export_config`); absent parts mean the profile's."""
        inp = cfg["input"]
        profile = PROFILES[inp.get("profile", DEFAULT_PROFILE)]
        role = ARCHITECTURES[cfg["architecture"]].role
        prule = profile.xyz_rule(role)
        norm = inp.get("normalisers") or {}
        rgb = norm.get("rgb") or {}
        xyz = norm.get("xyz") or {}
        depth = norm.get("depth")
        if isinstance(depth, Mapping):
            try:
                depth = DepthFilterSpec(**depth)
            except TypeError as exc:
                raise ExportedModelError(f"input.normalisers.depth {dict(depth)} is not a depth filter spec "
                                         f"({exc})") from exc
        try:
            window = WindowRule(**inp["window"]) if isinstance(inp.get("window"), Mapping) else profile.window
            shading = Shading(**inp["shading"]) if isinstance(inp.get("shading"), Mapping) else None
        except (TypeError, ValueError) as exc:
            raise ExportedModelError(f"input.window / input.shading {inp.get('window')} / {inp.get('shading')} "
                                     f"cannot be read ({exc})") from exc
        zero = xyz.get("zero", "component" if prule.per_component else "pixel")
        if zero not in ("pixel", "component"):
            raise ExportedModelError(f"input.normalisers.xyz.zero must be 'pixel' or 'component', got {zero!r}")
        return cls(size=int(inp["size"][0]), crop_ratio=float(inp["crop_ratio"]),
                   rgb_mean=tuple(float(x) for x in rgb.get("mean", (0.0, 0.0, 0.0))),
                   rgb_std=tuple(float(x) for x in rgb.get("std", (1.0, 1.0, 1.0))),
                   xyz_clip=float(xyz.get("zero_beyond", profile.xyz_clip)),
                   depth=depth if isinstance(depth, DepthFilterSpec) else None,
                   render_backend=str(inp.get("render_backend", profile.render_backend)), profile=profile.name,
                   xyz_per_component=zero == "component", xyz_min_depth=float(xyz.get("min_depth", prule.min_depth)),
                   window=window, shading=shading)

    def normalise(self, crops: Tensor) -> Tensor:
        """Apply the RGB normalisation to (..., 6, S, S) crops (a no-op for the identity)."""
        if self.rgb_mean == (0.0, 0.0, 0.0) and self.rgb_std == (1.0, 1.0, 1.0):
            return crops
        mean = torch.tensor(self.rgb_mean, dtype=crops.dtype, device=crops.device).view(3, 1, 1)
        std = torch.tensor(self.rgb_std, dtype=crops.dtype, device=crops.device).view(3, 1, 1)
        return torch.cat([(crops[..., :3, :, :] - mean) / std, crops[..., 3:, :, :]], dim=-3)


def input_extra(crop_ratio: float, xyz_clip: float, depth: DepthFilterSpec, render_backend: str = DEFAULT_BACKEND,
                profile: str = DEFAULT_PROFILE, rgb_mean: tuple[float, float, float] = (0.0, 0.0, 0.0),
                rgb_std: tuple[float, float, float] = (1.0, 1.0, 1.0), xyz_per_component: bool = False,
                xyz_min_depth: float = 0.0, window: WindowRule | None = None,
                shading: Shading | None = None) -> dict[str, Any]:
    """The ``extra_config`` entries of :func:`posenet.export.export` that say how the crops were made, in the form
    :meth:`NetInput.from_export_config` reads back: ``crop_ratio``, ``normalisers`` (rgb, xyz, depth),
    ``render_backend``, ``profile``, and ``window`` and ``shading`` when given (add ``data_manifest_hash`` for a
    complete extra config)."""
    out = {
        "crop_ratio": float(crop_ratio),
        "normalisers": {
            "rgb": {"range": [0.0, 1.0], "mean": [float(x) for x in rgb_mean], "std": [float(x) for x in rgb_std]},
            "xyz": {"centre": "hypothesis_translation", "scale": "object_radius", "zero_beyond": float(xyz_clip),
                    "zero": "component" if xyz_per_component else "pixel", "min_depth": float(xyz_min_depth)},
            "depth": dataclasses.asdict(depth),
        },
        "render_backend": str(render_backend),
        "profile": str(profile),
    }
    if window is not None:
        out["window"] = dataclasses.asdict(window)
    if shading is not None:
        out["shading"] = dataclasses.asdict(shading)
    return out
