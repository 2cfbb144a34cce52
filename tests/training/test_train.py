"""The trainer on the tiny generated dataset: loss goes down, exact resume, rank / e2e stages, export, validation,
re-cropping, symmetric targets, DDP under torchrun."""
from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from dataset.integrity import data_manifest_hash
from training.checkpoint_file import read_checkpoint
from training.data import build_loader
from posenet.export import load_exported
from posenet.models import create_model
from training.checkpoint_export import export_checkpoint
from training.networks import build_networks
from training.recrop import PairBuilder, wide_data_config
from training.train import train
from training.validate import Validator

ROOT = Path(__file__).resolve().parents[2]
SHRINK = ["debug=default", "model=small", "model.refiner.args.input_size=64", "model.ranker.args.input_size=64",
          "data.instances.min_px_count_visib=30", "data.batch_size=4", "trainer.optimizer.lr=1e-3"]
"""The real configs, shrunk: CPU, no workers, 64 px crops of the small networks, batches of 4."""


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def cfg_for(tmp_path: Path, dataset: Path, name: str, *overrides: str):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("train", overrides=[*SHRINK, f"data.root={dataset}", f"out={tmp_path / name}", *overrides])


def losses(run: Path) -> dict[int, float]:
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    out = {}
    for r in rows:
        if r["split"] == "train":
            assert r["step"] not in out, f"step {r['step']} logged twice"
            out[r["step"]] = r["loss"]
    return out


def test_training_lowers_the_loss_and_writes_a_run(dataset, tmp_path):
    """The real loop (optimiser, schedule, clipping, logging) on one fixed batch: the loss falls by more than half."""
    cfg = cfg_for(tmp_path, dataset, "run", "trainer.max_steps=24", "trainer.checkpoint_every=12",
                  "trainer.tensorboard=true", f"val_root={dataset}", "val.max_batches=1", "data.augment.enabled=false")
    batch = next(iter(build_loader(cfg.data, num_workers=0)))
    res = train(cfg, batches=lambda start: itertools.repeat(batch))
    curve = losses(tmp_path / "run")
    assert sorted(curve) == list(range(1, 25)) and res["step"] == 24
    assert np.mean([curve[s] for s in (22, 23, 24)]) < 0.5 * curve[1], curve
    run = tmp_path / "run"
    assert {p.name for p in (run / "checkpoints").glob("*.pt")} == {"step_00000012.pt", "step_00000024.pt", "last.pt"}
    assert any((run / "tb").iterdir()) and (run / "panels" / "refiner_step_00000024.png").is_file()
    val = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if '"val"' in x]
    assert len(val) == 1 and val[0]["step"] == 24 and "refiner_rot_deg@3" in val[0]
    ck = read_checkpoint(run / "checkpoints" / "last.pt")
    assert ck["step"] == 24 and ck["extra"]["crop_ratio"] == 1.2
    assert ck["extra"]["data_manifest_hash"] == data_manifest_hash(dataset)
    assert ck["optimizer"] is not None and ck["scheduler"]["last_epoch"] == 24
    # Export works on the trainer's checkpoint and reproduces the network.
    out = export_checkpoint(run / "checkpoints" / "last.pt", tmp_path / "export")
    cfgj = json.loads((out / "config.json").read_text())
    assert cfgj["training_data"]["manifest_hash"] == data_manifest_hash(dataset)
    assert cfgj["input"]["crop_ratio"] == 1.2 and cfgj["input"]["size"] == [64, 64]
    loaded = load_exported(out)
    ref = create_model("refiner", **ck["model_args"])
    ref.load_state_dict(ck["model"])
    x = loaded.example_inputs(2, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(loaded(*x), ref.eval()(*x), rtol=0, atol=0)
    # A fresh run refuses to mix into a folder with checkpoints.
    with pytest.raises(FileExistsError, match="resume=true"):
        train(cfg)


def test_resume_continues_the_exact_step_count_and_loss_curve(dataset, tmp_path):
    """Train 6 steps; separately train to step 5 (a checkpoint between passes), resume to 6: identical curves."""
    common = ["trainer.max_steps=6", "trainer.checkpoint_every=3", "model.refiner.args.dropout=0.2"]  # RNG matters
    full = train(cfg_for(tmp_path, dataset, "full", *common))
    part = train(cfg_for(tmp_path, dataset, "part", *common, "trainer.stop_at_step=5"))
    assert part["step"] == 5 and read_checkpoint(tmp_path / "part" / "checkpoints" / "last.pt")["step"] == 5
    # Fake an interrupted run: a metric row after the last checkpoint must be dropped on resume.
    with open(tmp_path / "part" / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"step": 6, "split": "train", "loss": 123.0}) + "\n")
    res = train(cfg_for(tmp_path, dataset, "part", *common, "resume=true"))
    assert res["start_step"] == 5 and res["step"] == 6 and full["step"] == 6
    a, b = losses(tmp_path / "full"), losses(tmp_path / "part")
    assert sorted(a) == sorted(b) == list(range(1, 7))
    np.testing.assert_allclose([b[s] for s in range(1, 7)], [a[s] for s in range(1, 7)], rtol=0, atol=1e-6)
    wa = read_checkpoint(tmp_path / "full" / "checkpoints" / "last.pt")["model"]
    wb = read_checkpoint(tmp_path / "part" / "checkpoints" / "last.pt")["model"]
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=1e-6)


