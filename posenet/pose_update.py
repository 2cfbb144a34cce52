"""The refiner's pose update and its inverse (the training targets), in torch: the one definition.

Training (targets, losses, e2e refinement, validation) and inference (estimation, tracking) all call
:func:`apply_update` and :func:`targets` from here; there is no other implementation, numpy or torch.

Poses are ``T_cam_obj``: ``R`` (..., 3, 3) maps object directions into the OpenCV camera frame,
``t`` (..., 3) is the object origin in the camera frame, metres. ``radius`` (...) is the object's
radius (half its diameter), metres. The refiner predicts raw, unbounded outputs ``dt_raw`` and
``w_raw`` (..., 3) and the update is (DESIGN.md, "pose update")::

    t+ = t + dt_raw * radius                           translation step in the camera frame, in object radii
    R+ = exp(tanh(w_raw) * max_rotation) @ R           rotation step about the object origin, camera axes

``tanh`` acts per component, so each component of the rotation vector lies in (-max_rotation,
max_rotation) and the step angle is below sqrt(3) * max_rotation. Translation and rotation are
decoupled: the rotation turns the object about its own origin, it does not move it.

The rotation bound ``max_rotation`` (radians) is an argument of the refiner and nothing else: the
model argument ``max_rotation_deg`` (``configs/model/*.yaml``, paper 20) gives ``Refiner.max_rotation``,
and every caller passes that attribute of the network it runs. No function here has a default for it,
and no data or training config key repeats it.

``targets`` inverts the rule: the raw outputs that take a hypothesis exactly onto the ground truth.
The translation target is exact for any offset. The rotation target is exact only when every
component of ``log(R_gt @ R_hyp^T)`` is smaller than ``max_rotation`` in magnitude; a larger
component cannot be reached in one step and is clipped to ``+-(1 - eps) * max_rotation`` (the step
then goes as far as it can in the right direction). ``bounded_rotation(w_target)`` is the clipped
rotation vector in units of ``max_rotation`` (``dR``), which is what the refiner loss compares with
``bounded_rotation(w_pred)``.
"""
from __future__ import annotations

import torch
from torch import Tensor

_CLIP_EPS = 1e-6  # keeps atanh finite for clipped rotation targets


