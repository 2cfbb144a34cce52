"""Opt-in parity with the released FoundationPose code: set FOUNDATIONPOSE_DIR to a checkout of NVlabs/FoundationPose.

The released network files (``learning/models/{network_modules,refine_network,score_network}.py``) are imported
unchanged, with empty stand-ins for the ``Utils`` and ``cv2`` modules they import (they use nothing from them).
Their weights are randomised (BatchNorm statistics too), saved as released runs (``model_best.pth`` +
``config.yml``), imported with ``posenet.released.import_foundationpose``, and both sides run on the same random
crops: the refiner's translation output and the updated pose (the released predictor's update rule:
``t + trans * radius``, ``exp(tanh(rot) * rot_normalizer)^T @ R``) within 1e-5, the scorer's logits within 1e-5
and in the same order.
"""
from __future__ import annotations

import importlib.util
import math
import os
import sys
import types
from pathlib import Path

import pytest
import torch
import yaml

FP_DIR = os.environ.get("FOUNDATIONPOSE_DIR")
pytestmark = pytest.mark.skipif(not FP_DIR, reason="set FOUNDATIONPOSE_DIR to a checkout of NVlabs/FoundationPose")
ROT_NORMALIZER = math.radians(20.0)
RADIUS = 0.06


@pytest.fixture(scope="module")
def released():
    """The released modules (RefineNet, ScoreNetMultiPair), imported from FOUNDATIONPOSE_DIR with empty stand-ins."""
    models = Path(FP_DIR) / "learning" / "models"
    saved = {k: sys.modules.get(k) for k in ("Utils", "cv2", "network_modules")}
    sys.modules["Utils"] = types.ModuleType("Utils")
    sys.modules["cv2"] = types.ModuleType("cv2")
    path = list(sys.path)
    try:
        out = {}
        for name in ("network_modules", "refine_network", "score_network"):
            spec = importlib.util.spec_from_file_location(name, models / f"{name}.py")
            mod = importlib.util.module_from_spec(spec)
            sys.modules[name] = mod
            spec.loader.exec_module(mod)
            out[name] = mod
        yield out
    finally:
        sys.path[:] = path
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
        for name in ("refine_network", "score_network"):
            sys.modules.pop(name, None)


def _randomise(net: torch.nn.Module, seed: int) -> None:
    """Every parameter and BatchNorm statistic drawn afresh: weights scaled by 1 / sqrt(fan-in), biases 0.1 N(0, 1),
    norm scales U(0.5, 1.5), running means 0.2 N(0, 1), running variances U(0.5, 2)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=g) / math.sqrt(p[0].numel()) if p.dim() > 1
                    else 0.1 * torch.randn(p.shape, generator=g))
        for m in net.modules():
            if isinstance(m, (torch.nn.BatchNorm2d, torch.nn.LayerNorm)):
                m.weight.uniform_(0.5, 1.5, generator=g)
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.copy_(0.2 * torch.randn(m.running_mean.shape, generator=g))
                m.running_var.uniform_(0.5, 2.0, generator=g)


def _save_run(net: torch.nn.Module, folder: Path, config: dict) -> Path:
    folder.mkdir(parents=True)
    torch.save({"model": net.state_dict()}, folder / "model_best.pth")
    (folder / "config.yml").write_text(yaml.safe_dump(config))
    return folder


def _crops(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Random (rendered, observed) crops (n, 6, 160, 160): RGB in [0, 1], xyz in [-2, 2) object radii."""
    g = torch.Generator().manual_seed(seed)
    make = lambda: torch.cat([torch.rand((n, 3, 160, 160), generator=g),  # noqa: E731
                              4 * torch.rand((n, 3, 160, 160), generator=g) - 2], dim=1)
    return make(), make()


def test_imported_networks_reproduce_the_released_outputs(released, tmp_path):
    from omegaconf import OmegaConf

    from inference.models import load_network
    from posenet.pose_update import apply_update, so3_exp
    from posenet.released import import_foundationpose

    common = {"c_in": 6, "use_BN": True, "input_resize": [160, 160], "normalize_xyz": True, "use_normal": False,
              "zfar": float("inf")}
    ref_cfg = {**common, "crop_ratio": 1.2, "trans_rep": "tracknet", "rot_rep": "axis_angle",
               "rot_normalizer": ROT_NORMALIZER, "trans_normalizer": [0.02, 0.02, 0.05], "w_rot": 0.1,
               "batch_size": 64, "lr": 0.0001}
    score_cfg = {**common, "crop_ratio": 1.1}
    theirs_ref = released["refine_network"].RefineNet(cfg=OmegaConf.create(ref_cfg), c_in=6)
    theirs_score = released["score_network"].ScoreNetMultiPair(cfg=OmegaConf.create(score_cfg), c_in=6)
    _randomise(theirs_ref, 1)
    _randomise(theirs_score, 2)
    out = import_foundationpose(tmp_path / "imported", refiner=_save_run(theirs_ref, tmp_path / "2023-10-28-18-33-37",
                                                                         ref_cfg),
                                scorer=_save_run(theirs_score, tmp_path / "2024-01-11-20-02-45", score_cfg))
    ours_ref, ref_in = load_network(out["refiner"], "refiner")
    ours_score, score_in = load_network(out["ranker"], "ranker")
    assert (ref_in.profile, score_in.profile, ref_in.crop_ratio, score_in.crop_ratio) == (
        "foundationpose", "foundationpose", 1.2, 1.1)
    theirs_ref.eval()
    theirs_score.eval()

    # Refiner: translation output and the updated pose.
    A, B = _crops(4, 3)
    g = torch.Generator().manual_seed(4)
    R = so3_exp(0.8 * torch.randn((4, 3), generator=g, dtype=torch.float64))
    t = torch.tensor([[0.01, -0.02, 0.6], [0.0, 0.03, 0.5], [-0.05, 0.0, 0.8], [0.02, 0.02, 0.7]], dtype=torch.float64)
    with torch.no_grad():
        want = theirs_ref(A, B)
        got = ours_ref(A, B)
    trans_err = float((got["dt"] - want["trans"]).abs().max())
    R_want = so3_exp(torch.tanh(want["rot"].double()) * ROT_NORMALIZER).transpose(-1, -2) @ R
    t_want = t + want["trans"].double() * RADIUS
    R_got, t_got = apply_update(R, t, got["dt"].double(), got["w"].double(), RADIUS, ours_ref.max_rotation)
    pose_err = max(float((R_got - R_want).abs().max()), float((t_got - t_want).abs().max()))

    # Scorer: logits of B = 2 observations x L = 5 hypotheses, and their order.
    L = 5
    A, B = _crops(2 * L, 5)
    with torch.no_grad():
        want_s = theirs_score(A, B, L=L)["score_logit"]
        got_s = ours_score(A.reshape(2, L, 6, 160, 160), B.reshape(2, L, 6, 160, 160))
    score_err = float((got_s - want_s).abs().max())
    print(f"\nparity: refiner translation max |diff| {trans_err:.3g}, updated pose max |diff| {pose_err:.3g}; "
          f"scorer logits max |diff| {score_err:.3g} (logit spread {float(want_s.std()):.3g})")
    assert trans_err < 1e-5 and pose_err < 1e-5
    assert score_err < 1e-5
    assert torch.equal(got_s.argsort(dim=1, descending=True), want_s.argsort(dim=1, descending=True))
    assert float(want["trans"].abs().max()) > 1e-3 and float(want_s.std()) > 1e-3  # not a vacuous comparison
