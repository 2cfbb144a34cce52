"""Refiner targets invert the pose update exactly (numpy and torch)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from geometry.se3 import geodesic_distance, make_T, random_rotation, so3_exp
from training.data.targets import (ROT_NORMALIZER, apply_update, apply_update_torch, pose_targets,
                                   so3_exp_torch)


def _poses(rng, n):
    return make_T(random_rotation(rng, n), rng.uniform(-0.3, 0.3, (n, 3)) + [0, 0, 0.8])


def test_targets_closed_form_and_round_trip():
    rng = np.random.default_rng(0)
    T_gt = _poses(rng, 16)
    w = rng.normal(size=(16, 3))
    w *= (rng.uniform(0, math.radians(20), 16) / np.linalg.norm(w, axis=1))[:, None]
    T_hyp = T_gt.copy()
    T_hyp[:, :3, :3] = so3_exp(-w) @ T_gt[:, :3, :3]  # R_gt = exp(w) R_hyp
    T_hyp[:, :3, 3] += [0.01, -0.02, 0.04]
    radius = rng.uniform(0.03, 0.15, 16)
    dt, dR = pose_targets(T_hyp, T_gt, radius)
    np.testing.assert_allclose(dt, -np.array([0.01, -0.02, 0.04]) / radius[:, None], atol=1e-12)
    np.testing.assert_allclose(dR, w / ROT_NORMALIZER, atol=1e-9)
    assert np.all(np.linalg.norm(dR, axis=1) <= 1.0 + 1e-9)  # |rotation| <= 20 deg = a
    T_up = apply_update(T_hyp, dt, dR, radius)
    np.testing.assert_allclose(T_up, T_gt, atol=1e-12)


def test_torch_update_matches_numpy_and_is_differentiable():
    rng = np.random.default_rng(1)
    T = _poses(rng, 8)
    dt, dR = rng.normal(size=(8, 3)) * 0.3, rng.uniform(-1, 1, (8, 3))
    radius = rng.uniform(0.03, 0.15, 8)
    want = apply_update(T, dt, dR, radius, math.radians(15))
    dR_t = torch.tensor(dR, requires_grad=True)
    got = apply_update_torch(torch.tensor(T), torch.tensor(dt), dR_t, torch.tensor(radius), math.radians(15))
    np.testing.assert_allclose(got.detach().numpy(), want, atol=1e-12)
    got[..., :3, :3].sum().backward()
    assert dR_t.grad is not None and torch.isfinite(dR_t.grad).all()


@pytest.mark.parametrize("scale", [0.0, 1e-6, 0.3, 3.0])
def test_so3_exp_torch_matches_numpy(scale):
    w = np.random.default_rng(2).normal(size=(10, 3)) * scale
    np.testing.assert_allclose(so3_exp_torch(torch.tensor(w)).numpy(), so3_exp(w), atol=1e-12)


def test_update_rotates_about_object_origin_in_camera_axes():
    T = make_T(np.eye(3), [0.1, 0.0, 1.0])
    out = apply_update(T, np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.05)  # 20 deg about camera z
    np.testing.assert_allclose(out[:3, 3], T[:3, 3])
    assert geodesic_distance(out[:3, :3], np.eye(3)) == pytest.approx(math.radians(20))
    np.testing.assert_allclose(out[:3, :3] @ [1.0, 0, 0], [math.cos(math.radians(20)), math.sin(math.radians(20)), 0],
                               atol=1e-12)


def test_bad_radius_is_rejected():
    with pytest.raises(ValueError, match="radius"):
        pose_targets(np.eye(4), np.eye(4), 0.0)


def test_targets_agree_with_the_refiner_pose_update():
    """The data targets are the networks' update rule inverted: dR == tanh(w_target) of posenet.models."""
    pu = pytest.importorskip("posenet.pose_update")
    if not all(hasattr(pu, n) for n in ("targets", "apply_update", "bounded_rotation")):
        pytest.skip("posenet.pose_update lacks targets/apply_update/bounded_rotation")
    rng = np.random.default_rng(3)
    T_gt = _poses(rng, 32)
    w = rng.normal(size=(32, 3))
    w *= (rng.uniform(0, math.radians(19), 32) / np.linalg.norm(w, axis=1))[:, None]
    T_hyp = T_gt.copy()
    T_hyp[:, :3, :3] = so3_exp(w) @ T_gt[:, :3, :3]
    T_hyp[:, :3, 3] += rng.uniform(-0.05, 0.05, (32, 3))
    radius = rng.uniform(0.03, 0.15, 32)
    dt, dR = pose_targets(T_hyp, T_gt, radius)
    t = {k: torch.tensor(v) for k, v in dict(Rh=T_hyp[:, :3, :3], th=T_hyp[:, :3, 3], Rg=T_gt[:, :3, :3],
                                              tg=T_gt[:, :3, 3], r=radius).items()}
    dt_raw, w_raw = pu.targets(t["Rh"], t["th"], t["Rg"], t["tg"], t["r"])
    np.testing.assert_allclose(dt_raw.numpy(), dt, atol=1e-9)
    np.testing.assert_allclose(pu.bounded_rotation(w_raw).numpy(), dR, atol=1e-6)
    R, tt = pu.apply_update(t["Rh"], t["th"], dt_raw, w_raw, t["r"])
    np.testing.assert_allclose(R.numpy(), T_gt[:, :3, :3], atol=1e-6)
    np.testing.assert_allclose(tt.numpy(), T_gt[:, :3, 3], atol=1e-9)