def test_a_time_budget_stops_with_a_checkpoint_and_a_validation(dataset, tmp_path):
    """trainer.max_minutes: the loop stops at the first step past the budget, saves, validates, says so."""
    res = train(cfg_for(tmp_path, dataset, "timed", "trainer.max_steps=500", "trainer.max_minutes=1e-6",
                        f"val_root={dataset}"))
    assert res["timed_out"] and res["step"] == 1 and res["max_steps"] == 500 and res["val"]
    assert read_checkpoint(tmp_path / "timed" / "checkpoints" / "last.pt")["step"] == 1
    assert not train(cfg_for(tmp_path, dataset, "untimed", "trainer.max_steps=2"))["timed_out"]


def test_rank_then_e2e_from_checkpoints(dataset, tmp_path):
    rank = train(cfg_for(tmp_path, dataset, "rank", "stage=rank", "trainer.max_steps=2", "data.batch_size=2"))
    assert math.isfinite(rank["loss_last"])
    assert rank["checkpoints"] == {"ranker": str(tmp_path / "rank/checkpoints/last.pt")}
    refine = train(cfg_for(tmp_path, dataset, "refine", "trainer.max_steps=1"))
    cfg = cfg_for(tmp_path, dataset, "e2e", "stage=e2e", "trainer.max_steps=2", "data.batch_size=2",
                  f"init.refiner={refine['checkpoint']}", f"init.ranker={rank['checkpoint']}")
    # init.* loads the earlier stages' weights.
    nets = build_networks(cfg, ["refiner", "ranker"])
    saved = read_checkpoint(rank["checkpoint"])["model"]
    for k, v in nets["ranker"].state_dict().items():
        torch.testing.assert_close(v, saved[k], rtol=0, atol=0)
    e2e = train(cfg)
    assert math.isfinite(e2e["loss_last"]) and e2e["step"] == 2
    rows = [json.loads(x) for x in (tmp_path / "e2e" / "metrics.jsonl").read_text().splitlines()]
    assert {"loss_refiner", "loss_ranker", "rot_err_refined_deg"} <= set(rows[-1])
    ranker_ck = read_checkpoint(tmp_path / "e2e" / "checkpoints" / "ranker" / "last.pt")
    assert ranker_ck["model_name"] == "ranker" and ranker_ck["step"] == 2 and ranker_ck["extra"]["crop_ratio"] == 1.1
    assert read_checkpoint(e2e["checkpoint"])["model_name"] == "refiner"
    # Both of e2e's networks changed (both update).
    after = read_checkpoint(e2e["checkpoints"]["ranker"])["model"]
    assert any(not torch.equal(after[k], saved[k]) for k in saved)
    # init.ranker_encoder starts the ranker's pair encoder from the refiner; the ranker's own layers stay fresh.
    enc = cfg_for(tmp_path, dataset, "enc", "stage=rank", f"init.ranker_encoder={refine['checkpoint']}")
    ranker = build_networks(enc, ["ranker"])["ranker"].state_dict()
    ref = read_checkpoint(refine["checkpoint"])["model"]
    copied = [k for k in ranker if k.startswith("encoder.") or k == "pos_embed"]
    assert copied and all(torch.equal(ranker[k], ref[k]) for k in copied)
    with pytest.raises(ValueError, match="init.ranker_encoder=.*expected a refiner"):
        build_networks(cfg_for(tmp_path, dataset, "enc2", "stage=rank",
                               f"init.ranker_encoder={rank['checkpoint']}"), ["ranker"])
    # A model config that does not match an init checkpoint is a clear error.
    bad = cfg_for(tmp_path, dataset, "bad", "stage=e2e", "model.ranker.args.width=0.5",
                  f"init.ranker={rank['checkpoint']}")
    with pytest.raises(ValueError, match="init.ranker"):
        build_networks(bad, ["ranker"])


