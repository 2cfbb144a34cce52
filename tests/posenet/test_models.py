"""Refiner / ranker networks, parametrised over the registry (the pose update rule: test_pose_update.py)."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from posenet.models import (ARCHITECTURES, ROLES, VARIANTS, architecture_role, clean_state_dict, create_model,
                            list_models, model_from_config)
from posenet.models.blocks import sincos_pos_embed

ROOT = Path(__file__).resolve().parents[2]
DEG = math.pi / 180.0


def _inputs(model, batch: int, seed: int = 0, k: int = 3):
    gen = torch.Generator().manual_seed(seed)
    if model.role == "ranker":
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
    if architecture_role(arch) == "refiner":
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


def test_ranker_levels_compose_to_forward(built):
    """forward = forward_head(forward_features(...)): inference encodes pairs in chunks and scores them together."""
    model = built["ranker_small"].eval()
    r, o = model.example_inputs(2, k=5, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        whole = model(r, o)
        feats = torch.cat([model.forward_features(r.flatten(0, 1)[s:s + 3], o.flatten(0, 1)[s:s + 3])
                           for s in range(0, 10, 3)])
        parts = model.forward_head(feats.reshape(2, 5, -1))
    assert feats.shape == (10, 128)
    torch.testing.assert_close(parts, whole, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="forward_head: features must be"):
        model.forward_head(feats)


def test_refiner_rotation_bound_is_its_argument():
    assert create_model("refiner_small").max_rotation == pytest.approx(math.radians(20.0))
    assert create_model("refiner_small", max_rotation_deg=15.0).max_rotation == pytest.approx(math.radians(15.0))
    assert create_model("refiner_small").describe()["pose_update"]["max_rotation_rad"] == pytest.approx(
        math.radians(20.0))


def test_wrong_input_shape_is_a_clear_error(built):
    ref, rank = built["refiner_small"], built["ranker_small"]
    with pytest.raises(ValueError, match=r"Refiner: rendered must be .*6, 96, 96.*got \(2, 6, 64, 64\)"):
        ref(torch.zeros(2, 6, 64, 64), torch.zeros(2, 6, 64, 64))
    with pytest.raises(ValueError, match="Ranker: observed"):
        rank(torch.zeros(1, 2, 6, 96, 96), torch.zeros(1, 2, 3, 96, 96))
    with pytest.raises(ValueError, match="multiple of 8"):
        create_model("refiner", input_size=100)


def test_registry_create_and_config_groups_agree():
    assert set(list_models()) == {"refiner_paper", "refiner_small", "ranker_paper", "ranker_small",
                                  "refiner_foundationpose", "ranker_foundationpose"}
    assert {name: architecture_role(name) for name in ARCHITECTURES} == {
        "refiner": "refiner", "ranker": "ranker", "foundationpose_refiner": "refiner",
        "foundationpose_ranker": "ranker"}
    m = create_model("refiner_small", input_size=64)
    assert m.args == {**VARIANTS["refiner_small"][1], "input_size": 64}
    with pytest.raises(KeyError, match="unknown model 'refiner_huge'"):
        create_model("refiner_huge")
    # configs/model/{paper,small,foundationpose}.yaml hold exactly the registered variants' arguments.
    for group in ("paper", "small", "foundationpose"):
        cfg = OmegaConf.to_container(OmegaConf.load(ROOT / "configs" / "model" / f"{group}.yaml"), resolve=True)
        assert cfg["name"] == group
        for role in ROLES:
            arch, args = VARIANTS[f"{role}_{group}"]
            assert (cfg[role]["name"], cfg[role]["args"]) == (arch, args), (group, role)
            if group == "small":
                assert model_from_config(cfg[role]).args == VARIANTS[f"{role}_small"][1]


def test_clean_state_dict_strips_wrapper_prefixes():
    t = torch.zeros(1)
    assert list(clean_state_dict({"module._orig_mod.a.b": t, "module.c": t, "d.module.e": t})) == ["a.b", "c", "d.module.e"]