def skew(v: Tensor) -> Tensor:
    """Cross-product matrices: ``skew(v) @ x == cross(v, x)``; (..., 3) -> (..., 3, 3)."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(v.shape + (3,))


def so3_exp(rotvec: Tensor) -> Tensor:
    """Rotation matrices from rotation vectors (axis * angle, rad); (..., 3) -> (..., 3, 3).

    Rodrigues with ``1 - cos(a) = 2 sin^2(a / 2)``, accurate in float32 at small angles; finite
    gradients at zero.
    """
    theta2 = (rotvec * rotvec).sum(-1)
    zero = theta2 == 0
    theta = torch.sqrt(torch.where(zero, torch.ones_like(theta2), theta2))
    a = torch.where(zero, torch.ones_like(theta), torch.sin(theta) / theta)
    half_sinc = torch.sin(0.5 * theta) / (0.5 * theta)
    b = torch.where(zero, torch.full_like(theta, 0.5), 0.5 * half_sinc * half_sinc)
    k = skew(rotvec)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand(k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_log(R: Tensor) -> Tensor:
    """Rotation vectors (rad, angle in [0, pi]) from rotation matrices; (..., 3, 3) -> (..., 3).

    Goes through the unit quaternion (largest-pivot extraction), so it is accurate at every
    angle, including near 0 and near pi (where the axis sign is arbitrary).
    """
    q = _matrix_to_quaternion(R)  # (..., 4) as (w, x, y, z), w >= 0
    w, v = q[..., 0], q[..., 1:]
    s = torch.linalg.vector_norm(v, dim=-1)
    angle = 2.0 * torch.atan2(s, w)
    # angle / s -> 2 / w as s -> 0; w >= 1/2 wherever s is tiny, so the fallback is safe.
    safe_s = torch.where(s > 0, s, torch.ones_like(s))
    scale = torch.where(s > 0, angle / safe_s, 2.0 / w.clamp(min=0.5))
    return v * scale[..., None]


def rotation_angle(R1: Tensor, R2: Tensor) -> Tensor:
    """Geodesic angle (rad, [0, pi]) between rotations ``R1`` and ``R2`` (..., 3, 3), batch dims broadcast."""
    return torch.linalg.vector_norm(so3_log(R2 @ R1.transpose(-1, -2)), dim=-1)


def bounded_rotation(w_raw: Tensor) -> Tensor:
    """``tanh(w_raw)``: the rotation step in units of ``max_rotation``, each component in (-1, 1)."""
    return torch.tanh(w_raw)


def apply_update(
    R: Tensor,
    t: Tensor,
    dt_raw: Tensor,
    w_raw: Tensor,
    radius: Tensor | float,
    max_rotation: float,
) -> tuple[Tensor, Tensor]:
    """Refined pose ``(R+, t+)`` from a hypothesis and raw refiner outputs.

    Args:
        R: (..., 3, 3) hypothesis ``R_cam_obj``.
        t: (..., 3) hypothesis translation, camera frame, metres.
        dt_raw: (..., 3) translation step in object radii, camera frame.
        w_raw: (..., 3) raw rotation output; the step is ``tanh(w_raw) * max_rotation`` (rad, camera axes).
        radius: (...) or a float: object radius, metres.
        max_rotation: per-component bound of the rotation step, rad: the refiner's ``max_rotation``.
    Returns:
        ``R+`` (..., 3, 3) and ``t+`` (..., 3); differentiable in every input.
    """
    radius = torch.as_tensor(radius, dtype=t.dtype, device=t.device)
    t_new = t + dt_raw * radius[..., None]
    R_new = so3_exp(bounded_rotation(w_raw) * max_rotation) @ R
    return R_new, t_new


@torch.no_grad()
def targets(
    R_hyp: Tensor,
    t_hyp: Tensor,
    R_gt: Tensor,
    t_gt: Tensor,
    radius: Tensor | float,
    max_rotation: float,
) -> tuple[Tensor, Tensor]:
    """Raw outputs ``(dt_target, w_target)`` (..., 3) with ``apply_update(R_hyp, t_hyp, *targets) == (R_gt, t_gt)``.

    ``dt_target = (t_gt - t_hyp) / radius``. ``w_target = atanh(clip(log(R_gt R_hyp^T) / max_rotation))``,
    where components of magnitude >= ``max_rotation`` are clipped to ``+-(1 - 1e-6)`` before the atanh:
    for those the round trip stops short of the ground truth (see the module docstring).
    Shapes as in ``apply_update``; no gradient.
    """
    radius = torch.as_tensor(radius, dtype=t_hyp.dtype, device=t_hyp.device)
    dt = (t_gt - t_hyp) / radius[..., None]
    rotvec = so3_log(R_gt @ R_hyp.transpose(-1, -2))
    unit = (rotvec / max_rotation).clamp(-1.0 + _CLIP_EPS, 1.0 - _CLIP_EPS)
    return dt, torch.atanh(unit)


def compose_T(R: Tensor, t: Tensor) -> Tensor:
    """4x4 poses (..., 4, 4) from ``R`` (..., 3, 3) and ``t`` (..., 3), e.g. the output of :func:`apply_update`."""
    top = torch.cat([R, t[..., None]], dim=-1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def _matrix_to_quaternion(R: Tensor) -> Tensor:
    """Unit quaternions (..., 4) as (w, x, y, z) with w >= 0 from rotation matrices (..., 3, 3)."""
    r = R.reshape(R.shape[:-2] + (9,)).unbind(-1)
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = r
    # 4 q_i^2 for i = w, x, y, z; extracting from the largest keeps the division well conditioned.
    sq = torch.stack([
        1.0 + m00 + m11 + m22,
        1.0 + m00 - m11 - m22,
        1.0 - m00 + m11 - m22,
        1.0 - m00 - m11 + m22,
    ], dim=-1)
    # Row i holds 4 q_i * q, the quaternion recovered from pivot i (up to the 4 q_i factor).
    cand = torch.stack([
        torch.stack([sq[..., 0], m21 - m12, m02 - m20, m10 - m01], -1),
        torch.stack([m21 - m12, sq[..., 1], m10 + m01, m02 + m20], -1),
        torch.stack([m02 - m20, m10 + m01, sq[..., 2], m12 + m21], -1),
        torch.stack([m10 - m01, m20 + m02, m21 + m12, sq[..., 3]], -1),
    ], dim=-2)
    best = sq.argmax(-1)
    q = torch.gather(cand, -2, best[..., None, None].expand(best.shape + (1, 4)))[..., 0, :]
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)
