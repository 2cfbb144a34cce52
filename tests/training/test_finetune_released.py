"""Fine-tuning imported FoundationPose weights: init.* exported folders define the networks and the preprocessing
profile of the run, the data pipeline follows the profile, and exports carry the licence forward."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from posenet.export import load_exported, read_export_config
from posenet.net_input import NetInput
from posenet.models import create_model
from posenet.profiles import PROFILES
from posenet.released import import_foundationpose, write_run
from training.checkpoint_file import read_checkpoint
from training.data import build_loader
from training.checkpoint_export import export_run
from training.profile_config import adopt_init_exports, apply_profile
from training.train import train
from tests.training.test_train import ROOT, SHRINK

pytestmark = pytest.mark.usefixtures("one_torch_thread")
FP = PROFILES["foundationpose"]


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """Tiny released-layout runs (width 0.25, 64 x 64 crops), imported as OUT/refiner and OUT/ranker."""
    root = tmp_path_factory.mktemp("released")
    torch.manual_seed(0)
    ref = write_run(create_model("refiner_foundationpose", width=0.25, input_size=64), root / "2023-10-28-18-33-37")
    sc = write_run(create_model("ranker_foundationpose", width=0.25, input_size=64), root / "2024-01-11-20-02-45")
    return import_foundationpose(root / "out", ref, sc)


def _cfg(tmp_path, dataset, name, *overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("train", overrides=[*SHRINK, f"data.root={dataset}", f"out={tmp_path / name}", *overrides])


def test_init_folders_define_networks_and_profile(imported, tmp_path):
    cfg = _cfg(tmp_path, "/nowhere", "x", "stage=e2e", f"init.refiner={imported['refiner']}",
               f"init.ranker={imported['ranker']}")
    lines = []
    sources = adopt_init_exports(cfg, ("refiner", "ranker"), lines.append)
    apply_profile(cfg.data, lines.append)
    assert cfg.model.refiner.name == "foundationpose_refiner" and cfg.model.ranker.name == "foundationpose_ranker"
    assert cfg.data.profile == "foundationpose" and cfg.data.crop_size == 64  # model=small's 64 px, from the export
    assert cfg.data.depth.erode_diff_thresh == 0.001 and cfg.data.depth.bilateral_mean_gate == 0.01
    assert set(sources) == {"refiner", "ranker"} and sources["ranker"]["licence"]["non_commercial"]
    assert any(line.startswith("model.refiner: foundationpose_refiner(") for line in lines)
    assert any("data.profile=foundationpose" in line for line in lines)
    # A ranker folder given as init.refiner is refused by role.
    bad = _cfg(tmp_path, "/nowhere", "y", "stage=refine", f"init.refiner={imported['ranker']}")
    with pytest.raises(ValueError, match="holds a foundationpose_ranker \\(a ranker\\), not a refiner"):
        adopt_init_exports(bad, ("refiner",))


def test_data_pipeline_follows_the_profile(imported, dataset, tmp_path):
    cfg = _cfg(tmp_path, dataset, "x", "stage=rank", f"init.ranker={imported['ranker']}")
    adopt_init_exports(cfg, ("ranker",))
    apply_profile(cfg.data)
    loader = build_loader(cfg.data, mode="rank", num_workers=0)
    maker, renderer = loader.stream.maker, loader.stream.renderer
    assert maker.xyz == FP.xyz_rule("ranker") and maker.hyp.window == FP.window and maker.depth == FP.depth
    assert renderer.shading == FP.shading and renderer.xyz == FP.xyz_rule("ranker")
    batch = next(iter(loader))
    assert batch["rendered"].shape[-3:] == (6, 64, 64) and batch["observed"].shape == batch["rendered"].shape
    assert float(batch["observed"][:, :, 3:].abs().max()) < 2.0 and float(batch["rendered"][:, :, 3:].abs().max()) < 2.0


def test_finetune_refine_rank_e2e_from_imported_weights(imported, dataset, tmp_path):
    steps = ["trainer.max_steps=2", "trainer.checkpoint_every=2"]
    ref = train(_cfg(tmp_path, dataset, "refine", "stage=refine", f"init.refiner={imported['refiner']}", *steps))
    rank = train(_cfg(tmp_path, dataset, "rank", "stage=rank", f"init.ranker={imported['ranker']}", *steps))
    e2e = train(_cfg(tmp_path, dataset, "e2e", "stage=e2e", f"init.refiner={imported['refiner']}",
                     f"init.ranker={imported['ranker']}", *steps))
    # e2e from the two stages' checkpoints: model= must name the layout, the profile and licence come along.
    tiny = [f"model.{n}.args.{k}={v}" for n in ("refiner", "ranker") for k, v in (("width", 0.25), ("input_size", 64))]
    chained = train(_cfg(tmp_path, dataset, "chained", "stage=e2e", "model=foundationpose", *tiny,
                         f"init.refiner={ref['checkpoint']}", f"init.ranker={rank['checkpoint']}", *steps))
    assert read_checkpoint(chained["checkpoint"])["extra"]["profile"] == "foundationpose"
    assert ref["step"] == rank["step"] == e2e["step"] == chained["step"] == 2
    ck = read_checkpoint(ref["checkpoint"])
    assert ck["model_name"] == "foundationpose_refiner" and ck["extra"]["profile"] == "foundationpose"
    start = load_exported(imported["refiner"]).state_dict()
    assert any(not torch.equal(start[k], v) for k, v in ck["model"].items())  # it trained
    for run, names in ((ref, ["refiner"]), (rank, ["ranker"]), (e2e, ["refiner", "ranker"]),
                       (chained, ["refiner", "ranker"])):
        out = export_run(run["checkpoint"], tmp_path / "exports" / Path(run["out"]).name)
        assert sorted(out) == sorted(names)
        for name, folder in out.items():
            cfg = read_export_config(folder)
            assert cfg["licence"] == read_export_config(imported[name])["licence"]  # carried forward
            origin = cfg["source"]["fine_tuned_from"]["derived_from"]
            while "fine_tuned_from" in origin:  # e2e from checkpoints: fine-tuned from fine-tuned weights
                origin = origin["fine_tuned_from"]["derived_from"]
            assert origin["run"] in ("2023-10-28-18-33-37", "2024-01-11-20-02-45")
            inp = NetInput.from_export_config(cfg)
            assert inp.profile == "foundationpose" and inp.xyz_rule == FP.xyz_rule(name)
            assert inp.window == FP.window and inp.shading == FP.shading and inp.depth == FP.depth
