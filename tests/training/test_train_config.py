"""The real Hydra configs compose for every option of every group, and the trainer's pieces follow closed forms."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from training.config import check_train_config
from training.curves import ema, plot_learning_curve, read_metrics
from posenet.depth import DepthFilterSpec
from posenet.models import model_from_config, unwrap_model
from posenet.profiles import DEFAULT_PROFILE, PROFILES
from training.recrop import recrop_observed, wide_data_config
from training.stages import STAGES, RankStage, RefineStage, build_stage
from training.trainer.distributed import Launch, resolve_threads, setup_distributed
from training.trainer.optim import make_optimizer, warmup_cosine
from training.trainer.precision import resolve_precision
from training.validate import spearman

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONFIGS / group).glob("*.yaml"))


def compose_train(*overrides: str, hydra_node: bool = False):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose("train", overrides=list(overrides), return_hydra_config=hydra_node)


def test_every_group_option_composes_and_builds(tmp_path):
    assert options("stage") == ["e2e", "rank", "refine"]
    assert {"default", "cpu"} <= set(options("trainer")) and "default" in options("debug")
    for model in options("model"):
        cfg = compose_train(f"model={model}", "data.root=/nowhere")
        assert cfg.data.crop_size == cfg.model.refiner.args.input_size  # crops follow the network's input
        for name in ("refiner", "ranker"):
            net = model_from_config(OmegaConf.to_container(cfg.model[name], resolve=True))
            assert unwrap_model(net).role == name and net.input_size == cfg.data.crop_size
    for trainer in options("trainer"):
        cfg = compose_train(f"trainer={trainer}", "model=small", "data.root=/nowhere")
        opt = make_optimizer([torch.nn.Parameter(torch.zeros(3))], cfg.trainer.optimizer)
        assert opt.param_groups[0]["lr"] == pytest.approx(float(cfg.trainer.optimizer.lr))
        assert resolve_precision(cfg.trainer.precision, torch.device("cpu")) == "32"
        assert resolve_threads(cfg.trainer.threads, 2, 1) >= 1
    for stage, mode in (("refine", "refine"), ("rank", "rank"), ("e2e", "rank")):
        no_models = ["stage.loss.symmetry_aware=false"] if stage == "refine" else []  # symmetries need a dataset
        cfg = compose_train(f"stage={stage}", "model=small", "data.root=/nowhere", "debug=default", *no_models)
        check_train_config(cfg)  # the shipped values pass the checks train() makes first
        check_train_config(compose_train(f"stage={stage}", "data.root=/nowhere", "trainer=cpu"))
        assert cfg.stage.name == stage and cfg.data.mode == mode and cfg.trainer.device == "cpu"
        assert cfg.data.loader.num_workers == 0 and cfg.trainer.max_steps <= 10
        if stage != "e2e":  # e2e needs a dataset (object models); built in test_train.py
            built = build_stage(cfg)
            assert isinstance(built, RefineStage if stage == "refine" else RankStage)
            assert built.data_config(cfg.data).mode == mode
    assert compose_train("stage=rank", "data.root=/x").data.rank.num_hypotheses == 5  # paper K
    assert compose_train("stage=refine", "data.root=/x").stage.epochs == 50
    assert compose_train("stage=e2e", "data.root=/x").stage.epochs == 5
    # Hydra's own output goes inside the run folder, not the repository.
    cfg = compose_train(f"out={tmp_path}/run", "data.root=/x", hydra_node=True)
    assert OmegaConf.select(cfg, "hydra.run.dir") == f"{tmp_path}/run/hydra/rank0"


def test_warmup_cosine_closed_form():
    w, T, s, m = 10, 110, 0.01, 0.05
    assert warmup_cosine(0, w, T, s, m) == pytest.approx(s)
    assert warmup_cosine(5, w, T, s, m) == pytest.approx(s + (1 - s) * 0.5)
    assert warmup_cosine(w, w, T, s, m) == pytest.approx(1.0)
    assert warmup_cosine(60, w, T, s, m) == pytest.approx(m + (1 - m) * 0.5)  # half way through the cosine
    assert warmup_cosine(T, w, T, s, m) == pytest.approx(m)
    assert warmup_cosine(T + 50, w, T, s, m) == pytest.approx(m)
    f = [warmup_cosine(i, w, T, s, m) for i in range(w, T + 1)]
    assert all(a >= b for a, b in zip(f, f[1:]))


def test_precision_and_threads_rules():
    with pytest.raises(ValueError, match="needs CUDA"):
        resolve_precision("bf16", torch.device("cpu"))
    with pytest.raises(ValueError, match="precision"):
        resolve_precision("8", torch.device("cpu"))
    assert resolve_threads(3, 2, 1) == 3
    with pytest.raises(ValueError):
        resolve_threads(0, 0, 1)


def test_recrop_is_an_exact_subwindow_shift():
    """A destination window that is the source shifted by whole pixels copies pixels and re-centres xyz."""
    g = torch.Generator().manual_seed(0)
    N, Sw, S, dx, dy = 2, 24, 12, 5, 3
    K_src = torch.tensor([[30.0, 0, 11.5], [0, 30.0, 11.5], [0, 0, 1]]).expand(N, 3, 3)
    K_dst = K_src.clone()
    K_dst[:, 0, 2] -= dx
    K_dst[:, 1, 2] -= dy  # dst pixel (u, v) is src pixel (u + dx, v + dy)
    t_src = torch.tensor([[0.0, 0.0, 0.5], [0.01, -0.02, 0.6]])
    t_dst = t_src + torch.tensor([[0.01, 0.0, 0.02], [0.0, 0.01, -0.01]])
    radius = torch.tensor([0.05, 0.04])
    xyz = 0.5 * torch.randn(N, 3, Sw, Sw, generator=g)  # normalised on t_src
    xyz[:, :, :4, :4] = 0.0  # an invalid patch
    obs = torch.cat([torch.rand(N, 3, Sw, Sw, generator=g), xyz], 1)
    out = recrop_observed(obs, K_src, t_src, K_dst, t_dst, radius, S, clip=2.0)
    sub = obs[:, :, dy:dy + S, dx:dx + S]
    torch.testing.assert_close(out[:, :3], sub[:, :3], atol=1e-5, rtol=0)
    r = radius[:, None, None, None]
    expect = (sub[:, 3:] * r + (t_src - t_dst)[:, :, None, None]) / r
    valid = (sub[:, 3:] != 0).any(1, keepdim=True) & (expect.abs() < 2).all(1, keepdim=True)
    torch.testing.assert_close(out[:, 3:], torch.where(valid, expect, torch.zeros_like(expect)), atol=1e-5, rtol=0)
    out2 = recrop_observed(obs, K_src, t_src, K_src, t_src, radius, Sw, clip=2.0)
    assert (out2[:, 3:, :4, :4] == 0).all() and (out2[:, 3:, 4:, 4:] != 0).any()  # invalid stays invalid


def test_wide_data_config_keeps_pixel_density():
    cfg = compose_train("data.root=/x", "model=small")
    wide = wide_data_config(cfg.data, 2.0, 96)
    assert wide.crop_size == 192 and wide.refine.crop_ratio == pytest.approx(2.4)
    assert wide.rank.crop_ratio == pytest.approx(2.2) and wide.target.xyz_clip > 100
    assert cfg.data.crop_size == 96  # the original is untouched
    with pytest.raises(ValueError, match="context"):
        wide_data_config(cfg.data, 0.5, 96)


def test_spearman_matches_scipy():
    from scipy.stats import spearmanr

    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(6, 5)), rng.normal(size=(6, 5))
    got = spearman(torch.tensor(a), torch.tensor(b)).numpy()
    want = [spearmanr(x, y).statistic for x, y in zip(a, b)]
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert spearman(torch.tensor([[1.0, 2, 3]]), torch.tensor([[3.0, 2, 1]])).item() == pytest.approx(-1.0)


def test_stage_networks_are_the_stage_classes_not_a_config_key():
    """Which networks a stage trains is its class's ``networks`` (export --all reads it); configs do not repeat it."""
    assert {n: STAGES[n].networks for n in STAGES} == {"refine": ("refiner",), "rank": ("ranker",),
                                                      "e2e": ("refiner", "ranker")}
    for stage in options("stage"):
        assert "networks" not in compose_train(f"stage={stage}", "data.root=/x").stage


