"""Refiner targets and the pose update they invert: the one definition training and inference share.

Pose update (DESIGN "pose update")
----------------------------------
A hypothesis ``T = [R | t]`` is a ``T_cam_obj`` (camera frame, metres). With the object radius
``r`` (metres, half the ``models_info.json`` diameter) and the rotation normaliser ``a``
(radians, :data:`ROT_NORMALIZER` = 20 deg by default), one refiner step with outputs ``dt`` (3,)
and ``dR`` (3,) gives::

    t+ = t + dt * r                         dt: camera-frame axes, in object radii (unitless)
    R+ = exp([dR * a]x) @ R                 dR: camera-frame rotation vector divided by a

At inference the network's rotation head gives ``w`` and ``dR = tanh(w)``, so each component of
the applied rotation vector is below ``a``. The two parts are decoupled: the rotation turns the
object about its own origin (``t`` is unchanged by it), about an axis given in camera axes.

Targets (the exact inverse of the update)
-----------------------------------------
For a hypothesis ``T_hyp`` and the ground truth ``T_gt`` of the same instance::

    dt = (t_gt - t_hyp) / r
    dR = so3_log(R_gt @ R_hyp^T) / a        (rotation vector, angle in [0, pi])

so ``apply_update(T_hyp, dt, dR, r, a) == T_gt`` up to float rounding. With the paper's
perturbation (rotation at most 20 deg = ``a``) ``|dR| <= 1``; with translation noise up to
(0.02, 0.02, 0.05) m, ``|dt|`` is up to 0.05 / r per axis. The target is taken to the labelled
ground truth as it is (no reduction over object symmetries).

Relation to the networks (``posenet.pose_update``, written separately, checked by
``tests/training/test_data_targets.py``): its raw targets ``(dt_raw, w_raw) = targets(...)`` have
``dt_raw == dt`` and ``tanh(w_raw) == dR`` whenever every component of ``dR`` lies in (-1, 1),
which always holds for rotations below 20 deg; larger components are clipped there (one step
cannot reach them), while ``dR`` here stays the exact, unclipped inverse. A loss on
``tanh(w) - dR`` and one on ``bounded_rotation(w) - bounded_rotation(w_raw)`` are the same.

Everything here takes leading batch dimensions ``...``; numpy functions compute in float64, the
torch functions in the dtype of their inputs and are differentiable.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from numpy.typing import ArrayLike

from geometry.se3 import so3_exp, so3_log
from posenet import pose_update

ROT_NORMALIZER: float = math.radians(20.0)
"""Default ``a`` of the update rule, radians (the paper's 20 deg)."""


def pose_targets(T_hyp: ArrayLike, T_gt: ArrayLike, radius: ArrayLike,
                 rot_normalizer: float = ROT_NORMALIZER) -> tuple[np.ndarray, np.ndarray]:
    """Refiner targets ``(dt, dR)``, each (..., 3) float64, for hypotheses (..., 4, 4) and GT (..., 4, 4).

    ``radius`` (...) metres broadcasts against the batch dims; see the module docstring.
    """
    T_hyp = _as_T(T_hyp, "pose_targets: T_hyp")
    T_gt = _as_T(T_gt, "pose_targets: T_gt")
    r = _positive(radius, "pose_targets: radius")
    _check_normalizer(rot_normalizer)
    dt = (T_gt[..., :3, 3] - T_hyp[..., :3, 3]) / r[..., None]
    dR = so3_log(T_gt[..., :3, :3] @ np.swapaxes(T_hyp[..., :3, :3], -1, -2)) / rot_normalizer
    return dt, dR


def apply_update(T: ArrayLike, dt: ArrayLike, dR: ArrayLike, radius: ArrayLike,
                 rot_normalizer: float = ROT_NORMALIZER) -> np.ndarray:
    """Updated poses (..., 4, 4) float64: ``t + dt * r``, ``exp(dR * a) @ R`` (numpy)."""
    T = _as_T(T, "apply_update: T")
    r = _positive(radius, "apply_update: radius")
    _check_normalizer(rot_normalizer)
    dt = np.asarray(dt, dtype=np.float64)
    dR = np.asarray(dR, dtype=np.float64)
    out = np.array(np.broadcast_to(T, np.broadcast_shapes(T.shape, dt.shape[:-1] + (4, 4))), dtype=np.float64)
    out[..., :3, 3] = T[..., :3, 3] + dt * r[..., None]
    out[..., :3, :3] = so3_exp(dR * rot_normalizer) @ T[..., :3, :3]
    return out


def apply_update_torch(T: torch.Tensor, dt: torch.Tensor, dR: torch.Tensor, radius: torch.Tensor | float,
                       rot_normalizer: float = ROT_NORMALIZER) -> torch.Tensor:
    """Torch version of :func:`apply_update`: T (..., 4, 4), dt and dR (..., 3), radius (...) -> (..., 4, 4).

    Differentiable in ``dt`` and ``dR``; pass ``dR = tanh(w)`` for a network output ``w``.
    """
    _check_normalizer(rot_normalizer)
    r = torch.as_tensor(radius, dtype=T.dtype, device=T.device)
    R = so3_exp_torch(dR * rot_normalizer) @ T[..., :3, :3]
    t = T[..., :3, 3] + dt * r[..., None]
    top = torch.cat([R, t[..., None]], dim=-1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def so3_exp_torch(w: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) from rotation vectors (..., 3) rad: the networks' own exponential map."""
    return pose_update.so3_exp(w)


def _as_T(T: ArrayLike, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must have shape (..., 4, 4), got {T.shape}")
    return T


def _positive(radius: ArrayLike, name: str) -> np.ndarray:
    r = np.asarray(radius, dtype=np.float64)
    if not np.all(r > 0):
        raise ValueError(f"{name} must be > 0 metres, got min {np.min(r) if r.size else r}")
    return r


def _check_normalizer(a: float) -> None:
    if not a > 0:
        raise ValueError(f"rot_normalizer must be > 0 rad, got {a}")
