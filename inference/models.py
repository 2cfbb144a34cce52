"""The two networks at inference: loading exported folders, ranking many hypotheses at once, batch sizes.

An exported folder says how its network's crops were made (``posenet.export``, ``config.json``'s ``input``):
:func:`load_network` returns the network with its :class:`posenet.net_input.NetInput` (crop size and ratio,
normalisers, depth filters, render backend, profile), read with no training code.

Rankers are used through their two levels (``posenet.models``: ``forward_features`` per pair,
``forward_head`` across a group), whatever their design: :func:`rank_all` encodes pairs in chunks and
scores all of them together.
"""
from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from posenet.export import ExportedModelError, load_exported, read_export_config
from posenet.net_input import NetInput
from posenet.models import architecture_role


def load_network(path: str | Path, role: str, device: str | torch.device = "cpu") -> tuple[nn.Module, NetInput]:
    """``(network in eval mode on device, its NetInput)`` from an exported folder; checks its role (``"refiner"`` or
    ``"ranker"``, ``posenet.models.architecture_role``), whatever its architecture."""
    cfg = read_export_config(path)
    if architecture_role(cfg["architecture"]) != role:
        raise ExportedModelError(f"{Path(path) / 'config.json'}: holds a {cfg['architecture']!r} (a "
                                 f"{architecture_role(cfg['architecture'])}), but a {role} is needed here (refiner "
                                 "and ranker folders swapped?)")
    net = load_exported(path, map_location=device)
    try:
        return net, NetInput.from_export_config(cfg)
    except ValueError as exc:
        raise ExportedModelError(f"{Path(path) / 'config.json'}: {exc}") from exc


@torch.no_grad()
def rank_all(ranker: nn.Module, rendered: Tensor, observed: Tensor, chunk: int) -> Tensor:
    """Scores (N,) of N hypotheses of one object, attending across all N at once.

    The ranker's second-level attention couples the hypotheses, so the N hypotheses are one group of
    K = N: ``ranker.forward_features`` runs on chunks of ``chunk`` pairs to bound memory, then
    ``ranker.forward_head`` once on all N features; the result equals ``ranker(rendered[None],
    observed[None])[0]``. ``rendered``/``observed`` (N, C, S, S).
    """
    step = max(1, chunk)
    feats = [ranker.forward_features(rendered[s:s + step], observed[s:s + step]) for s in range(0, len(rendered), step)]
    return score_group(ranker, torch.cat(feats))


def score_group(ranker: nn.Module, features: Tensor) -> Tensor:
    """Scores (N,) from the features (N, D) of all N hypotheses of one object (one group of K = N)."""
    return ranker.forward_head(features[None])[0]


def check_ranker(ranker: nn.Module, where: str) -> None:
    """Raise TypeError unless ``ranker`` has the two levels inference uses (``posenet.models`` docstring)."""
    missing = [m for m in ("forward_features", "forward_head") if not callable(getattr(ranker, m, None))]
    if missing:
        raise TypeError(f"{where}: the ranker ({type(ranker).__name__}) lacks {missing}: a ranker encodes pairs with "
                        "forward_features(rendered, observed) -> (N, D) and scores groups with forward_head((B, K, D)) "
                        "-> (B, K)")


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
