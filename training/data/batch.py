"""Collation of examples into training batches, and the batch schema the networks read.

Refiner batch (``mode="refine"``; B examples, S = crop size, all tensors float32 unless noted)::

    rendered     (B, 6, S, S)   hypothesis render in its window: RGB [0, 1], then normalised xyz
                                (xyz_cam - t_hyp) / radius, 0 off the object and where any |.| >= 2
    render_mask  (B, 1, S, S)   bool, the render's silhouette
    observed     (B, 6, S, S)   observed crop of the same window: RGB [0, 1] (augmented), normalised xyz
                                as above from the filtered, back-projected depth (0 where invalid)
    T_hyp        (B, 4, 4)      hypothesis T_cam_obj (camera frame, metres)
    T_gt         (B, 4, 4)      ground-truth T_cam_obj
    rot_err      (B,)           rotation error of T_hyp to GT, radians, up to object symmetry
    K_crop       (B, 3, 3)      intrinsics of the S x S crop (pixel centres at integers)
    K            (B, 3, 3)      intrinsics of the full image
    box          (B, 4)         window (x0, y0, x1, y1), full-image pixels (continuous)
    radius       (B,)           object radius, metres (half the models_info diameter)
    visib_fract  (B,)           visible fraction of the instance
    obj_id       (B,)           int64
    key          list[str]      "{scene:06d}_{view:06d}/{instance}"

Ranker batch (``mode="rank"``; K hypotheses per example, grouped): the per-hypothesis fields
gain a K axis after B: ``rendered``/``observed`` (B, K, 6, S, S), ``render_mask`` (B, K, 1, S, S),
``T_hyp`` (B, K, 4, 4), ``rot_err`` (B, K), ``K_crop`` (B, K, 3, 3),
``box`` (B, K, 4), plus ``positive`` (B, K) bool (``rot_err`` below the positive angle, 10 deg).
Per-example fields (``T_gt``, ``K``, ``radius``, ``visib_fract``, ``obj_id``, ``key``) keep shape (B, ...).
Refiner targets are not batch fields: they depend on the refiner's rotation bound, and the training stage
computes them from ``T_hyp``, ``T_gt`` and ``radius`` (``training.stages.refiner_targets``).
:func:`flatten_hypotheses` turns a ranker batch into a (B*K)-item refiner-shaped batch for the encoder.

``rendered`` and ``render_mask`` are added by :class:`training.data.render.HypothesisRenderer`
(in the DataLoader workers or in the training process, see :mod:`training.data.pipeline`).
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import torch

PER_HYPOTHESIS = ("rendered", "render_mask", "observed", "T_hyp", "rot_err", "K_crop", "box", "positive")
"""Batch fields with a hypothesis axis K in ranker batches."""


def collate(examples: Sequence[dict[str, Any]], mode: str = "refine",
            positive_angle: float = math.radians(10.0)) -> dict[str, Any]:
    """Stack examples (see :mod:`training.data.examples`) into a batch (module docstring); no render yet."""
    if not examples:
        raise ValueError("collate: no examples")
    if mode not in ("refine", "rank"):
        raise ValueError(f"collate: mode must be 'refine' or 'rank', got {mode!r}")

    def stack(name: str) -> torch.Tensor:
        return torch.stack([e[name] for e in examples])

    obs = torch.cat([stack("obs_rgb").float() / 255.0, stack("obs_xyz").float()], dim=2)  # (B, H, 6, S, S)
    batch: dict[str, Any] = {
        "observed": obs, "T_hyp": stack("T_hyp"), "rot_err": stack("rot_err"),
        "K_crop": stack("K_crop"), "box": stack("box"), "T_gt": stack("T_gt"), "K": stack("K"),
        "radius": torch.tensor([e["radius"] for e in examples], dtype=torch.float32),
        "visib_fract": torch.tensor([e["visib_fract"] for e in examples], dtype=torch.float32),
        "obj_id": torch.tensor([e["obj_id"] for e in examples], dtype=torch.int64),
        "key": [e["key"] for e in examples],
    }
    if mode == "refine":
        if batch["T_hyp"].shape[1] != 1:
            raise ValueError(f"collate: refiner examples carry one hypothesis, got {batch['T_hyp'].shape[1]}")
        for name in ("observed", "T_hyp", "rot_err", "K_crop", "box"):
            batch[name] = batch[name][:, 0]
    else:
        batch["positive"] = batch["rot_err"] < positive_angle
    return batch


def flatten_hypotheses(batch: dict[str, Any]) -> dict[str, Any]:
    """A ranker batch (B, K, ...) as a refiner-shaped batch of B*K items (per-example fields repeated)."""
    B, K = batch["T_hyp"].shape[:2]
    out: dict[str, Any] = {}
    for name, value in batch.items():
        if name in PER_HYPOTHESIS:
            out[name] = value.reshape(B * K, *value.shape[2:])
        elif isinstance(value, torch.Tensor):
            out[name] = value.repeat_interleave(K, dim=0)
        else:
            out[name] = [v for v in value for _ in range(K)]
    return out


def to_device(batch: dict[str, Any], device: torch.device | str, non_blocking: bool = True) -> dict[str, Any]:
    """Copy of ``batch`` with every tensor on ``device`` (other values as they are)."""
    return {k: v.to(device, non_blocking=non_blocking) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
