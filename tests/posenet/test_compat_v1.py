"""Files written before the layer redesign still load and compute the same numbers.

``tests/data/compat_v1/`` was made by the pre-redesign code: ``refiner/`` and ``ranker/`` are exported folders of
``refiner_small`` / ``ranker_small`` built with ``width=0.0625, input_size=32`` under ``torch.manual_seed(0)``
(config.json without ``input.render_backend`` / ``input.profile``), ``refiner_step_00000003.pt`` a training
checkpoint of that refiner (no weights checksum: an older format), and ``outputs.safetensors`` the networks'
outputs in eval mode on ``model.example_inputs(2, generator=torch.Generator().manual_seed(1))``.
No migration is needed: the format version stays 1 and the new keys default to ``warp`` and ``fpsynth``.
"""
from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from posenet.export import load_exported, read_export_config
from posenet.net_input import NetInput
from posenet.profiles import PROFILES

DATA = Path(__file__).resolve().parents[1] / "data" / "compat_v1"


@pytest.fixture(scope="module")
def expected() -> dict[str, torch.Tensor]:
    return load_file(str(DATA / "outputs.safetensors"))


def _outputs(model) -> dict[str, torch.Tensor]:
    with torch.no_grad():
        out = model(*model.example_inputs(2, generator=torch.Generator().manual_seed(1)))
    return out if isinstance(out, dict) else {"scores": out}


@pytest.mark.parametrize("name", ["refiner", "ranker"])
def test_v1_folders_load_and_reproduce_their_outputs(name, expected):
    model = load_exported(DATA / name)
    assert model.architecture == name and not model.training
    assert model.args["width"] == 0.0625 and model.input_size == 32
    for key, value in _outputs(model).items():
        torch.testing.assert_close(value, expected[f"{name}.{key}"], rtol=0, atol=1e-6)


@pytest.mark.parametrize("name, ratio", [("refiner", 1.2), ("ranker", 1.1)])
def test_v1_config_means_warp_renders_and_the_fpsynth_profile(name, ratio):
    cfg = read_export_config(DATA / name)
    assert "render_backend" not in cfg["input"] and "profile" not in cfg["input"]
    inp = NetInput.from_export_config(cfg)
    assert (inp.size, inp.crop_ratio, inp.xyz_clip) == (32, ratio, 2.0)
    assert (inp.render_backend, inp.profile, inp.depth) == ("warp", "fpsynth", None)


def test_v1_refiner_bound_comes_from_its_arguments():
    refiner = load_exported(DATA / "refiner")
    cfg = read_export_config(DATA / "refiner")
    assert refiner.max_rotation == pytest.approx(cfg["pose_update"]["max_rotation_rad"])


def test_v1_checkpoint_loads_and_exports(tmp_path, expected, caplog):
    from training.checkpoint_file import model_from_checkpoint, read_checkpoint
    from training.checkpoint_export import export_checkpoint, run_checkpoints

    with caplog.at_level(logging.WARNING):
        ckpt = read_checkpoint(DATA / "refiner_step_00000003.pt")
    assert "no weights checksum" in caplog.text  # the older format is read, with a warning
    assert ckpt["step"] == 3 and ckpt["extra"]["stage"] == "refine"
    model = model_from_checkpoint(ckpt).eval()
    for key, value in _outputs(model).items():
        torch.testing.assert_close(value, expected[f"refiner.{key}"], rtol=0, atol=1e-6)
    ck = tmp_path / "refiner_step_00000003.pt"
    shutil.copyfile(DATA / "refiner_step_00000003.pt", ck)
    assert run_checkpoints(ck) == {"refiner": ck}
    out = export_checkpoint(ck, tmp_path / "export")
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["version"] == 1 and cfg["input"]["render_backend"] == "warp" and cfg["input"]["profile"] == "fpsynth"
    assert cfg["input"]["crop_ratio"] == 1.2 and cfg["extra"]["checkpoint_step"] == 3
    for key, value in _outputs(load_exported(out)).items():
        torch.testing.assert_close(value, expected[f"refiner.{key}"], rtol=0, atol=1e-6)


def test_v1_folders_drive_an_estimator_with_the_default_profile():
    from inference import PoseEstimator

    est = PoseEstimator.from_pretrained(DATA / "refiner", DATA / "ranker")
    p = PROFILES["fpsynth"]
    assert est.profile is p and (est.n_views, est.n_inplane, est.iterations) == (p.n_views, p.n_inplane, p.iterations)
    assert len(est.rotations) == 42 * 12 and est.depth_filter == p.depth
    assert est.max_rotation == pytest.approx(est.refiner.max_rotation)