def test_data_config_states_the_fpsynth_profile():
    """configs/data/default.yaml's crop ratios, xyz clip, depth filters and backend are the fpsynth profile's."""
    data = compose_train("data.root=/x").data
    p = PROFILES[data.profile]
    assert data.profile == DEFAULT_PROFILE == p.name
    assert (data.refine.crop_ratio, data.rank.crop_ratio, data.target.xyz_clip, data.render.backend) == \
        (p.refine_crop_ratio, p.rank_crop_ratio, p.xyz_clip, p.render_backend)
    assert DepthFilterSpec(**OmegaConf.to_container(data.depth)) == p.depth == DepthFilterSpec()
    assert "rot_normalizer_deg" not in data.target  # the rotation bound is the refiner's argument alone


def test_learning_curve_from_jsonl_and_csv(tmp_path):
    rows = [{"step": s, "split": "train", "loss": 1.0 / s, "lr": 1e-3} for s in range(1, 21)]
    rows += [{"step": 10, "split": "val", "refiner_rot_deg@0": 10.0, "refiner_rot_deg@1": 6.0,
              "refiner_trans_mm@0": 30.0, "refiner_trans_mm@1": 12.0, "ranker_top1": 0.5, "ranker_chance": 0.2}]
    import json

    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    with open(tmp_path / "metrics.csv", "w") as f:
        f.write("step,split,name,value\n")
        for r in rows:
            f.writelines(f"{r['step']},{r['split']},{k},{v}\n" for k, v in r.items() if k not in ("step", "split"))
    from_csv, from_jsonl = read_metrics(tmp_path / "metrics.csv"), read_metrics(tmp_path / "metrics.jsonl")
    assert sorted(map(str, from_csv)) == sorted(map(str, from_jsonl))
    png = plot_learning_curve([tmp_path / "metrics.jsonl", tmp_path / "metrics.csv"], tmp_path / "c.png", ["a", "b"])
    assert png.stat().st_size > 10_000
    np.testing.assert_allclose(ema([1.0, 0.0], 0.25), [1.0, 0.1875 / 0.4375])  # bias-corrected
    np.testing.assert_allclose(ema([2.0] * 7), [2.0] * 7)
    with pytest.raises(FileNotFoundError):
        read_metrics(tmp_path / "missing.jsonl")


def test_radians_default_positive_threshold():
    cfg = compose_train("stage=rank", "data.root=/x")
    assert build_stage(cfg).positive_threshold == pytest.approx(math.radians(10.0))


def test_the_launch_is_read_from_the_environment_the_entry_point_hands_over():
    assert Launch.from_environ({}) == Launch(0, 1, 0)
    assert Launch.from_environ({"RANK": "3", "WORLD_SIZE": "4", "LOCAL_RANK": "1"}) == Launch(3, 4, 1)
    ctx = setup_distributed(OmegaConf.create({"device": "cpu", "dist_backend": "auto"}), Launch(0, 1, 0))
    assert (ctx.rank, ctx.world_size, ctx.local_rank, ctx.device.type) == (0, 1, 0, "cpu")