class _OracleRefiner(torch.nn.Module):
    """Returns the exact update for the first step of each batch (the pose update's targets), zero afterwards."""

    def __init__(self, batches, steps: int):
        super().__init__()
        from posenet.pose_update import targets

        self.steps, self.calls, self.max_rotation = steps, 0, math.radians(20.0)
        self.targets = [targets(b["T_hyp"][:, :3, :3], b["T_hyp"][:, :3, 3], b["T_gt"][:, :3, :3], b["T_gt"][:, :3, 3],
                                b["radius"], self.max_rotation) for b in batches]

    def forward(self, rendered, observed):
        b, it = divmod(self.calls, self.steps)
        self.calls += 1
        dt, w = self.targets[b]
        return {"dt": dt, "w": w} if it == 0 else {"dt": torch.zeros_like(dt), "w": torch.zeros_like(w)}


class _ScoreRanker(torch.nn.Module):
    """Scores = sign * rotation error of the cached batches, in order."""

    def __init__(self, batches, sign: float):
        super().__init__()
        self.errs, self.sign, self.calls = [b["rot_err"].float() for b in batches], sign, 0

    def forward(self, rendered, observed):
        self.calls += 1
        return self.sign * self.errs[self.calls - 1]


def test_validation_counts_every_example_whatever_the_batch_size(dataset, tmp_path):
    """One pass over the val set, the short last batch included (training drops it to keep one batch size)."""
    def count(size: int) -> dict[str, int]:
        cfg = cfg_for(tmp_path / str(size), dataset, "val", f"val_root={dataset}", "val.max_batches=1000",
                      f"val.batch_size={size}")
        return {mode: sum(len(b["obj_id"]) for b in Validator(cfg).batches(mode)) for mode in ("refine", "rank")}

    every = count(1)  # batches of one: none can be short
    n = every["refine"]
    assert n >= 3, every
    size = n // 2 + 1  # does not divide n, whatever n the settled piles give: the last batch is short
    assert n % size and count(size) == every


def test_validation_measures_its_own_instances_when_training_filters_others(dataset, tmp_path):
    """A run that trains on other instances (``data.instances``) keeps the measured set with ``val.instances``."""
    def count(*overrides: str) -> int:
        cfg = cfg_for(tmp_path, dataset, "val", f"val_root={dataset}", "val.max_batches=1000", *overrides)
        return sum(len(b["obj_id"]) for b in Validator(cfg).batches("refine"))

    every = count()
    assert every >= 2
    with pytest.raises(ValueError, match="no validation examples"):  # by default it filters as training does
        count("data.instances.min_visib_fract=1.01")
    assert count("data.instances.min_visib_fract=1.01", "val.instances={min_visib_fract:0.1}") == every
    with pytest.raises(ValueError, match=r"val.instances: unknown key\(s\) \['min_visib'\]"):
        count("val.instances={min_visib:0.1}")


