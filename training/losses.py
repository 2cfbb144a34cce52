"""Losses: refiner L2 on the pose update, ranker triplet (contrast-validated) and InfoNCE.

Each loss returns a dict of tensors: ``"loss"`` (scalar, to backpropagate) plus parts and counters to log.

Refiner::

    loss_trans = mean_b || dt_pred - dt_target ||^2                    translation in object radii (camera frame)
    loss_rot   = mean_b || tanh(w_pred) - clip(dR_target, -1, 1) ||^2  rotation vector in units of max_rotation
    loss       = weight_trans * loss_trans + weight_rot * loss_rot      (paper: weights 1, 1)

``dR_target`` is the rotation from hypothesis to ground truth as a camera-frame rotation vector
divided by the refiner's ``max_rotation``: ``log(R_gt R_hyp^T) / max_rotation``, i.e.
``bounded_rotation(w_target)`` of ``posenet.pose_update.targets`` (``training.stages.refiner_targets``).
The rotation term ("dR") thus compares the bounded steps the update actually applies
(``tanh(w) * max_rotation``), both terms are dimensionless and O(1), and a component beyond
``max_rotation`` (clipped to +-1) asks for the largest step the update can make.

Ranker, over K hypotheses per object with scores ``s`` (B, K) (higher = better) and rotation errors
``e`` (B, K) (rad, ideally symmetry-aware). Hypothesis i is a *valid positive* when ``e_i < threshold``
(10 deg; "contrast validation": a hypothesis far from the ground truth is never pushed up).

- triplet: every pair (i, j) of one object with i a valid positive and ``e_j > e_i`` costs
  ``max(0, s_j - s_i + margin)``; the loss is the mean over all such pairs in the batch.
- infonce: for each object whose best hypothesis ``i* = argmin e`` is a valid positive,
  ``-log softmax(s / temperature)[i*]``; the loss is the mean over those objects.

With no valid pair (or object) the loss is 0, still attached to the graph, and ``"valid"`` is False.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Literal

import torch
from torch import Tensor

from posenet.pose_update import apply_update

POSITIVE_THRESHOLD_RAD = math.radians(10.0)
"""Contrast validation: a hypothesis can be a positive only when its rotation error is below this (rad)."""


def refiner_loss(
    pred: Mapping[str, Tensor],
    dt_target: Tensor,
    dR_target: Tensor,
    weight_trans: float = 1.0,
    weight_rot: float = 1.0,
) -> dict[str, Tensor]:
    """L2 losses of the refiner's raw outputs ``pred = {"dt", "w"}`` (B, 3) against ``dt_target`` (B, 3)
    (object radii) and ``dR_target`` (B, 3) (rotation vector / max_rot); see the module docstring."""
    loss_trans = (pred["dt"] - dt_target).pow(2).sum(-1).mean()
    loss_rot = (torch.tanh(pred["w"]) - dR_target.clamp(-1.0, 1.0)).pow(2).sum(-1).mean()
    return {"loss": weight_trans * loss_trans + weight_rot * loss_rot, "loss_trans": loss_trans, "loss_rot": loss_rot}


REFINER_LOSSES = ("l2", "points")
"""Refiner losses (``stage.loss.kind``): the paper's L2 on the update, or disentangled point matching."""


