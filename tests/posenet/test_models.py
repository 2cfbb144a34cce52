"""Refiner / ranker networks (parametrised over the registry) and the pose update rule."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from geometry.se3 import so3_exp as np_so3_exp
from geometry.se3 import so3_log as np_so3_log
from posenet.models import (
    ARCHITECTURES,
    MAX_ROTATION_RAD,
    VARIANTS,
    apply_update,
    clean_state_dict,
    create_model,
    list_models,
    model_from_config,
    rotation_angle,
    so3_exp,
    so3_log,
    targets,
)
from posenet.models.blocks import sincos_pos_embed

ROOT = Path(__file__).resolve().parents[2]
DEG = math.pi / 180.0


def _inputs(model, batch: int, seed: int = 0, k: int = 3):
    gen = torch.Generator().manual_seed(seed)
    if model.architecture == "ranker":
        return model.example_inputs(batch, k=k, generator=gen)
    return model.example_inputs(batch, generator=gen)


@pytest.fixture(scope="module")
def built():
    """Every registered variant, built once (seeded)."""
    torch.manual_seed(0)
    return {name: create_model(name) for name in list_models()}


# ------------------------------------------------------------------ networks, for every registered variant
def test_positional_embedding_starts_sinusoidal_and_tells_tokens_apart(built):
    pe = sincos_pos_embed(12, 128)[0]  # (144, 128), token i = (row i // 12, column i % 12)
    assert pe.shape == (144, 128) and float(pe.abs().max()) <= 1.0
    # Row half: sin(row * f), cos(row * f), f = 10000^(-i/32); column half likewise.
    row, col = 5, 7
    f = 10000.0 ** (-torch.arange(32, dtype=torch.float64) / 32)
    want = torch.cat([torch.sin(row * f), torch.cos(row * f), torch.sin(col * f), torch.cos(col * f)]).float()
    torch.testing.assert_close(pe[row * 12 + col], want)
    # Every token differs from every other one, so the mean-pooled heads can tell where a feature lies.
    d = torch.cdist(pe, pe) + torch.eye(144) * 1e3
    assert float(d.min()) > 0.1
    # The networks start from it (a learned parameter; training may move it).
    torch.testing.assert_close(built["refiner_small"].pos_embed.detach()[0], pe)
    with pytest.raises(ValueError, match="multiple of 4"):
        sincos_pos_embed(4, 6)


@pytest.mark.parametrize("name", list_models())
def test_output_shapes_and_token_grid(built, name):
    model = built[name].eval()
    arch, args = VARIANTS[name]
    S = args["input_size"]
    tokens = (S // 8) ** 2
    width = model.encoder.out_channels
    assert model.pos_embed.shape == (1, tokens, width)
    B, K = (2, 3) if "small" in name else (1, 2)  # the paper variants are slow on 2 cores
    with torch.no_grad():
        out = model(*_inputs(model, B, k=K))
    if arch == "refiner":
        assert set(out) == {"dt", "w"} and out["dt"].shape == (B, 3) and out["w"].shape == (B, 3)
    else:
        assert out.shape == (B, K)


@pytest.mark.parametrize("name", list_models())
def test_forward_backward_reaches_every_parameter(name):
    # Same layers at a 32x32 input (4x4 tokens): every parameter exists and is reached, at 1/25 of the cost.
    torch.manual_seed(0)
    model = create_model(name, input_size=32).train()
    out = model(*_inputs(model, 2))
    loss = sum(v.square().sum() for v in out.values()) if isinstance(out, dict) else out.square().sum()
    loss.backward()
    for pname, p in model.named_parameters():
        assert p.grad is not None, pname
        assert torch.isfinite(p.grad).all(), pname
        assert p.grad.abs().sum() > 0, pname


def test_paper_sizes_match_design(built):
    # DESIGN: 20x20 tokens of 512 at 160x160, about 17 M parameters.
    for name in ("refiner_paper", "ranker_paper"):
        m = built[name]
        assert m.pos_embed.shape == (1, 400, 512)
        assert 16.5e6 < sum(p.numel() for p in m.parameters()) < 17.5e6
    assert built["refiner_small"].pos_embed.shape == (1, 144, 128)


def test_refiner_batch_items_are_independent_in_eval(built):
    # The encoder runs both crops as one batch and slices them apart: items must not mix.
    model = built["refiner_small"].eval()
    r, o = _inputs(model, 3)
    with torch.no_grad():
        full, first = model(r, o), model(r[:1], o[:1])
    torch.testing.assert_close(full["dt"][:1], first["dt"], atol=1e-5, rtol=0)
    torch.testing.assert_close(full["w"][:1], first["w"], atol=1e-5, rtol=0)


def test_ranker_is_permutation_equivariant_over_hypotheses(built):
    model = built["ranker_small"].eval()
    r, o = model.example_inputs(2, k=4, generator=torch.Generator().manual_seed(1))
    perm = torch.tensor([2, 0, 3, 1])
    with torch.no_grad():
        s, s_perm = model(r, o), model(r[:, perm], o[:, perm])
    torch.testing.assert_close(s_perm, s[:, perm], atol=1e-5, rtol=0)
    assert not torch.allclose(s[:, 0], s[:, 1])  # and the scores do depend on the hypothesis


def test_wrong_input_shape_is_a_clear_error(built):
    ref, rank = built["refiner_small"], built["ranker_small"]
    with pytest.raises(ValueError, match=r"Refiner: rendered must be .*6, 96, 96.*got \(2, 6, 64, 64\)"):
        ref(torch.zeros(2, 6, 64, 64), torch.zeros(2, 6, 64, 64))
    with pytest.raises(ValueError, match="Ranker: observed"):
        rank(torch.zeros(1, 2, 6, 96, 96), torch.zeros(1, 2, 3, 96, 96))
    with pytest.raises(ValueError, match="multiple of 8"):
        create_model("refiner", input_size=100)


def test_registry_create_and_config_groups_agree():
    assert set(list_models()) == {"refiner_paper", "refiner_small", "ranker_paper", "ranker_small"}
    m = create_model("refiner_small", input_size=64)
    assert m.args == {**VARIANTS["refiner_small"][1], "input_size": 64}
    with pytest.raises(KeyError, match="unknown model 'refiner_huge'"):
        create_model("refiner_huge")
    # configs/model/{paper,small}.yaml hold exactly the registered variants' arguments.
    for group in ("paper", "small"):
        cfg = OmegaConf.to_container(OmegaConf.load(ROOT / "configs" / "model" / f"{group}.yaml"), resolve=True)
        assert cfg["name"] == group
        for arch in ARCHITECTURES:
            assert cfg[arch]["name"] == arch
            assert cfg[arch]["args"] == VARIANTS[f"{arch}_{group}"][1], (group, arch)
            if group == "small":
                assert model_from_config(cfg[arch]).args == VARIANTS[f"{arch}_small"][1]


def test_clean_state_dict_strips_wrapper_prefixes():
    t = torch.zeros(1)
    assert list(clean_state_dict({"module._orig_mod.a.b": t, "module.c": t, "d.module.e": t})) == ["a.b", "c", "d.module.e"]


# ------------------------------------------------------------------ the pose update rule
def _random_rotations(n: int, rng: np.random.Generator) -> torch.Tensor:
    w = rng.normal(size=(n, 3))
    w *= rng.uniform(0, math.pi, (n, 1)) / np.linalg.norm(w, axis=1, keepdims=True)
    return torch.from_numpy(np_so3_exp(w))


def test_zero_update_is_identity():
    rng = np.random.default_rng(0)
    R, t = _random_rotations(5, rng), torch.from_numpy(rng.normal(size=(5, 3)))
    R2, t2 = apply_update(R, t, torch.zeros(5, 3, dtype=torch.float64), torch.zeros(5, 3, dtype=torch.float64), 0.1)
    assert torch.equal(t2, t)
    assert torch.equal(R2, R)


def test_update_closed_forms():
    R = torch.eye(3, dtype=torch.float64)[None]
    t = torch.tensor([[0.1, -0.2, 1.0]], dtype=torch.float64)
    dt = torch.tensor([[1.0, 0.0, -0.5]], dtype=torch.float64)
    w = torch.tensor([[0.0, 0.0, math.atanh(0.5)]], dtype=torch.float64)  # tanh = 0.5 -> 10 deg about camera z
    R2, t2 = apply_update(R, t, dt, w, torch.tensor([0.08], dtype=torch.float64))
    torch.testing.assert_close(t2, torch.tensor([[0.18, -0.2, 0.96]], dtype=torch.float64))
    c, s = math.cos(10 * DEG), math.sin(10 * DEG)
    torch.testing.assert_close(R2[0], torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=torch.float64))
    # Camera frame: the step is applied on the left, R+ = exp(w) R.
    Rx = torch.from_numpy(np_so3_exp([0.7, 0.0, 0.0]))[None]
    R3, _ = apply_update(Rx, t, dt, w, 0.08)
    torch.testing.assert_close(R3, R2 @ Rx)


def test_targets_round_trip_within_bound():
    rng = np.random.default_rng(1)
    n = 64
    R_hyp, t_hyp = _random_rotations(n, rng), torch.from_numpy(rng.normal(size=(n, 3)))
    step = torch.from_numpy(rng.uniform(-19.9, 19.9, (n, 3)) * DEG)  # every component inside the 20 deg bound
    R_gt = so3_exp(step) @ R_hyp
    t_gt = t_hyp + torch.from_numpy(rng.normal(scale=0.05, size=(n, 3)))
    radius = torch.from_numpy(rng.uniform(0.03, 0.15, n))
    dt, w = targets(R_hyp, t_hyp, R_gt, t_gt, radius)
    torch.testing.assert_close(dt, (t_gt - t_hyp) / radius[:, None])
    R2, t2 = apply_update(R_hyp, t_hyp, dt, w, radius)
    torch.testing.assert_close(t2, t_gt, atol=1e-12, rtol=0)
    torch.testing.assert_close(R2, R_gt, atol=1e-9, rtol=0)
    # float32, as in training
    f = [x.float() for x in (R_hyp, t_hyp, R_gt, t_gt, radius)]
    R2f, t2f = apply_update(f[0], f[1], *targets(*f), f[4])
    assert float(rotation_angle(R2f, f[2]).max()) < 0.1 * DEG
    torch.testing.assert_close(t2f, f[3], atol=1e-5, rtol=0)


def test_tanh_bound_clips_rotation_targets():
    # Any raw output: each rotation-vector component stays within 20 deg.
    w = torch.tensor([[1e3, -1e3, 0.0], [50.0, 50.0, 50.0]], dtype=torch.float64)
    R2, _ = apply_update(torch.eye(3, dtype=torch.float64).expand(2, 3, 3), torch.zeros(2, 3, dtype=torch.float64),
                         torch.zeros(2, 3, dtype=torch.float64), w, 0.1)
    v = so3_log(R2)
    assert float(v.abs().max()) <= MAX_ROTATION_RAD + 1e-12
    torch.testing.assert_close(rotation_angle(torch.eye(3, dtype=torch.float64), R2[1]),
                               torch.tensor(math.sqrt(3) * MAX_ROTATION_RAD, dtype=torch.float64))
    # A 30 deg target about z is clipped to a 20 deg step: 10 deg remain.
    R_gt = so3_exp(torch.tensor([0.0, 0.0, 30 * DEG], dtype=torch.float64))[None]
    I = torch.eye(3, dtype=torch.float64)[None]
    z = torch.zeros(1, 3, dtype=torch.float64)
    dt, w_t = targets(I, z, R_gt, z, 0.1)
    torch.testing.assert_close(torch.tanh(w_t), torch.tensor([[0.0, 0.0, 1.0 - 1e-6]], dtype=torch.float64))
    R3, _ = apply_update(I, z, dt, w_t, 0.1)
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
