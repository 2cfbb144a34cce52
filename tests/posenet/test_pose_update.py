"""The one pose update (posenet.pose_update): closed forms, targets that invert it, the tanh bound, SO(3) maps."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from geometry.se3 import so3_exp as np_so3_exp
from geometry.se3 import so3_log as np_so3_log
from posenet.pose_update import apply_update, bounded_rotation, compose_T, rotation_angle, so3_exp, so3_log, targets

DEG = math.pi / 180.0
MAX_ROT = math.radians(20.0)
"""The paper's bound, as a refiner built with max_rotation_deg=20 passes it."""


def _random_rotations(n: int, rng: np.random.Generator) -> torch.Tensor:
    w = rng.normal(size=(n, 3))
    w *= rng.uniform(0, math.pi, (n, 1)) / np.linalg.norm(w, axis=1, keepdims=True)
    return torch.from_numpy(np_so3_exp(w))


def test_zero_update_is_identity():
    rng = np.random.default_rng(0)
    R, t = _random_rotations(5, rng), torch.from_numpy(rng.normal(size=(5, 3)))
    R2, t2 = apply_update(R, t, torch.zeros(5, 3, dtype=torch.float64), torch.zeros(5, 3, dtype=torch.float64), 0.1,
                          MAX_ROT)
    assert torch.equal(t2, t)
    assert torch.equal(R2, R)


def test_update_closed_forms():
    R = torch.eye(3, dtype=torch.float64)[None]
    t = torch.tensor([[0.1, -0.2, 1.0]], dtype=torch.float64)
    dt = torch.tensor([[1.0, 0.0, -0.5]], dtype=torch.float64)
    w = torch.tensor([[0.0, 0.0, math.atanh(0.5)]], dtype=torch.float64)  # tanh = 0.5 -> 10 deg about camera z
    R2, t2 = apply_update(R, t, dt, w, torch.tensor([0.08], dtype=torch.float64), MAX_ROT)
    torch.testing.assert_close(t2, torch.tensor([[0.18, -0.2, 0.96]], dtype=torch.float64))
    c, s = math.cos(10 * DEG), math.sin(10 * DEG)
    torch.testing.assert_close(R2[0], torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=torch.float64))
    # Camera frame: the step is applied on the left, R+ = exp(w) R.
    Rx = torch.from_numpy(np_so3_exp([0.7, 0.0, 0.0]))[None]
    R3, _ = apply_update(Rx, t, dt, w, 0.08, MAX_ROT)
    torch.testing.assert_close(R3, R2 @ Rx)


def test_targets_round_trip_within_bound():
    rng = np.random.default_rng(1)
    n = 64
    R_hyp, t_hyp = _random_rotations(n, rng), torch.from_numpy(rng.normal(size=(n, 3)))
    step = torch.from_numpy(rng.uniform(-19.9, 19.9, (n, 3)) * DEG)  # every component inside the 20 deg bound
    R_gt = so3_exp(step) @ R_hyp
    t_gt = t_hyp + torch.from_numpy(rng.normal(scale=0.05, size=(n, 3)))
    radius = torch.from_numpy(rng.uniform(0.03, 0.15, n))
    dt, w = targets(R_hyp, t_hyp, R_gt, t_gt, radius, MAX_ROT)
    torch.testing.assert_close(dt, (t_gt - t_hyp) / radius[:, None])
    torch.testing.assert_close(bounded_rotation(w), so3_log(R_gt @ R_hyp.transpose(-1, -2)) / MAX_ROT)
    R2, t2 = apply_update(R_hyp, t_hyp, dt, w, radius, MAX_ROT)
    torch.testing.assert_close(t2, t_gt, atol=1e-12, rtol=0)
    torch.testing.assert_close(R2, R_gt, atol=1e-9, rtol=0)
    # float32, as in training
    f = [x.float() for x in (R_hyp, t_hyp, R_gt, t_gt, radius)]
    R2f, t2f = apply_update(f[0], f[1], *targets(*f, MAX_ROT), f[4], MAX_ROT)
    assert float(rotation_angle(R2f, f[2]).max()) < 0.1 * DEG
    torch.testing.assert_close(t2f, f[3], atol=1e-5, rtol=0)