def point_matching_loss(
    pred: Mapping[str, Tensor],
    T_hyp: Tensor,
    R_gt: Tensor,
    t_gt: Tensor,
    radius: Tensor,
    max_rotation: float,
    points: Tensor,
    weight_trans: float = 1.0,
    weight_rot: float = 1.0,
) -> dict[str, Tensor]:
    """Disentangled point matching of the refined pose (CosyPose's and MegaPose's refiner loss), in object radii.

    The refined pose ``(R+, t+)`` is :func:`posenet.pose_update.apply_update` of the raw outputs ``pred`` on
    ``T_hyp`` (B, 4, 4); ``points`` (B, P, 3) are model points (object frame, m), ``R_gt`` (B, 3, 3) and ``t_gt``
    (B, 3) the pose to reach (symmetry-aware ``R_gt`` where wanted), ``radius`` (B,) m::

        loss_rot   = mean_b mean_p || (R+ - R_gt) X_p || / radius     the rotation alone (translation at GT)
        loss_trans = mean_b || t+ - t_gt || / radius                  the translation alone (every point moves so)

    A rotation error thus costs what it moves the object's points, as it moves them in the crops, and both terms
    are distances (not squares), so small residual errors keep a gradient of full size.
    """
    R_new, t_new = apply_update(T_hyp[:, :3, :3], T_hyp[:, :3, 3], pred["dt"], pred["w"], radius, max_rotation)
    diff = (points @ (R_new - R_gt).transpose(-1, -2))  # (B, P, 3)
    loss_rot = (torch.linalg.vector_norm(diff, dim=-1).mean(-1) / radius).mean()
    loss_trans = (torch.linalg.vector_norm(t_new - t_gt, dim=-1) / radius).mean()
    return {"loss": weight_trans * loss_trans + weight_rot * loss_rot, "loss_trans": loss_trans, "loss_rot": loss_rot}


def triplet_ranking_loss(
    scores: Tensor,
    rot_err: Tensor,
    margin: float = 0.1,
    positive_threshold: float = POSITIVE_THRESHOLD_RAD,
) -> dict[str, Tensor]:
    """Pose-conditioned triplet loss with contrast validation; ``scores``, ``rot_err`` (B, K).

    Returns ``loss``, ``n_pairs`` (number of (positive, negative) pairs), ``has_positive`` (B,) bool,
    ``valid`` (bool scalar: at least one pair).
    """
    _check_scores(scores, rot_err, "triplet_ranking_loss")
    positive = rot_err < positive_threshold  # (B, K)
    pairs = positive[:, :, None] & (rot_err[:, None, :] > rot_err[:, :, None])  # [b, i, j]: i positive, j worse
    hinge = torch.relu(scores[:, None, :] - scores[:, :, None] + margin)  # [b, i, j] = s_j - s_i + margin
    n_pairs = pairs.sum()
    loss = (hinge * pairs).sum() / n_pairs.clamp(min=1)
    return {"loss": loss, "n_pairs": n_pairs, "has_positive": positive.any(-1), "valid": n_pairs > 0}


def infonce_ranking_loss(
    scores: Tensor,
    rot_err: Tensor,
    temperature: float = 1.0,
    positive_threshold: float = POSITIVE_THRESHOLD_RAD,
) -> dict[str, Tensor]:
    """InfoNCE over the K hypotheses with the best one as the positive, when it passes contrast validation.

    Returns ``loss``, ``n_groups`` (objects that count), ``has_positive`` (B,) bool, ``valid`` (bool scalar).
    """
    _check_scores(scores, rot_err, "infonce_ranking_loss")
    best = rot_err.argmin(-1)  # (B,)
    has_pos = rot_err.gather(-1, best[:, None])[:, 0] < positive_threshold
    nll = torch.logsumexp(scores / temperature, -1) - scores.gather(-1, best[:, None])[:, 0] / temperature
    n = has_pos.sum()
    loss = (nll * has_pos).sum() / n.clamp(min=1)
    return {"loss": loss, "n_groups": n, "has_positive": has_pos, "valid": n > 0}


def ranking_loss(
    kind: Literal["triplet", "infonce"],
    scores: Tensor,
    rot_err: Tensor,
    margin: float = 0.1,
    temperature: float = 1.0,
    positive_threshold: float = POSITIVE_THRESHOLD_RAD,
) -> dict[str, Tensor]:
    """The ranker loss named by ``kind`` (the paper's triplet, or InfoNCE for the ablation); other arguments as in each."""
    if kind == "triplet":
        return triplet_ranking_loss(scores, rot_err, margin, positive_threshold)
    if kind == "infonce":
        return infonce_ranking_loss(scores, rot_err, temperature, positive_threshold)
    raise ValueError(f"ranking_loss: kind must be 'triplet' or 'infonce', got {kind!r}")


def _check_scores(scores: Tensor, rot_err: Tensor, who: str) -> None:
    if scores.dim() != 2 or scores.shape != rot_err.shape:
        raise ValueError(f"{who}: scores and rot_err must both be (B, K), got {tuple(scores.shape)} and {tuple(rot_err.shape)}")