def test_validation_metrics_against_oracles(dataset, tmp_path):
    cfg = cfg_for(tmp_path, dataset, "val", f"val_root={dataset}", "val.max_batches=2", "val.batch_size=4")
    v = Validator(cfg)
    batches = v.batches("refine")
    T, G = torch.cat([b["T_hyp"] for b in batches]).double(), torch.cat([b["T_gt"] for b in batches]).double()
    m, panels = v({"refiner": _OracleRefiner(batches, 3)}, panels=2)
    n = len(T)
    assert m["refiner_count"] == n
    # Before refinement: the batch's hypotheses (rotation error up to symmetry as the data pipeline computes it).
    from geometry.rotations import symmetric_distance

    ids = torch.cat([b["obj_id"] for b in batches]).tolist()
    rot0 = np.mean([np.rad2deg(symmetric_distance(G[i, :3, :3].numpy(), T[i, :3, :3].numpy(),
                                                  v.models.symmetries(o, 360))) for i, o in enumerate(ids)])
    assert m["refiner_rot_deg@0"] == pytest.approx(rot0, abs=1e-3)
    assert rot0 <= torch.rad2deg(torch.cat([b["rot_err"] for b in batches])).mean().item() + 1e-3  # finer sampling
    trans0 = 1000 * torch.linalg.vector_norm(T[:, :3, 3] - G[:, :3, 3], dim=-1).mean().item()
    assert m["refiner_trans_mm@0"] == pytest.approx(trans0, rel=1e-5)
    assert m["refiner_add_mm@0"] >= m["refiner_adds_mm@0"] > 0
    # The oracle's single exact step lands on the ground truth (rotations within the 20 deg reach of one step).
    for it in (1, 3):
        assert m[f"refiner_trans_mm@{it}"] < 1e-3 and m[f"refiner_rot_deg@{it}"] < 0.05
        assert m[f"refiner_add_mm@{it}"] < 0.05 and m[f"refiner_adds01d@{it}"] == 1.0
    assert panels["refiner"].dtype == np.uint8 and panels["refiner"].shape == (4 * 64 + 6, 2 * 64 + 2, 3)
    # Ranker: scoring by -error is perfect, by +error is the worst; chance is 1/K.
    rb = v.batches("rank")
    good, _ = v({"ranker": _ScoreRanker(rb, -1.0)})
    bad, _ = v({"ranker": _ScoreRanker(rb, 1.0)})
    assert good["ranker_top1"] == 1.0 and good["ranker_spearman"] == pytest.approx(1.0)
    assert bad["ranker_top1"] == 0.0 and bad["ranker_spearman"] == pytest.approx(-1.0)
    assert good["ranker_chance"] == pytest.approx(1 / 5)
    assert good["ranker_picked_rot_deg"] == good["ranker_best_rot_deg"]


def test_recrop_from_a_wide_crop_matches_a_direct_crop(dataset):
    """PairBuilder's window cut out of a 2x wider crop equals the pipeline's own crop of that window."""
    exact = ["data.augment.enabled=false", "data.shuffle.views=0", "data.shuffle.examples=0",
             "data.shards.resample=false", "data.shards.epochs=1", "data.instances.min_visib_fract=0.5"]
    cfg = cfg_for(Path("/tmp"), dataset, "unused", *exact)
    narrow = next(iter(build_loader(cfg.data, num_workers=0)))
    wide_loader = build_loader(wide_data_config(cfg.data, 2.0, 64), num_workers=0)
    renderer = wide_loader.renderer or wide_loader.stream.renderer
    wide_loader.stream.renderer = wide_loader.renderer = None
    wide = next(iter(wide_loader))
    assert narrow["key"] == wide["key"]
    torch.testing.assert_close(wide["T_hyp"], narrow["T_hyp"])
    from training.data.pipeline import hypothesis_renderer

    pairs = PairBuilder(hypothesis_renderer(cfg.data, cfg.data.root), 64)
    got = pairs(wide, wide["T_hyp"].float(), 1.2)
    torch.testing.assert_close(got["K_crop"], narrow["K_crop"], atol=1e-3, rtol=1e-5)
    # the intrinsics agree to 1e-3 px, so a steep surface's xyz may differ by its slope times that (0.1 mm seen)
    torch.testing.assert_close(got["rendered"], narrow["rendered"], atol=5e-4, rtol=0)
    both = (got["observed"][:, 3:] != 0).any(1) & (narrow["observed"][:, 3:] != 0).any(1)
    agree = (got["observed"][:, 3:] - narrow["observed"][:, 3:]).abs().amax(1)[both]
    assert both.float().mean() > 0.2 and (agree < 0.05).float().mean() > 0.95  # nearest sampling differs on edges
    assert (got["observed"][:, :3] - narrow["observed"][:, :3]).abs().mean() < 0.03  # bilinear twice vs once
    del renderer


