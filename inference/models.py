"""The two networks at inference: loading exported folders, input normalisation, chunked evaluation.

An exported folder (``posenet.models`` docstring) says what the network was trained on:
``input.size`` (crop side S), ``input.crop_ratio`` and ``input.normalisers``. :class:`NetInput`
holds those; :func:`load_network` reads a folder with no training code (``posenet.models.load_exported``).

Normalisers applied here to both crops of a pair, after rendering/cropping (RGB in [0, 1], xyz
normalised by the object radius): ``{"rgb": {"mean": [3], "std": [3]}}`` gives
``rgb = (rgb - mean) / std`` (absent: no change); ``{"xyz": {"zero_beyond": c}}`` is the
normalised-xyz clip (absent: 2, :data:`posenet.crops.XYZ_CLIP`).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import Tensor, nn

from posenet.crops import XYZ_CLIP
from posenet.models import ExportedModelError, Ranker, load_exported, read_export_config
from posenet.models.blocks import to_tokens


@dataclass(frozen=True)
class NetInput:
    """How a network's crops are made.

    Attributes:
        size: crop side S, pixels.
        crop_ratio: window side / projected object diameter (paper: refiner 1.2, ranker 1.1).
        rgb_mean, rgb_std: per-channel RGB normalisation (identity: 0 and 1).
        xyz_clip: normalised-xyz components with abs >= this zero their pixel.
    """

    size: int
    crop_ratio: float
    rgb_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgb_std: tuple[float, float, float] = (1.0, 1.0, 1.0)
    xyz_clip: float = XYZ_CLIP

    def __post_init__(self) -> None:
        if self.size < 8 or self.crop_ratio <= 0 or self.xyz_clip <= 0 or min(self.rgb_std) <= 0:
            raise ValueError(f"NetInput: need size >= 8, crop_ratio > 0, xyz_clip > 0, rgb_std > 0; got {self}")

    @classmethod
    def from_export_config(cls, cfg: Mapping[str, Any]) -> "NetInput":
        """From a ``config.json`` dict (``read_export_config``)."""
        inp = cfg["input"]
        norm = inp.get("normalisers") or {}
        rgb = norm.get("rgb") or {}
        xyz = norm.get("xyz") or {}
        return cls(size=int(inp["size"][0]), crop_ratio=float(inp["crop_ratio"]),
                   rgb_mean=tuple(float(x) for x in rgb.get("mean", (0.0, 0.0, 0.0))),
                   rgb_std=tuple(float(x) for x in rgb.get("std", (1.0, 1.0, 1.0))),
                   xyz_clip=float(xyz.get("zero_beyond", XYZ_CLIP)))

    def normalise(self, crops: Tensor) -> Tensor:
        """Apply the RGB normalisation to (..., 6, S, S) crops (a no-op for the identity)."""
        if self.rgb_mean == (0.0, 0.0, 0.0) and self.rgb_std == (1.0, 1.0, 1.0):
            return crops
        mean = torch.tensor(self.rgb_mean, dtype=crops.dtype, device=crops.device).view(3, 1, 1)
        std = torch.tensor(self.rgb_std, dtype=crops.dtype, device=crops.device).view(3, 1, 1)
        return torch.cat([(crops[..., :3, :, :] - mean) / std, crops[..., 3:, :, :]], dim=-3)


def load_network(path: str | Path, architecture: str, device: str | torch.device = "cpu") -> tuple[nn.Module, NetInput]:
    """``(network in eval mode on device, its NetInput)`` from an exported folder; checks the architecture."""
    cfg = read_export_config(path)
    if cfg["architecture"] != architecture:
        raise ExportedModelError(f"{Path(path) / 'config.json'}: holds a {cfg['architecture']!r}, but a "
                                 f"{architecture!r} is needed here (refiner and ranker folders swapped?)")
    net = load_exported(path, map_location=device)
    return net, NetInput.from_export_config(cfg)


@torch.no_grad()
def rank_all(ranker: nn.Module, rendered: Tensor, observed: Tensor, chunk: int) -> Tensor:
    """Scores (N,) of N hypotheses of one object, attending across all N at once.

    The ranker's second-level attention couples the hypotheses, so the N hypotheses are one
    group of K = N. For a :class:`posenet.models.Ranker` the per-hypothesis part (pair encoder,
    token attention, pooling: :func:`pair_features`) runs in chunks of ``chunk`` pairs to bound
    memory, then the cross-hypothesis layers and the scoring (:func:`score_features`) run once on
    all N features; the result equals ``ranker(rendered[None], observed[None])[0]``. Any other
    module (a stand-in) is called that way directly. ``rendered``/``observed`` (N, C, S, S).
    """
    if not isinstance(ranker, Ranker):
        return ranker(rendered[None], observed[None])[0]
    step = max(1, chunk)
    feats = [pair_features(ranker, rendered[s:s + step], observed[s:s + step]) for s in range(0, len(rendered), step)]
    return score_features(ranker, torch.cat(feats))


@torch.no_grad()
def pair_features(ranker: Ranker, rendered: Tensor, observed: Tensor) -> Tensor:
    """Per-hypothesis features (n, D) of a :class:`Ranker` (its forward up to the cross-hypothesis layers)."""
    f = ranker.encoder(rendered, observed)
    return ranker.pair_head(to_tokens(f) + ranker.pos_embed)


@torch.no_grad()
def score_features(ranker: Ranker, features: Tensor) -> Tensor:
    """Scores (N,) from the features (N, D) of all N hypotheses of one object (one group)."""
    return ranker.score(ranker.across(features[None])).squeeze(-1)[0]


def auto_batch_size(device: torch.device, size: int, width: float = 1.0, cpu_default: int = 64,
                    cap: int = 1024) -> int:
    """Crop pairs per network call: from free CUDA memory, or ``cpu_default`` on the CPU.

    On CUDA the estimate is about ``4 * S^2 * 200 * max(width, 0.25)`` bytes per pair (activations of
    both crops through the pair encoder in eval mode, renders and crops, with a safety margin), and
    half of the free memory is used, capped at ``cap``.
    """
    if device.type != "cuda":
        return cpu_default
    free, _ = torch.cuda.mem_get_info(device)
    per_pair = 4 * size * size * 200 * max(width, 0.25)
    return int(max(1, min(cap, 0.5 * free // per_pair)))