def test_tanh_bound_clips_rotation_targets():
    # Any raw output: each rotation-vector component stays within 20 deg.
    w = torch.tensor([[1e3, -1e3, 0.0], [50.0, 50.0, 50.0]], dtype=torch.float64)
    R2, _ = apply_update(torch.eye(3, dtype=torch.float64).expand(2, 3, 3), torch.zeros(2, 3, dtype=torch.float64),
                         torch.zeros(2, 3, dtype=torch.float64), w, 0.1, MAX_ROT)
    v = so3_log(R2)
    assert float(v.abs().max()) <= MAX_ROT + 1e-12
    torch.testing.assert_close(rotation_angle(torch.eye(3, dtype=torch.float64), R2[1]),
                               torch.tensor(math.sqrt(3) * MAX_ROT, dtype=torch.float64))
    # A 30 deg target about z is clipped to a 20 deg step: 10 deg remain.
    R_gt = so3_exp(torch.tensor([0.0, 0.0, 30 * DEG], dtype=torch.float64))[None]
    I = torch.eye(3, dtype=torch.float64)[None]
    z = torch.zeros(1, 3, dtype=torch.float64)
    dt, w_t = targets(I, z, R_gt, z, 0.1, MAX_ROT)
    torch.testing.assert_close(torch.tanh(w_t), torch.tensor([[0.0, 0.0, 1.0 - 1e-6]], dtype=torch.float64))
    R3, _ = apply_update(I, z, dt, w_t, 0.1, MAX_ROT)
    assert abs(float(rotation_angle(R3, R_gt)[0]) - 10 * DEG) < 1e-5


def test_so3_exp_log_match_geometry_and_are_stable():
    rng = np.random.default_rng(2)
    axes = rng.normal(size=(6, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.array([0.0, 1e-9, 1e-4, 0.3, math.pi - 1e-6, math.pi - 1e-3])
    w = axes * angles[:, None]
    R = so3_exp(torch.from_numpy(w))
    np.testing.assert_allclose(R.numpy(), np_so3_exp(w), atol=1e-12)
    back = so3_log(R).numpy()
    ref = np_so3_log(np_so3_exp(w))
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), angles, atol=1e-9)
    np.testing.assert_allclose(back[:-2], ref[:-2], atol=1e-9)  # near pi the axis sign may flip
    # float32 near zero: no cancellation in Rodrigues
    w32 = torch.tensor([[1e-3, 0.0, 0.0]])
    torch.testing.assert_close(so3_log(so3_exp(w32)), w32, atol=1e-7, rtol=0)
    # finite gradient at zero rotation
    w0 = torch.zeros(1, 3, requires_grad=True)
    so3_exp(w0).sum().backward()
    assert torch.isfinite(w0.grad).all()


def test_the_bound_is_the_callers_argument():
    """A refiner built with another max_rotation_deg updates with that bound; nothing else holds a default."""
    w = torch.tensor([[0.0, 0.0, 1e3]], dtype=torch.float64)  # saturated: the step is the bound itself
    for deg in (10.0, 20.0, 35.0):
        R, _ = apply_update(torch.eye(3, dtype=torch.float64)[None], torch.zeros(1, 3, dtype=torch.float64),
                            torch.zeros(1, 3, dtype=torch.float64), w, 0.1, math.radians(deg))
        assert float(rotation_angle(torch.eye(3, dtype=torch.float64), R[0])) == pytest.approx(math.radians(deg))


def test_compose_T_stacks_rotation_and_translation():
    R = so3_exp(torch.tensor([[0.1, 0.2, 0.3], [0.0, 0.0, 0.0]]))
    T = compose_T(R, torch.tensor([[1.0, 2, 3], [4, 5, 6]]))
    assert T.shape == (2, 4, 4)
    torch.testing.assert_close(T[:, :3, :3], R)
    torch.testing.assert_close(T[:, 3], torch.tensor([[0.0, 0, 0, 1], [0, 0, 0, 1]]))