def test_ddp_two_cpu_processes_with_torchrun(dataset, tmp_path):
    """The same entry point under torchrun: 2 gloo processes, each reading its share of the shards."""
    out = tmp_path / "ddp"
    args = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
            str(ROOT / "pipelines" / "train.py"), *SHRINK, f"data.root={dataset}", f"out={out}",
            "trainer.max_steps=3", "trainer.checkpoint_every=2"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-4000:]
    ck = read_checkpoint(out / "checkpoints" / "last.pt")
    assert ck["step"] == 3 and ck["extra"]["config"]["data"]["batch_size"] == 4
    assert (out / "checkpoints" / "rng" / "step_00000003_rank1.pt").is_file()
    assert sorted(losses(out)) == [1, 2, 3]
    assert (out / "hydra" / "rank0").is_dir() and (out / "hydra" / "rank1").is_dir()


def test_symmetric_targets_point_at_the_closest_equivalent_pose(dataset, tmp_path):
    """Without symmetries the targets are the plain ones; with them, the update lands on an equivalent pose."""
    from posenet.pose_update import apply_update, compose_T
    from training.data.meshes import ObjectModels
    from training.stages import Symmetries, refiner_targets

    cfg = cfg_for(tmp_path, dataset, "sym", "data.augment.enabled=false", "data.batch_size=16")
    batch = next(iter(build_loader(cfg.data, num_workers=0)))
    sym = Symmetries(ObjectModels(dataset / "models"))
    ids = batch["obj_id"].tolist()
    dt0, dR0 = refiner_targets(batch["T_hyp"], batch["T_gt"], batch["radius"], math.radians(20))
    dt, dR = refiner_targets(batch["T_hyp"], batch["T_gt"], batch["radius"], math.radians(20), sym, ids)
    torch.testing.assert_close(dt, dt0, atol=1e-5, rtol=0)
    torch.testing.assert_close(dt0, (batch["T_gt"][:, :3, 3] - batch["T_hyp"][:, :3, 3]) / batch["radius"][:, None])
    plain = np.array([len(sym.of(o)) == 1 for o in ids])
    assert plain.any() and (~plain).any(), "the tiny dataset should hold objects with and without symmetries"
    torch.testing.assert_close(dR[plain], dR0[plain], atol=1e-4, rtol=0)
    assert (dR.norm(dim=-1) <= dR0.norm(dim=-1) + 1e-4).all()  # never a longer rotation
    w = torch.atanh(dR.clamp(-1 + 1e-6, 1 - 1e-6))
    R, t = apply_update(batch["T_hyp"][:, :3, :3], batch["T_hyp"][:, :3, 3], dt, w, batch["radius"], math.radians(20))
    err = torch.rad2deg(sym.error(ids, compose_T(R, t)[:, :3, :3], batch["T_gt"][:, :3, :3]))
    assert err.max() < 0.05


def test_training_leaves_the_callers_random_state_alone(dataset, tmp_path):
    """No global seeding: python's and numpy's RNGs are never touched, torch's is forked for the run."""
    import random

    cfg = cfg_for(tmp_path, dataset, "rng", "trainer.max_steps=2", "model.refiner.args.dropout=0.2")
    batch = next(iter(build_loader(cfg.data, num_workers=0)))
    random.seed(123)
    np.random.seed(123)
    torch.manual_seed(123)
    before = random.getstate(), np.random.get_state()[1].copy(), torch.get_rng_state().clone()
    train(cfg, batches=lambda start: itertools.repeat(batch))
    assert random.getstate() == before[0]
    np.testing.assert_array_equal(np.random.get_state()[1], before[1])
    assert torch.equal(torch.get_rng_state(), before[2])
